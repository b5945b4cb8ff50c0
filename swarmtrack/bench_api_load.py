"""``swarmtrack bench api-load``: does API traffic reach the control loop?

The ground station with its API (``swarmtrack gcs --api-port``: the API's process, each
mission's station in a child process, :mod:`api.station_process`) flies the paper's scenario
in real time against three emulators, twice for ``duration_s``: unloaded, then while this
process loads the API with

- 50 live-stream clients at 10 Hz (the dashboard's rate; past the stream cap they are refused
  503 and retry every second),
- 20 concurrent bodies of 1 MB and 10 of 10 MB (refused 413 / 422: what matters is that
  refusing them costs the station nothing),
- 200 requests per second of mixed GETs (vehicles, target, track pages, formation, metrics).

For each run it prints the control steps per second, the radar-to-setpoint latency p50/p99,
the skipped ticks, the emulators' offboard-loss failsafes and the RSS of the station's whole
process tree (API, fork server and mission; the largest seen, sampled each second), then the
loaded run's ratios to the unloaded one. Aims: steps/s ratio ≥ 0.99, p99 ratio ≤ 1.10, no
failsafe, RSS within 50 MB. Wall-clock figures; compare them only within one run of the
bench.

The station flies on CPUs of its own (``--station-cpus``, default ``auto``: CPU 0 where there
are two or more; ``SWARMTRACK_API_STATION_CPUS``, :mod:`api.settings`), the API, the
emulators and the load on the others: on a shared core the unloaded and loaded p99 ratios
of four runs spread 0.91–1.27, the load's kernel and cache work landing on the step.

The clients stand for browsers and tools on other machines, so the load generator runs on a
thread at ``load_priority`` (``--load-priority``, default ``idle``, :mod:`swarmtrack.priority`):
it takes the CPU the station leaves, as remote clients would take none of it;
``--load-priority normal`` lets it compete with the station for the same cores. The API's
own process runs at ``SWARMTRACK_API_PRIORITY`` (default ``idle``).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import secrets
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx

from api.settings import parse_cpu_list
from swarmtrack.launch import free_base_port, launch_sim
from swarmtrack.priority import lower_priority

SCENARIO = "paper"
# the clients stand for other machines: on this one they take the CPU the station leaves
LOAD_PRIORITY = "idle"
GETS = ("/api/v1/vehicles", "/api/v1/target", "/api/v1/target/track?offset=0&limit=100",
        "/api/v1/formation", "/api/v1/missions/1/metrics", "/api/v1/obstacles", "/metrics")


def _rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def _descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        for task in Path(f"/proc/{p}/task").glob("*/children"):
            with contextlib.suppress(OSError):
                todo.extend(int(c) for c in task.read_text().split())
    return out


def _tree_rss_mb(pid: int) -> float | None:
    """The RSS of ``pid`` and every process below it (the API, the fork server, the mission)."""
    values = [v for v in (_rss_mb(p) for p in _descendants(pid)) if v is not None]
    return sum(values) if values else None


async def _stream_client(client: httpx.AsyncClient, stop: asyncio.Event,
                         counts: dict[str, int]) -> None:
    while not stop.is_set():
        try:
            async with client.stream("GET", "/api/v1/stream?rate_hz=10") as r:
                if r.status_code != 200:
                    counts[f"stream_{r.status_code}"] = counts.get(f"stream_{r.status_code}", 0) + 1
                    await asyncio.sleep(1.0)
                    continue
                async for _line in r.aiter_lines():
                    counts["stream_lines"] = counts.get("stream_lines", 0) + 1
                    if stop.is_set():
                        return
        except httpx.HTTPError:
            await asyncio.sleep(0.5)


async def _post_bodies(client: httpx.AsyncClient, size: int, count: int,
                       counts: dict[str, int]) -> None:
    body = b'{"scenario_name": "paper", "padding": "' + b"x" * size + b'"}'

    async def one() -> None:
        with contextlib.suppress(httpx.HTTPError):
            r = await client.post("/api/v1/missions", content=body,
                                  headers={"content-type": "application/json"})
            counts[f"body_{r.status_code}"] = counts.get(f"body_{r.status_code}", 0) + 1

    await asyncio.gather(*(one() for _ in range(count)))


async def _gets(client: httpx.AsyncClient, rate_hz: float, stop: asyncio.Event,
                counts: dict[str, int]) -> None:
    k = 0
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    pending: set[asyncio.Task[Any]] = set()

    async def one(path: str) -> None:
        with contextlib.suppress(httpx.HTTPError):
            r = await client.get(path)
            counts[f"get_{r.status_code}"] = counts.get(f"get_{r.status_code}", 0) + 1

    while not stop.is_set():
        task = asyncio.create_task(one(GETS[k % len(GETS)]))
        pending.add(task)
        task.add_done_callback(pending.discard)
        k += 1
        await asyncio.sleep(max(0.0, t0 + k / rate_hz - loop.time()))
    for task in list(pending):
        task.cancel()


async def _load(url: str, token: str, stop: asyncio.Event) -> dict[str, int]:
    counts: dict[str, int] = {}
    limits = httpx.Limits(max_connections=400, max_keepalive_connections=100)
    async with httpx.AsyncClient(base_url=url, headers={"Authorization": f"Bearer {token}"},
                                 timeout=30.0, limits=limits) as client:
        tasks = [asyncio.create_task(_stream_client(client, stop, counts)) for _ in range(50)]
        tasks.append(asyncio.create_task(_gets(client, 200.0, stop, counts)))
        await asyncio.sleep(5.0)
        await _post_bodies(client, 1_000_000, 20, counts)
        await _post_bodies(client, 10_000_000, 10, counts)
        await stop.wait()
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
    return counts


def _load_thread(url: str, token: str, priority: str, cpus: set[int],
                 stop: threading.Event,
                 counts: dict[str, int]) -> threading.Thread:
    """The load on a thread of its own at ``priority`` (:mod:`swarmtrack.priority`)."""

    def run() -> None:
        lower_priority(priority)
        os.sched_setaffinity(0, cpus)

        async def main() -> None:
            done = asyncio.Event()

            async def watch_stop() -> None:
                while not stop.is_set():
                    await asyncio.sleep(0.1)
                done.set()

            watcher = asyncio.create_task(watch_stop())
            counts.update(await _load(url, token, done))
            await watcher

        asyncio.run(main())

    thread = threading.Thread(target=run, name="api-load", daemon=True)
    thread.start()
    return thread


def station_cpu_set(text: str) -> frozenset[int] | None:
    """``--station-cpus``: ``auto`` is CPU 0 of this process's CPUs when it has two or more."""
    here = os.sched_getaffinity(0)
    if text == "auto":
        return frozenset({min(here)}) if len(here) >= 2 else None
    return parse_cpu_list(text)


