"""The emulators' mission protocol and mission flight, without sockets
(``vehicle_sim/mission.py``, ``vehicle_sim/mission_flight.py``). Issue 18: MISSION_COUNT,
MISSION_CLEAR_ALL, MISSION_REQUEST_INT and MISSION_SET_CURRENT got no reply at all."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from planner.config import load_scenario
from planner.frames import enu_to_geodetic
from swarmlink import px4 as modes
from swarmlink import swarmtrack as M
from vehicle_sim.mission import MAX_RETRIES, REQUEST_TIMEOUT_S, MissionProtocol
from vehicle_sim.vehicle import ACCEPTED, DENIED, Vehicle

pytestmark = pytest.mark.unit

GCS = (245, 190)
SC = load_scenario("scenarios/paper.toml")


def _from_gcs(msg: Any) -> Any:
    msg._header.srcSystem, msg._header.srcComponent = GCS
    return msg


def _item(seq: int, e_m: float, n_m: float, alt_m: float = 300.0,
          command: int = M.MAV_CMD_NAV_WAYPOINT, mission_type: int = 0, as_int: bool = True,
          frame: int = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, **params: float) -> Any:
    o = SC.origin
    lat, lon, _ = enu_to_geodetic([e_m, n_m, 0.0], o.lat_deg, o.lon_deg, o.alt_m)
    p = [params.get(f"param{k}", 0.0) for k in range(1, 5)]
    if as_int:
        msg = M.MAVLink_mission_item_int_message(1, 1, seq, frame, command, 0, 1, *p,
                                                 int(round(lat * 1e7)), int(round(lon * 1e7)),
                                                 alt_m, mission_type)
    else:
        msg = M.MAVLink_mission_item_message(1, 1, seq, frame, command, 0, 1, *p, lat, lon,
                                             alt_m, mission_type)
    return _from_gcs(msg)


def _count(n: int, mission_type: int = 0) -> Any:
    return _from_gcs(M.MAVLink_mission_count_message(1, 1, n, mission_type))


def _upload(proto: MissionProtocol, items: list[Any], mission_type: int = 0) -> list[Any]:
    out = [m for _, m in proto.on_count("ep", _count(len(items), mission_type), 0.0)]
    for it in items:
        out += [m for _, m in proto.on_item("ep", it, 0.0)]
    return out


def test_upload_requests_each_item_then_acks_and_download_returns_them() -> None:
    plans: list[tuple[int, int]] = []
    proto = MissionProtocol(on_plan=lambda t, items: plans.append((t, len(items))))
    out = _upload(proto, [_item(k, 100.0 * k, 0.0) for k in range(3)])
    assert [m.get_type() for m in out] == ["MISSION_REQUEST_INT"] * 3 + ["MISSION_ACK"]
    assert [m.seq for m in out[:3]] == [0, 1, 2]
    assert (out[0].target_system, out[0].target_component) == GCS
    assert out[-1].type == M.MAV_MISSION_ACCEPTED and plans == [(0, 3)]
    (_, count), = proto.on_request_list("ep", _from_gcs(M.MAVLink_mission_request_list_message(
        1, 1, 0)))
    assert count.get_type() == "MISSION_COUNT" and count.count == 3
    (_, item), = proto.on_request("ep", _from_gcs(M.MAVLink_mission_request_int_message(
        1, 1, 1, 0)))
    assert item.get_type() == "MISSION_ITEM_INT" and item.seq == 1
    (_, item), = proto.on_request("ep", _from_gcs(M.MAVLink_mission_request_message(1, 1, 2, 0)))
    assert item.get_type() == "MISSION_ITEM" and item.x == pytest.approx(
        proto.plans[0][2].lat_deg)
    (_, ack), = proto.on_request("ep", _from_gcs(M.MAVLink_mission_request_int_message(
        1, 1, 9, 0)))
    assert ack.get_type() == "MISSION_ACK" and ack.type == M.MAV_MISSION_INVALID_SEQUENCE


def test_refusals_are_the_protocols_own_never_silence() -> None:
    proto = MissionProtocol()
    out = _upload(proto, [_item(0, 0.0, 0.0), _item(1, 0.0, 0.0, command=M.MAV_CMD_DO_JUMP)])
    assert out[-1].get_type() == "MISSION_ACK" and out[-1].type == M.MAV_MISSION_UNSUPPORTED
    assert proto.plans[0] == [] and proto.upload is None  # nothing stored
    out = _upload(proto, [_item(0, 0.0, 0.0, frame=M.MAV_FRAME_LOCAL_NED)])
    assert out[-1].type == M.MAV_MISSION_UNSUPPORTED_FRAME
    out = _upload(proto, [_item(0, 0.0, 0.0, command=M.MAV_CMD_NAV_WAYPOINT, mission_type=1)],
                  mission_type=1)  # a waypoint is no fence item
    assert out[-1].type == M.MAV_MISSION_UNSUPPORTED and out[-1].mission_type == 1
    (_, ack), = proto.on_count("ep", _count(2, mission_type=7), 0.0)
    assert ack.type == M.MAV_MISSION_UNSUPPORTED
    (_, ack), = proto.on_request_list("ep", _from_gcs(M.MAVLink_mission_request_list_message(
        1, 1, 7)))
    assert ack.type == M.MAV_MISSION_UNSUPPORTED


def test_a_stalled_upload_is_requested_again_in_both_forms_then_cancelled() -> None:
    proto = MissionProtocol()
    proto.on_count("ep", _count(2), 0.0)
    assert proto.poll(REQUEST_TIMEOUT_S / 2) == []
    kinds = []
    t = 0.0
    for _ in range(MAX_RETRIES):
        t += REQUEST_TIMEOUT_S
        (_, msg), = proto.poll(t)
        kinds.append(msg.get_type())
    assert kinds[:2] == ["MISSION_REQUEST", "MISSION_REQUEST_INT"]  # for a GCS of either kind
    t += REQUEST_TIMEOUT_S
    (_, ack), = proto.poll(t)
    assert ack.type == M.MAV_MISSION_OPERATION_CANCELLED and proto.upload is None


def test_a_float_item_answer_switches_the_requests_and_clear_all_acks() -> None:
    proto = MissionProtocol()
    proto.on_count("ep", _count(2), 0.0)
    (_, req), = proto.on_item("ep", _item(0, 0.0, 0.0, as_int=False), 0.0)
    assert req.get_type() == "MISSION_REQUEST" and req.seq == 1
    (_, ack), = proto.on_item("ep", _item(1, 50.0, 0.0, as_int=False), 0.0)
    assert ack.type == M.MAV_MISSION_ACCEPTED and len(proto.plans[0]) == 2
    (_, ack), = proto.on_clear_all("ep", _from_gcs(M.MAVLink_mission_clear_all_message(
        1, 1, M.MAV_MISSION_TYPE_ALL)))
    assert ack.type == M.MAV_MISSION_ACCEPTED and proto.plans[0] == []


def _vehicle() -> Vehicle:
    v = Vehicle(SC, 0, np.random.default_rng(0), np.random.default_rng(1))
    v.noise = np.zeros(3)
    return v


def _fly(v: Vehicle, seconds: float, dt: float = 0.02) -> None:
    t = v._t_s
    for _ in range(int(round(seconds / dt))):
        t += dt
        v.step(dt, t)


def test_auto_mission_flies_its_items_in_order_and_reports_each() -> None:
    v = _vehicle()
    assert v.set_mode(modes.MISSION) == DENIED  # no mission yet: refused, as PX4 does
    x0, y0, z0 = (float(c) for c in v.state[:3])
    proto = MissionProtocol(on_plan=v.load_plan)
    items = [_item(0, x0 + 400.0, y0, z0),
             _item(1, 0.0, 0.0, command=M.MAV_CMD_DO_CHANGE_SPEED, param2=40.0),
             _item(2, x0 + 400.0, y0 + 400.0, z0 + 40.0),
             _item(3, x0, y0 + 400.0, z0 + 40.0, command=M.MAV_CMD_NAV_LOITER_TIME,
                   param1=10.0)]
    assert _upload(proto, items)[-1].type == M.MAV_MISSION_ACCEPTED
    assert v.set_mode(modes.MISSION) == ACCEPTED
    reached: list[int] = []
    for _ in range(200):
        _fly(v, 1.0)
        reached += v.flight.reached
        v.flight.reached = []
        if v.flight.complete:
            break
    assert reached == [0, 1, 2, 3] and v.flight.complete
    assert v.flight.speed_mps == 40.0
    assert abs(float(v.state[2]) - (z0 + 40.0)) < 5.0  # climbed to the later items' altitude
    _fly(v, 30.0)  # then circles where it finished, still in AUTO.MISSION
    assert v.mode == modes.MISSION and v.flight.state == M.MISSION_STATE_COMPLETE


def test_the_geofence_holds_a_vehicle_that_leaves_it() -> None:
    """The emulator's geofence (issue 16 asks for it too): a circle of 300 m about the
    vehicle's start; it flies out, and on the breach AUTO.LOITER (GF_ACTION 2) holds it."""
    v = _vehicle()
    x0, y0, z0 = (float(c) for c in v.state[:3])
    proto = MissionProtocol(on_plan=v.load_plan)
    fence = [_item(0, x0, y0, z0, command=M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, mission_type=1,
                   param1=300.0)]
    assert _upload(proto, fence, mission_type=1)[-1].type == M.MAV_MISSION_ACCEPTED
    assert v.fence.active and not v.fence.breached(np.array([x0, y0]))
    items = [_item(0, x0 + 1500.0 * math.cos(v.state[4]), y0 + 1500.0 * math.sin(v.state[4]),
                   z0)]
    _upload(proto, items)
    v.set_mode(modes.MISSION)
    _fly(v, 40.0)
    assert v.fence_breaches == 1 and v.mode == modes.LOITER
    assert any("Geofence breached" in e.text for e in v.events)
    assert float(np.hypot(v.state[0] - x0, v.state[1] - y0)) < 300.0 + 3 * 80.0


