"""``swarmtrack run [SCENARIO] [--lockstep | --speed X] [--duration S] [--mission-dir DIR]
[--no-api] [--api-port P] [--json]``: emulators, ground station and API in one command.

Starts two child processes — the emulators (``python -m swarmtrack sim``) and the ground
station with its API (``python -m swarmtrack gcs --api-port``) — on a free port range, shows a
progress bar and the dashboard's address on stderr, and at the end (or on Ctrl-C, which aborts
the mission) stops both (SIGINT, then
SIGTERM, then SIGKILL, each bounded), so that no process is left. The station writes
``timeseries.npz``, ``metrics.json`` and ``scenario.toml`` into the mission directory (default
``missions/<scenario>-<UTC time>``); this command then adds the figures and ``report.html``
(:func:`swarmtrack.report.write_report`). ``--json`` prints the final metrics as one JSON line on
stdout. With no scenario it flies ``paper``. The API token is ``SWARMTRACK_API_TOKEN`` or a new
one, passed to the station in its environment and shown once in the dashboard's address.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import secrets
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO, Any

from gcs.outcome import exit_code_of
from swarmtrack import output
from swarmtrack.arguments import add_set_arg, scenario_from
from swarmtrack.launch import busy_ports, free_base_port, tcp_port_free
from swarmtrack.report import MissionError, write_report
from vehicle_sim.ports import PortLayout

STOP_TIMEOUT_S = 20.0


def add_run_args(parser: argparse.ArgumentParser) -> None:
    """The ``swarmtrack run`` arguments."""
    parser.add_argument("scenario", nargs="?", default="paper",
                        help="scenario file or shipped name (default paper)")
    add_set_arg(parser)
    clock = parser.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", action="store_true",
                       help="emulators step only when the station acknowledges (fast, exact)")
    clock.add_argument("--speed", type=float, default=1.0, help="real-time factor (default 1)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="mission length in sim seconds (default: the scenario's)")
    parser.add_argument("--mission-dir", type=Path, default=None, metavar="DIR",
                        help="default: missions/<scenario>-<UTC time>")
    parser.add_argument("--no-api", action="store_true", help="no REST API or dashboard")
    parser.add_argument("--no-signing", action="store_true",
                        help="unsigned MAVLink (by default a key is generated per mission "
                             "directory and every link is signed)")
    parser.add_argument("--api-port", type=int, default=8000, metavar="P",
                        help="API and dashboard port on 127.0.0.1 (default 8000; 0: any)")
    parser.add_argument("--base-port", type=int, default=None, metavar="B",
                        help="the port layout's base: PX4 SITL's up to 10 vehicles, spread "
                             "beyond (docs/emulators.md; default: a free range)")
    parser.add_argument("--json", action="store_true", help="print the final metrics as JSON")


def _bar(t: float | None, total: float, state: str, width: int = 30) -> str:
    frac = 0.0 if t is None or total <= 0 else min(1.0, t / total)
    fill = int(round(frac * width))
    return (f"[{'#' * fill}{'.' * (width - fill)}] {100 * frac:5.1f}% "
            f"{0.0 if t is None else t:7.1f}/{total:.0f} s {state:<8}")


def _stop(proc: subprocess.Popen[Any], timeout_s: float = STOP_TIMEOUT_S) -> None:
    """SIGINT, then SIGTERM, then SIGKILL, each waited for (bounded)."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        if proc.poll() is not None:
            return
        proc.send_signal(sig)
        try:
            proc.wait(timeout=timeout_s if sig != signal.SIGKILL else 5.0)
            return
        except subprocess.TimeoutExpired:
            continue


def signing_key_file(mission_dir: Path) -> Path:
    """The mission directory's MAVLink 2 key (64 hex characters, mode 0600), made on first use
    and kept across runs in the same directory. Only its path is ever logged."""
    path = mission_dir / "signing.key"
    if not path.exists():
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w", encoding="ascii") as f:
            f.write(secrets.token_hex(32) + "\n")
    return path


def _drain(stream: IO[str], sink: IO[str]) -> None:
    for line in stream:
        sink.write(line)
    sink.flush()


class _Stopped(KeyboardInterrupt):
    """Ctrl-C or SIGTERM: the mission is aborted; the exit code is 128 + the signal."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _raise_interrupt(signum: int, frame: object) -> None:
    raise _Stopped(signum)


def _interrupt_on_signals() -> dict[int, Any]:
    """Ctrl-C and SIGTERM abort the mission — also when the shell that started us ignores
    SIGINT (a background job), where Python would otherwise never raise KeyboardInterrupt."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    return {s: signal.signal(s, _raise_interrupt) for s in (signal.SIGINT, signal.SIGTERM)}