@contextlib.contextmanager
def _on_cpus(cpus: set[int]) -> Iterator[None]:
    """The calling thread (and what it starts meanwhile) on ``cpus``."""
    here = os.sched_getaffinity(0)
    os.sched_setaffinity(0, cpus)
    try:
        yield
    finally:
        os.sched_setaffinity(0, here)


def _fly(duration_s: float, loaded: bool, load_priority: str,
         cpus: frozenset[int] | None) -> dict[str, Any]:
    base = free_base_port(3)
    token = secrets.token_urlsafe(24)
    sim_extra = ["--speed", "1", "--duration", str(duration_s + 30)]
    failsafes = 0
    others = os.sched_getaffinity(0) - (cpus or set())
    error = None
    with contextlib.ExitStack() as stack:
        with _on_cpus(others):  # the emulators on the others (the API pins itself)
            sim = stack.enter_context(launch_sim(SCENARIO, base, sim_extra))
        err_file = stack.enter_context(tempfile.TemporaryFile("w+"))
        cmd = [sys.executable, "-m", "swarmtrack", "gcs", SCENARIO, "--base-port", str(base),
               "--duration", str(duration_s), "--api-port", "0", "--progress", "--json"]
        env = {**os.environ, "SWARMTRACK_API_TOKEN": token,
               "SWARMTRACK_API_STATION_CPUS": ",".join(map(str, sorted(cpus or ())))}
        gcs = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err_file,
                               text=True, env=env)
        assert gcs.stdout is not None
        url, summary, rss = None, None, []
        counts: dict[str, int] = {}

        async def watch() -> None:
            nonlocal url, summary
            loop = asyncio.get_running_loop()
            stop = threading.Event()
            load: threading.Thread | None = None
            reader = asyncio.StreamReader()
            await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), gcs.stdout)
            while True:
                line = (await reader.readline()).decode()
                if not line:
                    break
                rec = json.loads(line)
                if rec.get("event") == "api":
                    url = rec["url"]
                    if loaded:
                        load = _load_thread(url, token, load_priority, others, stop,
                                            counts)
                elif rec.get("event") == "progress":
                    value = _tree_rss_mb(gcs.pid)
                    if value is not None:
                        rss.append(value)
                    if rec.get("state") in ("done", "aborted", "failed"):
                        stop.set()
                elif rec.get("event") is None:
                    summary = rec
            stop.set()
            if load is not None:
                await asyncio.to_thread(load.join, 60.0)

        asyncio.run(watch())
        gcs.wait(timeout=60)
        if summary is None:
            err_file.seek(0)
            error = f"the station exited {gcs.returncode}: {err_file.read()[-500:].strip()}"
        while not sim.events.empty():
            ev = sim.events.get()
            if "Failsafe" in str(ev.get("text", "")):
                failsafes += 1
    s = summary or {}
    steps = s.get("control_steps") or 0
    return {"control_steps_per_s": round(steps / duration_s, 3),
            "latency_p50_ms": None if s.get("latency_p50_s") is None
            else round(1e3 * s["latency_p50_s"], 2),
            "latency_p99_ms": None if s.get("latency_p99_s") is None
            else round(1e3 * s["latency_p99_s"], 2),
            "step_p50_ms": None if s.get("step_p50_s") is None
            else round(1e3 * s["step_p50_s"], 2),
            "step_p99_ms": None if s.get("step_p99_s") is None
            else round(1e3 * s["step_p99_s"], 2),
            "skipped_ticks": s.get("skipped_ticks"), "failsafes": failsafes,
            "rss_max_mb": round(max(rss), 1) if rss else None,
            "mission_state": s.get("mission_state"), "requests": counts,
            **({} if error is None else {"error": error})}