def test_speed_orbit_and_position_setpoints_refuse_what_cannot_be_flown() -> None:
    """The refusals of DO_CHANGE_SPEED, DO_ORBIT and position setpoints (MAVSDK's Go-to,
    Orbit, Change speed and Offboard position are tested end to end in
    ``tests/test_vehicle_sim_mavsdk.py``)."""
    from vehicle_sim.vehicle import FRAME_BODY_NED, FRAME_LOCAL_NED

    v = _vehicle()
    a = SC.airframe
    assert v.change_speed(a.speed_max_mps + 1.0) == DENIED
    assert v.change_speed(math.nan) == DENIED
    assert v.change_speed(-1.0) == ACCEPTED and v._speed_override_mps is None  # unchanged
    assert v.change_speed(30.0) == ACCEPTED and v._trim_speed() == 30.0
    assert v.orbit(None, 5.0, None, None) == DENIED  # tighter than a fixed wing can circle
    assert v.orbit(None, -200.0, 20.0, None) == ACCEPTED
    assert v.mode == modes.LOITER and v._loiter_ccw and v._loiter_radius_m == 200.0
    position_only = 0b0000_1111_1111_1000  # ignore velocity, acceleration, yaw rate
    assert v.offer_setpoint(FRAME_LOCAL_NED, position_only, (0.0, 0.0, 0.0), 0.0, 0.0,
                            (100.0, 200.0, -300.0)) is None
    assert v.setpoint is not None and v.setpoint.velocity_ned_mps is None
    assert v.setpoint.position_enu_m == (200.0, 100.0, 300.0)  # NED → ENU
    assert "body-frame" in (v.offer_setpoint(FRAME_BODY_NED, position_only, (0.0, 0.0, 0.0),
                                             0.0, 0.0, (1.0, 0.0, 0.0)) or "")
    assert "invalid position" in (v.offer_setpoint(FRAME_LOCAL_NED, position_only,
                                                   (0.0, 0.0, 0.0), 0.0, 0.0,
                                                   (math.nan, 0.0, 0.0)) or "")
    assert "required" in (v.offer_setpoint(FRAME_LOCAL_NED, 0b1111_1111_1111, (0.0, 0.0, 0.0),
                                           0.0, 0.0, (0.0, 0.0, 0.0)) or "")


