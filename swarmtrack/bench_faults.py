"""``swarmtrack bench faults``: the fault matrix, each fault in real time, with its figures.

Every case flies the paper's scenario at speed 1 for ``duration_s`` of mission time with
signing on, in the layout a field deployment has: one emulator process per vehicle
(``swarmtrack sim --vehicle K``), an impairment proxy process between them and the station
(``swarmtrack impair``, every port fixed, ``--settings`` re-read on SIGHUP, so the station
and the vehicles see the same addresses throughout and after a restart), and the station
(``swarmtrack gcs --mission-dir``) recording into its mission store. At ``fault_s`` of
mission time the fault starts; at ``recover_s`` it ends:

=================  ===========================================================  ==========
case               fault                                                        recovery
=================  ===========================================================  ==========
``loss30_jitter``  30 % loss and 100 ± 100 ms delay on every link, both ways     clean links
``loss50``         50 % loss on every link, both ways                           clean links
``emulator_kill``  vehicle 3's emulator killed with SIGKILL                      restarted
``proxy_restart``  the proxy killed with SIGKILL                                restarted on
                                                                                the same ports
``station_kill``   the station killed with SIGKILL                              restarted on
                                                                                its mission
                                                                                directory
=================  ===========================================================  ==========

Per case, from the mission store (the rows the station kept, truth joined by mission time):
estimation and tracking error RMS / max before the fault (from ``SETTLE_S`` after the
start), during it (in mission time, which stops while no vehicle's data arrive: an outage
has no steps), in the ``SETTLE_S`` after it (recovering) and after that, the events
raised (by kind), the rows recorded, and for the station's kill the rows from before the
kill that are still there after the restart; plus the last station's outcome and exit code.
A restarted emulator is a new world: it starts at its initial position on a clock of its own
from 0 (the station sees a clock reset and takes the vehicle back through the formation).

Wall-clock run: about ``duration_s`` + 15 s per case.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import secrets
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from contextlib import closing
from pathlib import Path
from typing import Any

import numpy as np

from swarmtrack.launch import free_base_port

SCENARIO = "paper"
N = 3
PROXY_OFFSET = 20  # the emulators send to B + 20 + k, the proxy forwards from B + 60 + k
FROM_OFFSET = 60
CASES = ("loss30_jitter", "loss50", "emulator_kill", "proxy_restart", "station_kill")
IMPAIRMENTS = {"loss30_jitter": {"loss": 0.3, "delay": 0.1, "jitter": 0.1},
               "loss50": {"loss": 0.5}}
WALL_LIMIT_S = 240.0
SETTLE_S = 10.0  # mission seconds after the start, and after the recovery, reported apart


def _python(*args: str) -> list[str]:
    return [sys.executable, "-m", "swarmtrack", *args]


class _Rig:
    """The processes of one case (module docstring) and the commands that fault them."""

    def __init__(self, base: int, directory: Path, duration_s: float) -> None:
        self.base = base
        self.dir = directory
        self.duration_s = duration_s
        self.key = directory / "signing.key"
        self.key.write_text(secrets.token_hex(32) + "\n", encoding="utf-8")
        self.settings = directory / "impair.json"
        self.settings.write_text("{}", encoding="utf-8")
        self.mission = directory / "mission"
        self.db = self.mission / "mission.sqlite"
        self.vehicles: dict[int, subprocess.Popen[str]] = {}
        self.proxy: subprocess.Popen[str] | None = None
        self.station: subprocess.Popen[str] | None = None
        self.summaries: list[dict[str, Any]] = []
        self.exit_codes: list[int] = []

    def start_vehicle(self, k: int) -> None:
        b = self.base
        self.vehicles[k] = subprocess.Popen(_python(
            "sim", SCENARIO, "--vehicle", str(k), "--base-port", str(b), "--speed", "1",
            "--duration", "0", "--api-port", str(b + PROXY_OFFSET),
            "--sim-listen-port", str(b - 25 - k), "--signing-key", str(self.key)),
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, text=True)

    def start_proxy(self) -> None:
        b = self.base
        links = [f"{b + PROXY_OFFSET + k}:{b + k}:{b + FROM_OFFSET + k}" for k in range(N)]
        self.proxy = subprocess.Popen(_python(
            "impair", *[a for spec in links for a in ("--link", spec)],
            "--settings", str(self.settings)),
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, text=True)

    def start_station(self) -> None:
        self.station = subprocess.Popen(_python(
            "gcs", SCENARIO, "--base-port", str(self.base), "--duration", str(self.duration_s),
            "--mission-dir", str(self.mission), "--signing-key", str(self.key), "--json",
            "--discover-timeout", "30"),
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)

    def impair(self, values: dict[str, float]) -> None:
        self.settings.write_text(json.dumps(values), encoding="utf-8")
        assert self.proxy is not None
        self.proxy.send_signal(signal.SIGHUP)

    def station_done(self) -> None:
        """Collect the station's summary and exit code (it has ended or is killed)."""
        assert self.station is not None
        out, _ = self.station.communicate(timeout=60)
        self.exit_codes.append(self.station.returncode)
        for line in (out or "").splitlines():
            with contextlib.suppress(json.JSONDecodeError):
                record = json.loads(line)
                if isinstance(record, dict) and "control_steps" in record:
                    self.summaries.append(record)

    def close(self) -> None:
        for p in [*self.vehicles.values(), self.proxy, self.station]:
            if p is not None and p.poll() is None:
                p.kill()
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.wait(timeout=10)

    def mission_time_s(self) -> float | None:
        """The last step the store has committed (its rows lag a few steps)."""
        if not self.db.exists():
            return None
        try:
            with closing(sqlite3.connect(f"file:{self.db}?mode=ro", uri=True)) as conn:
                row = conn.execute("SELECT MAX(t_s) FROM estimates").fetchone()
        except sqlite3.Error:
            return None
        return None if row is None or row[0] is None else float(row[0])

    def wait_mission_s(self, t_s: float, deadline: float) -> float:
        while time.monotonic() < deadline:
            now = self.mission_time_s()
            if now is not None and now >= t_s:
                return now
            time.sleep(0.1)
        raise TimeoutError(f"the mission did not reach {t_s} s")