def run(args: argparse.Namespace) -> int:
    """Run ``swarmtrack run``: the exit status of the mission's outcome (``gcs.outcome``: 0
    completed, 3 target not acquired, 4 tracked below the minimum, 5 aborted, 1 failed or no
    report), 2 for bad arguments, 128 + N when stopped by signal N."""
    loaded = scenario_from("run", args.scenario, args.set)
    if loaded is None:
        return 2
    path, scenario = loaded
    if not args.lockstep and not args.speed > 0:
        output.error("run", "--speed must be positive")
        return 2
    duration = scenario.scenario.duration_s if args.duration is None else args.duration
    if not duration >= scenario.control.dt_s:
        output.error("run", f"--duration must be at least one control step "
                     f"({scenario.control.dt_s} s)")
        return 2
    n = len(scenario.uavs)
    # every port checked before anything is started or written
    if not args.no_api and not 0 <= args.api_port <= 65535:
        output.error("run", f"--api-port {args.api_port}: not a port")
        return 2
    if not args.no_api and args.api_port and not tcp_port_free(args.api_port):
        output.error("run", f"--api-port {args.api_port} is in use on 127.0.0.1 (another "
                     "station?); give another, or --api-port 0 for any free one")
        return 2
    if args.base_port is None:
        base = free_base_port(n)
    else:
        base = args.base_port
        ports = PortLayout.for_swarm(n, base).ports(n)
        if not 1024 <= min(ports) <= max(ports) <= 65535:
            shift = PortLayout.for_swarm(n, 0).ports(n)
            output.error("run", f"--base-port {base}: the layout of {n} vehicles needs it "
                         f"within {1024 - min(shift)}..{65535 - max(shift)}")
            return 2
        busy = busy_ports(base, n)
        if busy:
            output.error("run", f"--base-port {base}: ports {busy} are in use")
            return 2
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    mission_dir = args.mission_dir or Path("missions") / f"{scenario.scenario.name}-{stamp}"
    mission_dir.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    token = env.get("SWARMTRACK_API_TOKEN") or ""
    if not token:
        token = secrets.token_urlsafe(32)
    if not env.get("SWARMTRACK_API_TOKEN") and not args.no_api:
        # generated: kept beside the mission, readable by its owner only
        fd = os.open(mission_dir / "api_token", os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(token + "\n")
    env["SWARMTRACK_API_TOKEN"] = token
    env["PYTHONUNBUFFERED"] = "1"
    py = sys.executable
    # PX4's layout up to 10 vehicles; beyond, it runs into itself and is spread (the
    # station needs only the base: vehicle k sends to B + k either way)
    layout = PortLayout.for_swarm(n, base)
    sim_cmd = [py, "-m", "swarmtrack", "sim", str(path), "--base-port", str(base),
               *layout.arguments(),
               "--duration", str(duration + 60.0), "--out", str(mission_dir / "sim")]
    sim_cmd += (["--lockstep", "--lockstep-timeout", "30"] if args.lockstep
                else ["--speed", str(args.speed)])
    gcs_cmd = [py, "-m", "swarmtrack", "gcs", str(path), "--base-port", str(base), "--duration",
               str(duration), "--mission-dir", str(mission_dir), "--json", "--progress",
               "--discover-timeout", "30"]
    if not args.no_api:
        gcs_cmd += ["--api-port", str(args.api_port)]
    for change in args.set:  # both sides fly the same changed scenario
        sim_cmd += ["--set", change]
        gcs_cmd += ["--set", change]
    if not args.no_signing:
        key = signing_key_file(mission_dir)
        sim_cmd += ["--signing-key", str(key)]
        gcs_cmd += ["--signing-key", str(key)]
    logs = {name: (mission_dir / f"{name}.log").open("w", encoding="utf-8")
            for name in ("sim", "gcs")}
    procs: list[subprocess.Popen[str]] = []
    summary: dict[str, Any] | None = None
    interrupted = False
    exit_signal = int(signal.SIGINT)
    tty = output.interactive()
    previous = _interrupt_on_signals()
    try:
        sim = subprocess.Popen(sim_cmd, stdout=logs["sim"], stderr=subprocess.STDOUT, text=True,
                               env=env)
        procs.append(sim)
        gcs = subprocess.Popen(gcs_cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, env=env)
        procs.append(gcs)
        assert gcs.stdout is not None and gcs.stderr is not None
        err_thread = threading.Thread(target=_drain, args=(gcs.stderr, logs["gcs"]), daemon=True)
        err_thread.start()
        last_draw = 0.0
        for line in gcs.stdout:
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                logs["gcs"].write(line)
                continue
            if not isinstance(rec, dict):
                continue
            ev = rec.get("event")
            if ev == "api":
                url = f"{rec['url']}?token={token}"
                output.note("run", f"dashboard {url}")
            elif ev == "progress":
                now = time.monotonic()
                if tty or now - last_draw >= 5.0:
                    last_draw = now
                    output.status(_bar(rec.get("mission_time_s"), duration,
                                       str(rec.get("state"))), redraw=tty)
            elif ev is None:
                summary = rec
        gcs.wait()
        err_thread.join(timeout=5)
    except KeyboardInterrupt as err:
        interrupted = True
        if isinstance(err, _Stopped):
            exit_signal = err.signum
        if tty:
            output.end_status()
        output.note("run", "interrupted, stopping")
    finally:
        for proc in reversed(procs):  # the station first (it holds the vehicles), then the sim
            try:
                _stop(proc)
            except KeyboardInterrupt:
                proc.kill()
                proc.wait()
        for proc in procs:
            for s in (proc.stdout, proc.stderr):
                if s is not None:
                    s.close()
        for f in logs.values():
            f.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if tty and not interrupted:
        output.end_status()
    try:
        paths = write_report(mission_dir)
    except MissionError as err:
        output.error("run", f"no report: {err} (logs in {mission_dir})")
        return 1
    output.note("run", f"report {paths[-1]}")
    metrics = summary
    if metrics is None:
        metrics = json.loads((mission_dir / "metrics.json").read_text(encoding="utf-8"))
    metrics = {**metrics, "mission_dir": str(mission_dir), "report": str(paths[-1])}
    if args.json:
        output.json_line(metrics)
    else:
        output.table(metrics)
    if interrupted:
        return 128 + exit_signal
    return exit_code_of(metrics, scenario)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="swarmtrack run", description=__doc__.splitlines()[0])
    add_run_args(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