def test_offboard_position_flies_to_the_point_and_circles_it() -> None:
    from vehicle_sim.vehicle import FRAME_LOCAL_NED

    v = _vehicle()
    x0, y0, z0 = (float(c) for c in v.state[:3])
    goal_enu = (x0 + 900.0, y0 - 600.0, z0 + 30.0)
    position_only = 0b0000_1111_1111_1000
    for k in range(1500):  # 60 s, the setpoint streamed at 25 Hz
        v.set_time(v._t_s)
        v.offer_setpoint(FRAME_LOCAL_NED, position_only, (0.0, 0.0, 0.0), 0.0, 0.0,
                         (goal_enu[1], goal_enu[0], -goal_enu[2]))
        if k == 1:
            assert v.set_mode(modes.OFFBOARD) == ACCEPTED
        _fly(v, 0.04)
    d = float(np.hypot(v.state[0] - goal_enu[0], v.state[1] - goal_enu[1]))
    assert v.mode == modes.OFFBOARD and d < 2.5 * 80.0, d
    assert abs(float(v.state[2]) - goal_enu[2]) < 5.0


def test_the_scenarios_geofence_is_the_emulators_from_the_start() -> None:
    """Issue 16, item 3: ``[envelope] geofence_xy_m`` is enforced by the emulators without an
    upload; a vehicle outside it breaches at once (GF_ACTION 3: RTL)."""
    far = ((5000.0, 5000.0), (6000.0, 5000.0), (6000.0, 6000.0), (5000.0, 6000.0))
    sc = SC.model_copy(update={"envelope": SC.envelope.model_copy(update={
        "geofence_xy_m": far})})
    v = Vehicle(sc, 0, np.random.default_rng(0), np.random.default_rng(1))
    assert v.fence.active
    v.params.set("GF_ACTION", M.MAV_PARAM_TYPE_INT32, _int32_wire(3))
    _fly(v, 0.1)
    assert v.fence_breaches == 1 and v.mode == modes.RTL


def _int32_wire(value: int) -> float:
    import struct

    return float(struct.unpack("<f", struct.pack("<i", value))[0])