def _errors(db: Path) -> dict[str, np.ndarray]:
    """Per step ``t_s``: estimation error (target estimate vs truth) and the UAVs' mean
    tracking error (belief vs reference), NaN where a side is missing."""
    with closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True)) as conn:
        est = {round(t, 3): (x, y) for t, x, y in conn.execute(
            "SELECT t_s, x_m, y_m FROM estimates WHERE subject = 'target'")}
        truth = {round(t, 3): json.loads(s)[:2] for t, s in conn.execute(
            "SELECT t_s, state_json FROM truth_target")}
        uav = {(round(t, 3), int(s[3:])): json.loads(m)[:3] for t, s, m in conn.execute(
            "SELECT t_s, subject, mean_json FROM estimates WHERE subject LIKE 'uav%'")}
        ref = {(round(t, 3), v): json.loads(s)[:3] for t, v, s in conn.execute(
            "SELECT t_s, vehicle_id, state_json FROM reference_states")}
    ts = sorted(est)
    e = np.array([math.hypot(est[t][0] - truth[t][0], est[t][1] - truth[t][1])
                  if t in truth else math.nan for t in ts])
    trk = []
    for t in ts:
        d = [float(np.linalg.norm(np.subtract(uav[(t, v)], ref[(t, v)])))
             for v in range(1, N + 1) if (t, v) in uav and (t, v) in ref]
        trk.append(float(np.sqrt(np.mean(np.square(d)))) if d else math.nan)
    return {"t_s": np.array(ts, float), "estimation": e, "tracking": np.array(trk)}


def _figures(x: np.ndarray) -> dict[str, float | None]:
    x = x[np.isfinite(x)]
    if not x.size:
        return {"rms_m": None, "max_m": None, "steps": 0}
    return {"rms_m": round(float(np.sqrt(np.mean(x**2))), 3),
            "max_m": round(float(np.max(x)), 3), "steps": int(x.size)}


def _table_counts(db: Path) -> dict[str, int]:
    with closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True)) as conn:
        names = [r[0] for r in conn.execute(
            "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%'")]
        return {n: int(conn.execute(f"SELECT COUNT(*) FROM {n}").fetchone()[0]) for n in names}


def _rows_before(db: Path, t_s: float) -> dict[str, int]:
    with closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True)) as conn:
        names = [r[0] for r in conn.execute(
            "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%'")]
        out = {}
        for n in names:
            cols = [c[1] for c in conn.execute(f"PRAGMA table_info({n})")]
            if "t_s" in cols:
                out[n] = int(conn.execute(f"SELECT COUNT(*) FROM {n} WHERE t_s <= ?",
                                          (t_s,)).fetchone()[0])
        return out


