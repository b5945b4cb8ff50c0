"""Fusion alignment and command logic without sockets (in-memory transport for commands)."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from gcs.fusion import Fusion, FusionConfig
from gcs.lifecycle import (
    Action,
    Goal,
    VehicleLifecycle,
    VehicleStatus,
    perform,
    request_streams,
)
from gcs.links import GcsLink, fake_pair
from swarmlink import swarmtrack as M

pytestmark = pytest.mark.unit

NAV = np.diag([1.0, 1.0, 2.25, 7.6e-5, 7.6e-5])


def odometry(t: float, east: float, north: float, up: float = 300.0) -> M.MAVLink_message:
    nan = [math.nan] * 21
    return M.MAVLink_odometry_message(int(t * 1e6), 1, 1, north, east, -up, [1, 0, 0, 0],
                                      0, 0, 0, 0, 0, 0, nan, nan, 0, 0, 100)


def radar(t: float, rng: float = 100.0) -> M.MAVLink_message:
    # target 100 m to the left of a UAV heading north (yaw 0 NED): az +90°, below
    el = -math.asin(300.0 / rng) if rng > 300 else -1.2
    return M.MAVLink_swarmtrack_radar_message(int(t * 1e6), 0, rng, math.pi / 2, el,
                                              0.01, 3e-4, 3e-4)


def _fusion() -> Fusion:
    return Fusion(FusionConfig(dt_s=0.1), NAV)


def test_lockstep_fuses_one_instant_per_step_with_the_reports_as_fixes() -> None:
    f = _fusion()
    for t in (0.0, 0.1, 0.2):
        f.on_message(0, odometry(t, 0.0, 2 * t))
    f.on_message(0, radar(0.1, 320.0))
    f.on_message(0, radar(0.2, 320.0))  # of the next step
    (inst,) = f.instants(0.1, [0])
    assert inst.t_s == 0.1 and len(inst.observations) == 1
    assert np.allclose(inst.observations[0].uav_mean[:3], [0.0, 0.2, 300.0])
    assert inst.ages_s == {0: 0.0}  # the report of 0.1: a fix
    (inst,) = f.instants(0.2, [0])
    assert inst.t_s == 0.2 and len(inst.observations) == 1


def _delayed() -> Fusion:
    return Fusion(FusionConfig(dt_s=0.1, horizon_s=0.2), NAV)


def test_late_and_reordered_samples_inside_the_horizon_are_fused_in_time_order() -> None:
    f = _delayed()
    for t in (0.0, 0.1, 0.2, 0.3):
        f.on_message(0, odometry(t, 0.0, 10 * t))
    assert f.instants(0.3, [0])[-1].t_s == 0.1  # the horizon: 0.2 s behind the step
    f.on_message(0, radar(0.25, 320.0))  # arrives before an older return
    f.on_message(0, radar(0.15, 320.0))
    f.on_message(0, odometry(0.4, 0.0, 4.0))
    got = f.instants(0.4, [0])
    assert [i.t_s for i in got] == [0.15, 0.2]  # in time order; 0.25 waits for its turn
    (obs,) = got[0].observations
    assert np.allclose(obs.uav_mean[:3], [0.0, 1.5, 300.0])  # interpolated at 0.15
    assert got[0].ages_s[0] == pytest.approx(0.05)  # between reports: no fix
    # the report it stands for lies a Brownian bridge from it: (t − t_a)(t_b − t)/(t_b − t_a)
    assert obs.pose_spread_s == pytest.approx(0.05 * 0.05 / 0.1)
    assert got[1].ages_s[0] == 0.0 and got[1].observations == []
    assert f.counters.radar_late_used == 1  # arrived after the step at 0.3 ran
    f.on_message(0, radar(0.12, 320.0))  # behind the horizon already fused
    f.on_message(0, odometry(0.18, 0.0, 1.8))
    got = f.instants(0.5, [0])
    assert [i.t_s for i in got] == [0.25, 0.3] and len(got[0].observations) == 1
    assert f.counters.radar_stale_dropped == 1 and f.counters.odometry_late == 1
    assert got[0].observations[0].pose_spread_s == pytest.approx(0.025)  # 0.2 and 0.3 around
    assert f.counters.radar_late_used == 2
    assert sorted(v for _, _, v in f.take_verdicts()) == ["stale", "used_late", "used_late"]


def test_misaligned_streams_each_sample_fused_at_its_own_time() -> None:
    """ODOMETRY at 30 Hz from 0.01 s, radar at 10 Hz 0.037 s after the reports' grid."""
    f = _delayed()
    odo = [round(0.01 + k / 30, 6) for k in range(40)]
    rad = [round(0.037 + 0.1 * k, 6) for k in range(12)]
    for t in sorted(odo + rad):
        f.on_message(0, odometry(t, 0.0, 10 * t) if t in odo else radar(t, 320.0))
    got = f.instants(1.0, [0])
    times = [i.t_s for i in got]
    assert times == sorted(t for t in set(odo + rad) if 0.6 < t <= 0.8 + 1e-9)
    for inst in got:
        is_report = inst.t_s in odo
        assert (inst.ages_s[0] == 0.0) == is_report
        assert bool(inst.observations) == (inst.t_s in rad)
        assert inst.beliefs[0].mean[1] == pytest.approx(10 * inst.t_s)


