"""The control loop owns its time (issue 14, "What broke" 1, 2): the station flies on its own
thread and event loop, so the API's loop can be blocked outright — as a huge body or a
flood of stream clients once blocked it — and the control steps go on; the API reads only
what the station publishes, and its changes reach the station between steps."""

from __future__ import annotations

import asyncio
import os
import time

import pytest

from api.service import MissionService
from api.station_process import StationLauncher
from gcs.station import StationConfig
from planner.config import load_scenario, resolve_scenario_path
from swarmtrack.launch import free_base_port, launch_sim

pytestmark = pytest.mark.integration


def test_a_blocked_api_loop_does_not_stop_the_control_steps() -> None:
    base = free_base_port(3)
    path = resolve_scenario_path("paper")
    with launch_sim("paper", base, ["--speed", "1", "--duration", "90"]):
        config = StationConfig.local(3, base, duration_s=60.0, discover_timeout_s=20.0)
        here = os.sched_getaffinity(0)
        # the mission on a CPU of its own (SWARMTRACK_API_STATION_CPUS) where there are two
        cpus = frozenset({max(here)}) if len(here) >= 2 else None
        launcher = StationLauncher(config, cpus)
        service = MissionService(launcher)
        mission = service.add(load_scenario(path), f"file:{path}", path, duration_s=60.0)

        async def main() -> tuple[int, int, bool, bool]:
            service.act(mission.id, "start")
            flight = mission.flight
            assert flight is not None
            while flight.view.steps < 20:  # type: ignore[attr-defined]
                await asyncio.sleep(0.05)
            pid = launcher.feeds[-1].process.pid
            assert pid is not None
            assert os.sched_getaffinity(pid) == (cpus or here)
            before = flight.view.steps  # type: ignore[attr-defined]
            time.sleep(3.0)  # the API's loop does nothing at all for 3 s
            after = flight.view.steps  # type: ignore[attr-defined]
            service.act(mission.id, "pause")  # reaches the station between two steps
            deadline = time.monotonic() + 5.0
            while not flight.view.paused and time.monotonic() < deadline:  # type: ignore[attr-defined]
                await asyncio.sleep(0.05)
            paused = flight.view.paused  # type: ignore[attr-defined]
            service.act(mission.id, "abort")
            await asyncio.wait_for(mission.finished.wait(), 30.0)
            return before, after, paused, flight.view.ended  # type: ignore[attr-defined]

        before, after, paused, ended = asyncio.run(main())
    assert after - before >= 15, (before, after)  # ~30 steps of 0.1 s in 3 s of real time
    assert paused and ended
    assert mission.state.value == "aborted"


def test_silent_vehicles_read_stale_and_leave_the_formation() -> None:
    """Issue 14, "What broke" 4: with every vehicle silent the mission clock stops, and the
    API used to show three healthy members for minutes."""
    import os
    import signal

    base = free_base_port(3)
    path = resolve_scenario_path("paper")
    with launch_sim("paper", base, ["--speed", "1", "--duration", "90"]) as sim:
        config = StationConfig.local(3, base, duration_s=60.0, discover_timeout_s=20.0)
        service = MissionService(StationLauncher(config))
        mission = service.add(load_scenario(path), f"file:{path}", path, duration_s=60.0)

        async def main() -> tuple[list[bool], list[bool], float]:
            service.act(mission.id, "start")
            flight = mission.flight
            assert flight is not None
            while flight.view.steps < 20:  # type: ignore[attr-defined]
                await asyncio.sleep(0.05)
            assert all(v.in_formation for v in flight.vehicles())
            os.kill(sim.proc.pid, signal.SIGSTOP)  # every vehicle falls silent at once
            t0 = time.monotonic()
            try:
                while time.monotonic() - t0 < 8.0:
                    vehicles = flight.vehicles()
                    if all(v.stale for v in vehicles):
                        break
                    await asyncio.sleep(0.1)
                waited = time.monotonic() - t0
                vehicles = flight.vehicles()
            finally:
                os.kill(sim.proc.pid, signal.SIGCONT)
            service.act(mission.id, "abort")
            await asyncio.wait_for(mission.finished.wait(), 30.0)
            return [v.stale for v in vehicles], [v.in_formation for v in vehicles], waited

        stale, members, waited = asyncio.run(main())
    assert stale == [True] * 3 and members == [False] * 3
    assert 3.0 <= waited < 6.0