def bench_api_load(duration_s: float = 60.0, load_priority: str = LOAD_PRIORITY,
                   repeat_unloaded: bool = False, station_cpus: str = "auto") -> dict[str, Any]:
    """The two runs and the loaded one's ratios (see the module docstring); with
    ``repeat_unloaded`` a third, unloaded run after them, and its ratios to the first (what
    two runs without load differ by: the bench's resolution on this machine)."""
    t0 = time.perf_counter()
    cpus = station_cpu_set(station_cpus)
    quiet = _fly(duration_s, loaded=False, load_priority=load_priority, cpus=cpus)
    loaded = _fly(duration_s, loaded=True, load_priority=load_priority, cpus=cpus)
    again = _fly(duration_s, loaded=False, load_priority=load_priority, cpus=cpus) \
        if repeat_unloaded else None

    def ratio(key: str) -> float | None:
        a, b = quiet.get(key), loaded.get(key)
        return None if not a or b is None else round(b / a, 3)

    rss = (None if quiet["rss_max_mb"] is None or loaded["rss_max_mb"] is None
           else round(loaded["rss_max_mb"] - quiet["rss_max_mb"], 1))
    out: dict[str, Any] = {"duration_s": duration_s, "load_priority": load_priority,
                           "station_cpus": None if cpus is None else sorted(cpus),
                           "cpus": len(os.sched_getaffinity(0)),
                           "api_priority": os.environ.get("SWARMTRACK_API_PRIORITY", "idle")}
    out.update({f"unloaded_{k}": v for k, v in quiet.items() if k != "requests"})
    out.update({f"loaded_{k}": v for k, v in loaded.items()})
    if again is not None:
        out.update({f"unloaded_again_{k}": v for k, v in again.items() if k != "requests"})
        for key, name in (("control_steps_per_s", "steps"), ("latency_p99_ms", "p99")):
            a, b = quiet.get(key), again.get(key)
            out[f"unloaded_again_{name}_ratio"] = None if not a or b is None \
                else round(b / a, 3)
    out.update({"steps_ratio": ratio("control_steps_per_s"),
                "p99_ratio": ratio("latency_p99_ms"),
                "step_p99_ratio": ratio("step_p99_ms"), "rss_delta_mb": rss,
                "wall_s": round(time.perf_counter() - t0, 1)})
    out["aims_met"] = bool(out["steps_ratio"] is not None and out["steps_ratio"] >= 0.99
                           and out["p99_ratio"] is not None and out["p99_ratio"] <= 1.10
                           and loaded["failsafes"] == 0 and rss is not None and rss <= 50.0)
    return out