def test_gate_drops_a_fix_far_from_the_track() -> None:
    f = _fusion()
    f.on_message(0, odometry(0.1, 0.0, 0.0))
    f.on_message(0, radar(0.1, 320.0))
    far = (np.array([5000.0, 0.0]), np.eye(2))
    (inst,) = f.instants(0.1, [0], lambda t: far)
    assert inst.observations == [] and f.counters.radar_gated == 1


def test_silent_vehicle_leaves_and_rejoins_and_clock_resets() -> None:
    f = _fusion()
    for k in range(40):
        t = 0.1 * k
        f.on_message(0, odometry(t, 0, 0))
        if t <= 0.5:
            f.on_message(1, odometry(t, 10, 0))
    assert f.members(3.4) == [0, 1]
    assert f.members(3.5) == [0]  # 3 s after its last message
    f.on_message(1, odometry(0.0, 10, 0))  # rebooted: its time starts again at 0
    assert f.counters.clock_resets == 1
    assert f.vehicles[1].offset_s == f.now_s
    assert f.members(f.now_s or 0.0) == [0, 1]
    assert f.take_events()[0][1] == "vehicle_clock_reset"


def sim_step(step: int, vehicle_t: float) -> M.MAVLink_message:
    return M.MAVLink_swarmtrack_sim_step_message(int(round(vehicle_t * 1e6)), step, 100000, 0)


def test_vehicle_clocks_seconds_apart_are_mapped_by_their_steps() -> None:
    """Vehicle 1 booted 5 s before the world, vehicle 3 12.25 s: each on the world's clock
    from its first step, what it sent before moved with it, no reset."""
    f = _fusion()
    for k in (1, 2):
        for index, offset in ((0, 5.0), (1, 0.0), (2, 12.25)):
            f.on_message(index, odometry(offset + 0.1 * k, 10.0 * index, 0))
            f.on_message(index, radar(offset + 0.1 * k, 320.0))
            f.on_message(index, sim_step(k, offset + 0.1 * k))
    assert f.now_s == pytest.approx(0.2)
    for index in range(3):
        assert [p.t_s for p in f.vehicles[index].poses] == [0.1, 0.2]
    assert [v.offset_s for v in f.vehicles.values()] == [-5.0, 0.0, -12.25]
    assert f.counters.clock_resets == 0 and f.members(0.2) == [0, 1, 2]
    got = f.instants(0.1, [0, 1, 2]) + f.instants(0.2, [0, 1, 2])
    assert [i.t_s for i in got] == [0.1, 0.2]
    assert all(len(i.observations) == 3 for i in got)
    kinds = [e[1] for e in f.take_events()]
    assert kinds == ["vehicle_clock_synced", "vehicle_clock_synced"]


