"""Helpers of the ground-station end-to-end tests: run a station against emulators over UDP."""

from __future__ import annotations

import asyncio
import subprocess
import sys
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from gcs.station import GroundStation, StationConfig
from planner.config import load_scenario, resolve_scenario_path
from swarmtrack.launch import stop_process

STATION_TIMEOUT_S = 240.0


def scenario(name: str = "paper") -> Any:
    return load_scenario(resolve_scenario_path(name))


def sim_command(base: int, extra: list[str]) -> list[str]:
    return [sys.executable, "-m", "swarmtrack", "sim", "paper", "--json", "--base-port", str(base),
            *extra]


def start_vehicle(base: int, k: int, extra: list[str]) -> subprocess.Popen[str]:
    """One emulator process for vehicle ``k`` only (its own simulator-channel listen port)."""
    cmd = sim_command(base, ["--vehicle", str(k), "--sim-listen-port", str(base - 25 - k),
                             *extra])
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


stop = stop_process


def run_station(base: int, duration_s: float, mission_dir: Path | None = None,
                side: Callable[[GroundStation], Awaitable[None]] | None = None,
                sc: Any = None, **kw: Any) -> tuple[GroundStation, dict[str, Any]]:
    """Run a station for ``duration_s`` of sim time (bounded in wall time) on the scenario
    ``sc`` (default the paper's)."""
    sc = scenario() if sc is None else sc
    config = StationConfig.local(len(sc.uavs), base, duration_s=duration_s,
                                 mission_dir=mission_dir, **kw)
    station = GroundStation(sc, config)

    async def main() -> dict[str, Any]:
        task = asyncio.create_task(side(station)) if side is not None else None
        try:
            return await asyncio.wait_for(station.run(), STATION_TIMEOUT_S)
        finally:
            if task is not None:
                task.cancel()
                try:
                    await task
                except asyncio.CancelledError:
                    pass

    summary = asyncio.run(main())
    return station, summary


def events(station: GroundStation, kind: str) -> list[dict[str, Any]]:
    assert station.recorder is not None
    return [e for e in station.recorder.events if e["kind"] == kind]
