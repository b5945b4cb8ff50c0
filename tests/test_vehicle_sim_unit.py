"""Vehicle state machine, inner loop, parameters and parser, without sockets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.config import load_scenario, resolve_scenario_path
from planner.frames import ned_to_enu
from swarmlink import px4 as modes
from swarmlink import swarmtrack as mavlink
from vehicle_sim.link import LinkStats, split_frames
from vehicle_sim.params import MAV_PARAM_TYPE_INT32, Param, decode_value, encode_value
from vehicle_sim.vehicle import ACCEPTED, DENIED, Vehicle
from vehicle_sim.world import World

pytestmark = pytest.mark.unit

IGNORE_POS_ACC = 1 | 2 | 4 | 64 | 128 | 256


@pytest.fixture(scope="module")
def scenario():  # type: ignore[no-untyped-def]
    return load_scenario(resolve_scenario_path("paper"))


def _vehicle(scenario, index=0) -> Vehicle:  # type: ignore[no-untyped-def]
    return Vehicle(scenario, index, np.random.default_rng(1), np.random.default_rng(2))


def _fly(v: Vehicle, t0: float, seconds: float, setpoint=None) -> float:  # type: ignore[no-untyped-def]
    dt, t = 0.02, t0
    for i in range(int(round(seconds / dt))):
        if i % 5 == 0:
            v.draw_process_noise()
            if setpoint is not None:
                v.set_time(t)
                assert v.offer_setpoint(*setpoint) is None
        t += dt
        v.step(dt, t)
    return t


@pytest.mark.parametrize(("mode", "main", "sub", "name"), [
    (modes.OFFBOARD, 6, 0, "OFFBOARD"), (modes.LOITER, 4, 3, "AUTO.LOITER"),
    (modes.RTL, 4, 5, "AUTO.RTL"), (modes.LAND, 4, 6, "AUTO.LAND"),
    (modes.TAKEOFF, 4, 2, "AUTO.TAKEOFF"), (modes.POSCTL, 3, 0, "POSCTL"),
])
def test_px4_custom_mode_encoding(mode: modes.Px4Mode, main: int, sub: int, name: str) -> None:
    assert mode.custom_mode == (main << 16) | (sub << 24)
    assert modes.Px4Mode.from_custom_mode(mode.custom_mode) == mode
    assert mode.name == name
    assert modes.base_mode(mode, True) & 0x81 == 0x81
    assert not modes.base_mode(mode, False) & 0x80


def test_int32_params_are_encoded_bytewise() -> None:
    p = Param("COM_OBL_RC_ACT", 5, MAV_PARAM_TYPE_INT32)
    wire = encode_value(p)
    assert wire != 5.0 and np.float32(wire).tobytes() == np.int32(5).tobytes()
    assert decode_value(MAV_PARAM_TYPE_INT32, wire) == 5
    assert encode_value(Param("X", 1.25)) == 1.25


def test_offboard_velocity_is_tracked_within_limits(scenario) -> None:  # type: ignore[no-untyped-def]
    v = _vehicle(scenario)
    a = scenario.airframe
    sp = (1, IGNORE_POS_ACC | 2048, (-25.0, 0.0, -3.0), math.radians(180), 0.0)  # south, climb
    v.set_time(0.0)
    assert v.set_mode(modes.OFFBOARD) == DENIED  # no setpoints yet
    assert v.offer_setpoint(*sp) is None
    assert v.set_mode(modes.OFFBOARD) == ACCEPTED
    assert v.set_mode(modes.OFFBOARD) == ACCEPTED  # idempotent
    t = _fly(v, 0.0, 20.0, sp)
    assert v.mode == modes.OFFBOARD
    vel = ned_to_enu(np.array(v.setpoint.velocity_ned_mps))
    assert abs(v.state[4] - math.atan2(vel[1], vel[0])) < 0.05  # heading south
    assert v.state[3] == pytest.approx(math.atan2(3.0, 25.0), abs=0.02)
    assert abs(v.state[3]) <= a.pitch_limit_rad + 1e-12
    assert 20.0 < v.u_applied[0] < 30.0
    # too slow a command is clipped to the minimum speed
    slow = (1, IGNORE_POS_ACC | 2048, (-2.0, 0.0, 0.0), 0.0, 0.0)
    _fly(v, t, 2.0, slow)
    assert v.u_applied[0] >= a.speed_min_mps - 4 * a.speed_noise_mps


def test_yaw_rate_setpoint_turns_at_commanded_rate(scenario) -> None:  # type: ignore[no-untyped-def]
    v = _vehicle(scenario)
    sp = (1, IGNORE_POS_ACC | 1024, (0.0, 20.0, 0.0), 0.0, 0.2)  # NED +0.2 rad/s = clockwise
    v.set_time(0.0)
    v.offer_setpoint(*sp)
    v.set_mode(modes.OFFBOARD)
    b0 = float(v.state[4])
    _fly(v, 0.0, 2.0, sp)
    turned = (float(v.state[4]) - b0 + math.pi) % (2 * math.pi) - math.pi
    assert turned == pytest.approx(-0.4, abs=0.08)  # ENU yaw decreases


def test_offboard_loss_triggers_failsafe_loiter(scenario) -> None:  # type: ignore[no-untyped-def]
    v = _vehicle(scenario)
    sp = (1, IGNORE_POS_ACC | 2048, (0.0, 20.0, 0.0), 0.0, 0.0)
    v.set_time(0.0)
    v.offer_setpoint(*sp)
    v.set_mode(modes.OFFBOARD)
    v.events.clear()
    t = _fly(v, 0.0, 0.9)
    assert v.mode == modes.OFFBOARD
    _fly(v, t, 0.3)
    assert v.mode == modes.LOITER
    assert any("Failsafe" in e.text for e in v.events)
    # loiter keeps the vehicle circling near its entry point at minimum speed
    p0 = v.state[:2].copy()
    _fly(v, t + 0.3, 120.0)
    assert np.hypot(*(v.state[:2] - p0)) < 3 * v.params.value("NAV_LOITER_RAD")
    assert abs(v.state[2] - 300.0) < 5.0


@pytest.mark.parametrize("bad", [
    (1, IGNORE_POS_ACC | 2048, (math.nan, 0.0, 0.0), 0.0, 0.0),
    (1, IGNORE_POS_ACC | 2048, (1e6, 0.0, 0.0), 0.0, 0.0),
    (1, IGNORE_POS_ACC | 1024, (20.0, 0.0, 0.0), 0.0, math.inf),
    (6, IGNORE_POS_ACC | 2048, (20.0, 0.0, 0.0), 0.0, 0.0),  # global frame
    (1, 0b110111111000 | 8, (20.0, 0.0, 0.0), 0.0, 0.0),  # velocity ignored
], ids=["nan", "absurd", "inf-yaw-rate", "frame", "no-velocity"])
def test_invalid_setpoints_change_nothing(scenario, bad) -> None:  # type: ignore[no-untyped-def]
    v = _vehicle(scenario)
    good = (1, IGNORE_POS_ACC | 2048, (0.0, 20.0, 0.0), 0.0, 0.0)
    v.set_time(0.0)
    v.offer_setpoint(*good)
    before = v.setpoint
    assert v.offer_setpoint(*bad) is not None
    assert v.setpoint == before and v.rejected_setpoints == 1


def test_obstacle_crash_stops_the_vehicle() -> None:
    sc = load_scenario(resolve_scenario_path("paper_obstacles"))
    o = sc.obstacles[0]
    uav = sc.uavs[0].model_copy(update={"initial_position_m": (o.center_xy_m[0] - o.radius_m - 30,
                                                              o.center_xy_m[1], 300.0)})
    sc = sc.model_copy(update={"uavs": [uav]})
    v = _vehicle(sc)
    sp = (1, IGNORE_POS_ACC | 2048, (0.0, 20.0, 0.0), 0.0, 0.0)  # east, into O1
    v.set_time(0.0)
    v.offer_setpoint(*sp)
    v.set_mode(modes.OFFBOARD)
    _fly(v, 0.0, 5.0, sp)
    assert v.crashed and not v.armed
    assert any("obstacle 1" in e.text for e in v.events)
    frozen = v.state.copy()
    _fly(v, 5.0, 1.0)
    assert np.array_equal(frozen, v.state)
    assert v.set_mode(modes.LOITER) == DENIED


def test_land_then_takeoff(scenario) -> None:  # type: ignore[no-untyped-def]
    uav = scenario.uavs[0].model_copy(update={"initial_position_m": (0.0, 0.0, 20.0)})
    v = _vehicle(scenario.model_copy(update={"uavs": [uav]}))
    assert v.land() == ACCEPTED
    t = _fly(v, 0.0, 30.0)
    assert v.landed == 1 and not v.armed and not v.crashed
    assert v.arm(True) == ACCEPTED
    assert v.takeoff(50.0) == ACCEPTED
    _fly(v, t, 60.0)
    assert v.mode == modes.LOITER and abs(v.state[2] - 50.0) < 5.0


def test_disarm_in_air_is_denied(scenario) -> None:  # type: ignore[no-untyped-def]
    v = _vehicle(scenario)
    assert v.arm(True) == ACCEPTED
    assert v.arm(False) == DENIED and v.armed


def test_split_frames_survives_garbage_and_truncation() -> None:
    tx = mavlink.MAVLink(None, 255, 190)
    rx = mavlink.MAVLink(None, 1, 1)
    hb = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(tx)
    ping = mavlink.MAVLink_ping_message(7, 1, 0, 0).pack(tx)
    corrupt = bytearray(ping)
    corrupt[-1] ^= 0xFF
    data = b"\x00garbage\xfd" + hb[: len(hb) // 2] + bytes(corrupt) + hb + b"\xfe\x09" + ping
    stats = LinkStats()
    msgs = split_frames(rx, data, stats)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "PING"]
    assert stats.rx_bad_frames >= 2 and stats.rx_garbage_bytes > 0


def test_world_is_reproducible_and_radar_only_in_fov(scenario) -> None:  # type: ignore[no-untyped-def]
    def run() -> tuple[list[float], int]:
        w = World(scenario, seed=5)
        n_radar = 0
        for _ in range(50):
            w.begin_step()
            for _ in range(w.n_sub):
                for r in w.advance_substep():
                    n_radar += 1
                    z = r.measurement
                    off = abs((z[1] - scenario.radar.mount_yaw_rad + math.pi) % (2 * math.pi)
                              - math.pi)
                    assert off <= scenario.radar.hfov_rad / 2 + 0.1
            w.end_step()
        return [float(x) for x in w.vehicles[2].state] + list(w.target.state), n_radar

    a, na = run()
    b, nb = run()
    assert a == b and na == nb and na > 0
    single = World(scenario, seed=5, indices=[2])
    for _ in range(50):
        single.begin_step()
        for _ in range(single.n_sub):
            single.advance_substep()
        single.end_step()
    assert [float(x) for x in single.vehicles[0].state] + list(single.target.state) == a