def test_autopilot_clocks_without_steps_are_mapped_by_the_least_delayed_message() -> None:
    """PX4 autopilots count from their own boot and send no SWARMTRACK_SIM_STEP: clocks 1.3 s
    ahead and 0.8 s behind (inside the 2 s jump rule, so never re-offset by it) are put on
    the mission clock within a millisecond by the arrival times (5–30 ms of link delay, 30 s
    of ODOMETRY at 10 Hz)."""
    rng = np.random.default_rng(3)
    f = _fusion()
    offsets = (0.0, 1.3, -0.8)
    for k in range(1, 300):
        world = 10.0 + 0.1 * k
        for index, off in enumerate(offsets):
            arrival = 500.0 + world + rng.uniform(0.005, 0.030)
            f.on_message(index, odometry(world + off, 10.0 * index, 0.0), arrival)
    for index, off in enumerate(offsets):
        assert f.vehicles[index].offset_s == pytest.approx(-off, abs=1e-3)
        assert f.vehicles[index].poses[-1].t_s == pytest.approx(39.9, abs=1e-3)
    assert f.counters.clock_resets == 0
    blind = _fusion()  # the same without arrival times: 1.3 s off, unnoticed
    for k in range(1, 10):
        for index, off in enumerate(offsets):
            blind.on_message(index, odometry(10.0 + 0.1 * k + off, 0.0, 0.0))
    assert blind.vehicles[1].poses[-1].t_s == pytest.approx(10.9 + 1.3)  # world 10.9


def _status(armed: bool, main: int, sub: int = 0) -> VehicleStatus:
    return VehicleStatus(armed, (main, sub), False)


def test_lifecycle_streams_first_then_arms_then_offboard_and_retries() -> None:
    lc = VehicleLifecycle(1, min_setpoints=2, confirm_s=2.0, retry_s=1.0)
    loiter = _status(False, 4, 3)
    assert lc.next_action(loiter, 0.0) is None  # no setpoints yet: PX4 would deny
    lc.note_setpoint()
    lc.note_setpoint()
    assert lc.next_action(loiter, 0.2) == Action.ARM
    lc.started(Action.ARM)
    assert lc.next_action(loiter, 0.2) is None  # in flight
    lc.finished(Action.ARM, False, 0.3)  # refused
    assert lc.next_action(loiter, 0.5) is None and lc.next_action(loiter, 1.3) == Action.ARM
    armed = _status(True, 4, 3)
    assert lc.next_action(armed, 1.4) == Action.OFFBOARD
    lc.started(Action.OFFBOARD)
    lc.finished(Action.OFFBOARD, True, 1.5)
    assert lc.next_action(armed, 2.0) is None  # waiting for the heartbeat to confirm
    assert lc.next_action(armed, 3.6) == Action.OFFBOARD  # fell back (failsafe): again
    assert lc.next_action(_status(True, 6), 3.6) is None
    lc.set_goal(Goal.HOLD)
    assert lc.next_action(_status(True, 6), 4.0) == Action.LOITER
    assert lc.next_action(_status(True, 4, 3), 4.0) is None


