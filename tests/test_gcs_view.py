"""The station's published view (``gcs/view.py``): what the API reads, and nothing else; the
station's way in for other threads (``GroundStation.post``)."""

from __future__ import annotations

import dataclasses
import threading

import numpy as np
import pytest

from api.live import LiveStation
from gcs.station import GroundStation, StationConfig
from gcs.view import TrackLog, view_of
from planner.config import load_scenario

pytestmark = pytest.mark.unit


@pytest.fixture(scope="module")
def station() -> GroundStation:
    return GroundStation(load_scenario("scenarios/paper.toml"), StationConfig.local(3))


def test_the_api_reads_the_published_view_only(station: GroundStation) -> None:
    live = LiveStation(station)
    assert live.mission_time_s() is None and len(live.vehicles()) == 3
    station.view = dataclasses.replace(station.view, mission_time_s=42.0, steps=7,
                                       counters={**station.view.counters, "control_steps": 7.0})
    station.steps = 99  # internals move on; the API shows what was published
    assert live.mission_time_s() == 42.0 and live.counters()["control_steps"] == 7.0


def test_posted_changes_wait_for_the_station_loop(station: GroundStation) -> None:
    live = LiveStation(station)
    live.pause()
    assert not station.paused  # not run on the caller's thread
    assert len(station._posted) == 1  # queued until run() starts the station's loop
    station._posted.clear()


def test_track_pages_cost_the_page_and_are_consistent_across_threads() -> None:
    log = TrackLog()
    stop = threading.Event()

    def writer() -> None:
        k = 0
        while not stop.is_set() and k < 200_000:
            log.append(0.1 * k, np.full(5, float(k)), np.eye(2))
            k += 1

    t = threading.Thread(target=writer)
    t.start()
    try:
        for _ in range(2000):
            n = len(log)
            page = log.page(max(0, n - 50), 50)
            assert all(p[1][0] == round(p[0] / 0.1) for p in page)
    finally:
        stop.set()
        t.join()
    assert log.page(len(log) + 10, 5) == [] and len(log.page(0, 3)) == 3


def test_operator_changes_are_mission_events(station: GroundStation) -> None:
    """Issue 18: formation and obstacle changes were not in the mission store."""
    from planner.config import ObstacleConfig

    live = LiveStation(station)
    station._posted.clear()
    station._pending_events.clear()
    live.set_formation_config(station.scenario.formation.model_copy(update={"mode": "fixed"}))
    live.add_obstacle(ObstacleConfig(center_xy_m=(10.0, 20.0), height_m=50.0, radius_m=5.0))
    for action in station._posted:  # what the station's loop runs between two steps
        action()
    station._posted.clear()
    kinds = [e[1] for e in station._pending_events]
    assert kinds == ["formation_changed", "obstacles_changed"]
    assert station._pending_events[1][2]["obstacles"][-1]["center_xy_m"] == [10.0, 20.0]
    assert station.pipeline.formation.cfg.mode == "fixed"


def test_operator_commands_take_one_vehicle_out_and_back() -> None:
    """Issue 18: per-vehicle operator commands (hold, RTL, leave, rejoin)."""
    from gcs.lifecycle import Goal
    from gcs.operator import CommandVehicle, Pause, Resume, apply

    station = GroundStation(load_scenario("scenarios/paper.toml"), StationConfig.local(3))
    station.members = [0, 1, 2]
    apply(station, CommandVehicle(2, "rtl"))
    assert station.members == [0, 2] and station.released == {1: Goal.RTL}
    assert station.lifecycles[1].goal is Goal.RTL
    apply(station, Pause())
    assert station.lifecycles[1].goal is Goal.RTL and station.lifecycles[0].goal is Goal.HOLD
    apply(station, Resume())
    assert station.lifecycles[1].goal is Goal.RTL and station.lifecycles[0].goal is Goal.TRACK
    view = view_of(station)
    assert view.vehicles[1].operator_goal == "rtl" and view.vehicles[0].operator_goal is None
    apply(station, CommandVehicle(2, "rejoin"))
    assert station.released == {} and station.lifecycles[1].goal is Goal.TRACK
    kinds = [e[1] for e in station._pending_events]
    assert kinds == ["vehicle_left_formation", "vehicle_released", "vehicle_rejoined"]