def run_case(case: str, duration_s: float = 60.0, fault_s: float = 20.0,
             recover_s: float = 35.0) -> dict[str, Any]:
    """One case of the matrix (module docstring); returns its figures."""
    base = free_base_port(N)
    with tempfile.TemporaryDirectory(prefix=f"faults-{case}-") as tmp:
        rig = _Rig(base, Path(tmp), duration_s)
        out: dict[str, Any] = {"case": case}
        try:
            for k in range(N):
                rig.start_vehicle(k)
            rig.start_proxy()
            rig.start_station()
            deadline = time.monotonic() + WALL_LIMIT_S
            t_fault = rig.wait_mission_s(fault_s, deadline)
            kept_before: dict[str, int] = {}
            restart: Callable[[], None] = lambda: None  # noqa: E731
            if case in IMPAIRMENTS:
                rig.impair(IMPAIRMENTS[case])

                def restart() -> None:
                    rig.impair({})
            elif case == "emulator_kill":
                rig.vehicles[N - 1].kill()

                def restart() -> None:
                    rig.start_vehicle(N - 1)
            elif case == "proxy_restart":
                assert rig.proxy is not None
                rig.proxy.kill()
                rig.proxy.wait()
                restart = rig.start_proxy
            elif case == "station_kill":
                assert rig.station is not None
                rig.station.kill()
                rig.station_done()
                t_fault = rig.mission_time_s() or t_fault
                kept_before = _rows_before(rig.db, t_fault)
                restart = rig.start_station
            # the fault lasts recover_s − fault_s of wall time (speed 1); the mission clock,
            # which the vehicles' data drive, stops while none arrive
            wall_fault = time.monotonic()
            time.sleep(max(0.0, recover_s - fault_s))
            restart()
            out["fault_wall_s"] = round(time.monotonic() - wall_fault, 1)
            t_recover = rig.mission_time_s() if case != "station_kill" else None
            assert rig.station is not None
            rig.station.wait(timeout=max(1.0, deadline - time.monotonic()))
            rig.station_done()
            if t_recover is None:  # the restarted station's first committed step
                t_recover = min((t for t in _errors(rig.db)["t_s"] if t > t_fault),
                                default=t_fault)
            err = _errors(rig.db)
            t = err["t_s"]
            t0 = float(t[0]) if len(t) else 0.0
            phases = {"before": (t >= t0 + SETTLE_S) & (t < t_fault),
                      "during": (t >= t_fault) & (t < t_recover),
                      "recovering": (t >= t_recover) & (t < t_recover + SETTLE_S),
                      "after": t >= t_recover + SETTLE_S}
            out["fault_at_s"] = round(t_fault - t0, 1)
            out["recovered_at_s"] = round(t_recover - t0, 1)
            for name, mask in phases.items():
                out[f"estimation_{name}"] = _figures(err["estimation"][mask])
                out[f"tracking_{name}"] = _figures(err["tracking"][mask])
            with closing(sqlite3.connect(f"file:{rig.db}?mode=ro", uri=True)) as conn:
                kinds = Counter(r[0] for r in conn.execute("SELECT kind FROM events"))
                texts = [json.loads(r[0] or "{}").get("text", "") for r in conn.execute(
                    "SELECT detail_json FROM events WHERE kind = 'vehicle_statustext'")]
            out["events"] = dict(sorted(kinds.items()))
            out["failsafe_texts"] = sum("ailsafe" in x for x in texts)
            out["rows"] = _table_counts(rig.db)
            if kept_before:
                after = _rows_before(rig.db, t_fault)
                out["rows_before_kill"] = kept_before
                out["rows_before_kill_kept"] = all(after.get(k, 0) >= v
                                                   for k, v in kept_before.items())
            last = rig.summaries[-1] if rig.summaries else {}
            out["outcome"] = last.get("outcome")
            out["exit_code"] = rig.exit_codes[-1] if rig.exit_codes else None
            out["control_steps"] = last.get("control_steps")
        except (TimeoutError, subprocess.TimeoutExpired, OSError, sqlite3.Error) as err:
            out["error"] = f"{type(err).__name__}: {err}"
        finally:
            rig.close()
    return out


def bench_faults(cases: tuple[str, ...] = CASES, duration_s: float = 60.0) -> dict[str, Any]:
    """Every case of the matrix in turn (module docstring)."""
    t0 = time.perf_counter()
    out: dict[str, Any] = {"duration_s": duration_s, "machine": f"{os.cpu_count()} cores"}
    for case in cases:
        out[case] = run_case(case, duration_s)
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    return out