def test_perform_reports_refusals_over_the_in_memory_transport() -> None:
    async def main() -> list[tuple[bool, str, dict[str, object]]]:
        gcs_t, uav_t = fake_pair()
        link = GcsLink(gcs_t, clock=lambda: 0.0, heartbeat_period_s=None)
        link.start()
        uav = M.MAVLink(None, 1, 1)
        results = iter([M.MAV_RESULT_DENIED, M.MAV_RESULT_ACCEPTED])
        await link.handle_datagram(M.MAVLink_heartbeat_message(1, 12, 0, 0, 3, 3).pack(uav),
                                   ("10.0.0.2", 14580))
        vehicle = await link.wait_vehicle(1, timeout_s=1)

        def answer(d):  # type: ignore[no-untyped-def]
            msgs = M.MAVLink(None).parse_buffer(d.data) or []
            for m in msgs:
                if m.get_type() == "COMMAND_LONG":
                    ack = M.MAVLink_command_ack_message(m.command, next(results), 0, 0, 255, 190)
                    gcs_t.inject(ack.pack(uav), ("10.0.0.2", 14580))
        gcs_t._handler = answer
        out = [await perform(vehicle, Action.OFFBOARD), await perform(vehicle, Action.ARM)]
        await link.close()
        return out
    refused, accepted = asyncio.run(main())
    assert refused[0] is False and refused[1] == "command_refused"
    assert refused[2]["result_name"] == "MAV_RESULT_DENIED"
    assert accepted[:2] == (True, "command_accepted")


def test_stream_rates_are_asked_and_a_refusal_reported() -> None:
    """Each SET_MESSAGE_INTERVAL goes to the vehicle's own ids with the interval in µs; a
    refused one, and a name outside the dialect, are reported and the next still asked."""
    async def main() -> tuple[list[tuple[str, dict[str, object]]], list[tuple[float, float]]]:
        gcs_t, uav_t = fake_pair()
        link = GcsLink(gcs_t, clock=lambda: 0.0, heartbeat_period_s=None)
        link.start()
        uav = M.MAVLink(None, 7, 1)
        await link.handle_datagram(M.MAVLink_heartbeat_message(1, 12, 0, 0, 3, 3).pack(uav),
                                   ("10.0.0.2", 14580))
        vehicle = await link.wait_vehicle(7, timeout_s=1)
        asked: list[tuple[float, float]] = []
        results = iter([M.MAV_RESULT_UNSUPPORTED, M.MAV_RESULT_ACCEPTED])

        def answer(d):  # type: ignore[no-untyped-def]
            for m in M.MAVLink(None).parse_buffer(d.data) or []:
                if m.get_type() == "COMMAND_LONG" and m.target_system == 7:
                    assert m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL
                    asked.append((m.param1, m.param2))
                    ack = M.MAVLink_command_ack_message(m.command, next(results), 0, 0, 255, 190)
                    gcs_t.inject(ack.pack(uav), ("10.0.0.2", 14580))
        gcs_t._handler = answer
        out = await request_streams(vehicle, {"ATTITUDE": 1.0, "NOT_A_MESSAGE": 1.0,
                                              "GLOBAL_POSITION_INT": 0.0})
        await link.close()
        return out, asked
    out, asked = asyncio.run(main())
    assert asked == [(M.MAVLINK_MSG_ID_ATTITUDE, 1e6), (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, -1.0)]
    assert out[0][0] == "stream_rate_refused"
    assert out[0][1]["result_name"] == "MAV_RESULT_UNSUPPORTED"
    assert out[1][0] == "stream_rate_failed" and "NOT_A_MESSAGE" in out[1][1]["error"]
    assert out[2][0] == "stream_rate_set" and out[2][1]["message"] == "GLOBAL_POSITION_INT"


def test_bad_odometry_is_counted_and_reported_once_and_changes_nothing() -> None:
    f = _fusion()
    f.on_message(0, odometry(0.0, 0.0, 0.0))
    bad_q = odometry(0.1, 5.0, 5.0)
    bad_q.q = [1.0, 0.5, 0.0, 0.0]  # not of unit norm
    bad_frame = odometry(0.2, 5.0, 5.0)
    bad_frame.frame_id = M.MAV_FRAME_BODY_FRD
    assert f.on_message(0, bad_q) is None and f.on_message(0, bad_frame) is None
    assert f.counters.odometry_rejected == 2
    events = f.take_events()
    assert [e[1] for e in events] == ["odometry_rejected"]
    assert "unit norm" in events[0][2]["reason"] and events[0][2]["system_id"] == 1
    assert [p.t_s for p in f.vehicles[0].poses] == [0.0]  # nothing else changed
    assert f.on_message(0, odometry(0.3, 6.0, 0.0)) == "ODOMETRY"
    assert len(f.vehicles[0].poses) == 2


@pytest.mark.parametrize(("age_s", "restored"), [(15.0, True), (59.0, True), (61.0, False)])
def test_a_restarted_station_resumes_an_old_track_as_lost(age_s: float,
                                                          restored: bool) -> None:
    """Found by ``swarmtrack bench faults`` (station killed for 15 s): a track older than
    ``lost_after_s`` was dropped, the vehicles had loitered away from the target, and the
    mission never reacquired it (``target_not_acquired``). Now a track up to
    ``tracker.restore_max_age_s`` old is resumed, predicted across the gap by the first step,
    and flown to as a lost track."""
    from gcs.mission import MissionRecorder, Resumable
    from gcs.records.reader import Estimate, MissionSnapshot
    from gcs.station import GroundStation, StationConfig
    from planner.config import load_scenario

    sc = load_scenario("scenarios/paper.toml")
    station = GroundStation(sc, StationConfig.local(3))
    station.recorder = MissionRecorder(sc, None, None)
    mean = np.array([100.0, 50.0, 0.3, 10.0, 0.0])
    snap = MissionSnapshot(1, "paper", {}, "", "running", 10.0, 10.0,
                           estimates={"target": Estimate(10.0, mean, np.eye(5))})
    station._restore(Resumable(1, 0.0, snap), 10.0 + age_s)
    kinds = [e["kind"] for e in station.recorder.events]
    if restored:
        assert kinds == ["track_restored"] and station.pipeline.ukf is not None
        assert station.control.last_t == 10.0  # the first step predicts across the gap
        assert station.pipeline.last_seen_s == 10.0  # lost until a fix
    else:
        assert kinds == ["track_not_restored"] and station.pipeline.ukf is None


@pytest.mark.parametrize("mode", ["optimise", "standoff", None])
def test_a_restarted_station_resumes_the_abeam_formation_flown(mode: str | None) -> None:
    """The paper's swarm flies α ≈ 0.40 rad, not the configured 0.52 (its outer slots 12 m
    from the configured ones): a restarted station started the formation from the
    configured one, so its references jumped by that much and came back at the rate limit.
    The stored abeam formation is resumed with the track; an orbit's row (its spacing and
    radius) or a row without a mode (an older store) is not."""
    from gcs.mission import MissionRecorder, Resumable
    from gcs.records.reader import Estimate, MissionSnapshot
    from gcs.station import GroundStation, StationConfig
    from planner.config import load_scenario

    sc = load_scenario("scenarios/paper.toml")
    station = GroundStation(sc, StationConfig.local(3))
    station.recorder = MissionRecorder(sc, None, None)
    mean = np.array([100.0, 50.0, 0.3, 20.0, 0.0])
    row = {"t_s": 10.0, "alpha_rad": 0.40, "range_m": 95.0, "rotation_rad": 0.01,
           "fim_logdet": 12.0, "feasible": True, "mode": mode}
    snap = MissionSnapshot(1, "paper", {}, "", "running", 10.0, 10.0,
                           estimates={"target": Estimate(10.0, mean, np.eye(5))},
                           formation=row)
    station._restore(Resumable(1, 0.0, snap), 12.0)
    (event,) = station.recorder.events
    previous = station.pipeline.formation.previous
    if mode == "optimise":
        assert previous is not None and previous.tolist() == [0.40, 95.0, 0.01]
        assert event["formation"] == [0.4, 95.0, 0.01]
    else:
        assert previous is None and event["formation"] is None
