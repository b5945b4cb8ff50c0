"""The emulators' mission protocol: plans uploaded, downloaded, cleared, as PX4 answers.

Three plans per vehicle, kept apart by ``mission_type`` (MAV_MISSION_TYPE): the flight plan
(MISSION), the geofence (FENCE) and the rally points (RALLY). :class:`MissionProtocol` is the
protocol's state for one vehicle, without sockets: each ``on_*`` method takes a message and
returns the replies, :meth:`MissionProtocol.poll` the re-requests that are due.

Upload (the GCS starts it)::

    GCS  MISSION_COUNT(n, type) ─►
         ◄─ MISSION_REQUEST_INT(0)      (MISSION_REQUEST once the GCS answered with MISSION_ITEM)
    GCS  MISSION_ITEM_INT(0) ─►  …  ◄─ MISSION_REQUEST_INT(n−1)
    GCS  MISSION_ITEM_INT(n−1) ─►
         ◄─ MISSION_ACK(ACCEPTED | the error)

An item not answered within ``REQUEST_TIMEOUT_S`` is requested again (alternating the INT and
float forms, for a GCS that speaks only one), at most ``MAX_RETRIES`` times; then the upload
is abandoned with MISSION_ACK(OPERATION_CANCELLED). Each item is checked as it arrives —
its sequence, its command for the plan's type (:data:`SUPPORTED_COMMANDS`), its frame, its
coordinates — and the first bad one ends the upload with the matching MAV_MISSION_RESULT;
the stored plan changes only when all ``n`` items are in. A count of 0 clears the plan.

Download: MISSION_REQUEST_LIST → MISSION_COUNT; MISSION_REQUEST_INT / MISSION_REQUEST(seq) →
MISSION_ITEM_INT / MISSION_ITEM; an unknown sequence → MISSION_ACK(INVALID_SEQUENCE).
MISSION_CLEAR_ALL (type, or ALL) → MISSION_ACK(ACCEPTED). An unknown ``mission_type`` →
MISSION_ACK(UNSUPPORTED): never silence.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from swarmlink import swarmtrack as M

REQUEST_TIMEOUT_S = 0.5
MAX_RETRIES = 6
TYPES = (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY)
#: what each plan may hold (PX4's fixed-wing subset that the emulator flies or keeps)
SUPPORTED_COMMANDS = {
    M.MAV_MISSION_TYPE_MISSION: frozenset({
        M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_CMD_NAV_LOITER_TIME,
        M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_TAKEOFF,
        M.MAV_CMD_DO_CHANGE_SPEED}),
    M.MAV_MISSION_TYPE_FENCE: frozenset({
        M.MAV_CMD_NAV_FENCE_RETURN_POINT, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
        M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION}),
    M.MAV_MISSION_TYPE_RALLY: frozenset({M.MAV_CMD_NAV_RALLY_POINT}),
}
#: commands without a position (their x, y, z are not checked)
NO_POSITION = frozenset({M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_DO_CHANGE_SPEED})
GLOBAL_FRAMES = frozenset({M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                           M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
RELATIVE_FRAMES = frozenset({M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                             M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})


@dataclass(frozen=True)
class MissionItem:
    """One item as MISSION_ITEM_INT carries it (``x``, ``y``: degrees × 1e7)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7

    @classmethod
    def from_message(cls, msg: Any) -> MissionItem:
        """From MISSION_ITEM_INT, or MISSION_ITEM (degrees as floats)."""
        is_int = msg.get_msgId() == M.MAVLINK_MSG_ID_MISSION_ITEM_INT
        x = int(msg.x) if is_int else _deg_e7(float(msg.x))
        y = int(msg.y) if is_int else _deg_e7(float(msg.y))
        return cls(int(msg.seq), int(msg.frame), int(msg.command), int(msg.current),
                   int(msg.autocontinue), float(msg.param1), float(msg.param2),
                   float(msg.param3), float(msg.param4), x, y, float(msg.z),
                   int(getattr(msg, "mission_type", 0)))

    def to_message(self, target: tuple[int, int], as_int: bool = True) -> Any:
        args = (target[0], target[1], self.seq, self.frame, self.command, self.current,
                self.autocontinue, self.param1, self.param2, self.param3, self.param4)
        if as_int:
            return M.MAVLink_mission_item_int_message(*args, self.x, self.y, self.z,
                                                      self.mission_type)
        return M.MAVLink_mission_item_message(*args, self.lat_deg, self.lon_deg, self.z,
                                              self.mission_type)


def _deg_e7(deg: float) -> int:
    return int(round(deg * 1e7)) if math.isfinite(deg) and abs(deg) <= 360.0 else 2**31 - 1


def check_item(item: MissionItem, mission_type: int) -> int:
    """MAV_MISSION_ACCEPTED, or the MAV_MISSION_RESULT that refuses ``item``."""
    if item.command not in SUPPORTED_COMMANDS[mission_type]:
        return int(M.MAV_MISSION_UNSUPPORTED)
    params = (item.param1, item.param2, item.param3, item.param4, item.z)
    if any(math.isinf(p) for p in params):
        return int(M.MAV_MISSION_INVALID)
    if item.command in NO_POSITION:
        return int(M.MAV_MISSION_ACCEPTED)
    if item.frame not in GLOBAL_FRAMES:
        return int(M.MAV_MISSION_UNSUPPORTED_FRAME)
    if abs(item.x) > 900_000_000:
        return int(M.MAV_MISSION_INVALID_PARAM5_X)
    if abs(item.y) > 1_800_000_000:
        return int(M.MAV_MISSION_INVALID_PARAM6_Y)
    if not math.isfinite(item.z) and mission_type == M.MAV_MISSION_TYPE_MISSION:
        return int(M.MAV_MISSION_INVALID_PARAM7)
    return int(M.MAV_MISSION_ACCEPTED)


@dataclass
class _Upload:
    mission_type: int
    count: int
    peer: tuple[int, int]
    endpoint: Any
    items: list[MissionItem] = field(default_factory=list)
    as_int: bool = True
    requested_s: float = 0.0
    retries: int = 0


Reply = tuple[Any, Any]  # (endpoint, message)


class MissionProtocol:
    """One vehicle's plans and its side of the mission protocol (module docstring)."""

    def __init__(self, on_plan: Callable[[int, list[MissionItem]], None] | None = None) -> None:
        self.plans: dict[int, list[MissionItem]] = {t: [] for t in TYPES}
        self.on_plan = on_plan  # called with (type, items) when a plan is replaced
        self.upload: _Upload | None = None
        self.uploads_accepted = 0
        self.uploads_refused = 0

    def _set_plan(self, mission_type: int, items: list[MissionItem]) -> None:
        self.plans[mission_type] = items
        if self.on_plan is not None:
            self.on_plan(mission_type, items)

    @staticmethod
    def _ack(peer: tuple[int, int], result: int, mission_type: int) -> Any:
        return M.MAVLink_mission_ack_message(peer[0], peer[1], result, mission_type)

    def _request(self, up: _Upload, t_s: float) -> Any:
        up.requested_s = t_s
        seq = len(up.items)
        if up.as_int:
            return M.MAVLink_mission_request_int_message(up.peer[0], up.peer[1], seq,
                                                         up.mission_type)
        return M.MAVLink_mission_request_message(up.peer[0], up.peer[1], seq, up.mission_type)

    # -- upload -------------------------------------------------------------------------------
    def on_count(self, ep: Any, msg: Any, t_s: float) -> list[Reply]:
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = int(getattr(msg, "mission_type", 0))
        if mtype not in TYPES:
            return [(ep, self._ack(peer, M.MAV_MISSION_UNSUPPORTED, mtype))]
        count = int(msg.count)
        if count == 0:
            self.upload = None
            self._set_plan(mtype, [])
            return [(ep, self._ack(peer, M.MAV_MISSION_ACCEPTED, mtype))]
        if count > 500:
            return [(ep, self._ack(peer, M.MAV_MISSION_NO_SPACE, mtype))]
        # a new count restarts any upload in progress (the GCS's own retry of the count)
        self.upload = _Upload(mtype, count, peer, ep)
        return [(ep, self._request(self.upload, t_s))]

    def on_item(self, ep: Any, msg: Any, t_s: float) -> list[Reply]:
        up = self.upload
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = int(getattr(msg, "mission_type", 0))
        if up is None or peer != up.peer or mtype != up.mission_type:
            return []  # not the upload in progress (a late duplicate): PX4 ignores it too
        item = MissionItem.from_message(msg)
        if msg.get_msgId() == M.MAVLINK_MSG_ID_MISSION_ITEM:
            up.as_int = False  # this GCS answers with the float form: ask in that form
        if item.seq != len(up.items):
            if item.seq < len(up.items):
                return []  # a duplicate of one already stored
            return [(ep, self._request(up, t_s))]  # ask again for the one missing
        result = check_item(item, up.mission_type)
        if result != M.MAV_MISSION_ACCEPTED:
            self.upload = None
            self.uploads_refused += 1
            return [(ep, self._ack(peer, result, up.mission_type))]
        up.items.append(replace(item, mission_type=up.mission_type))
        up.retries = 0
        if len(up.items) < up.count:
            return [(ep, self._request(up, t_s))]
        self.upload = None
        self.uploads_accepted += 1
        self._set_plan(up.mission_type, up.items)
        return [(ep, self._ack(peer, M.MAV_MISSION_ACCEPTED, up.mission_type))]

    def poll(self, t_s: float) -> list[Reply]:
        """Re-request the awaited item of a stalled upload; give up after MAX_RETRIES."""
        up = self.upload
        if up is None or t_s - up.requested_s < REQUEST_TIMEOUT_S:
            return []
        if up.retries >= MAX_RETRIES:
            self.upload = None
            self.uploads_refused += 1
            return [(up.endpoint, self._ack(up.peer, M.MAV_MISSION_OPERATION_CANCELLED,
                                            up.mission_type))]
        up.retries += 1
        up.as_int = not up.as_int
        return [(up.endpoint, self._request(up, t_s))]

    # -- download, clear ----------------------------------------------------------------------
    def on_request_list(self, ep: Any, msg: Any) -> list[Reply]:
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = int(getattr(msg, "mission_type", 0))
        if mtype not in TYPES:
            return [(ep, self._ack(peer, M.MAV_MISSION_UNSUPPORTED, mtype))]
        return [(ep, M.MAVLink_mission_count_message(peer[0], peer[1], len(self.plans[mtype]),
                                                     mtype))]

    def on_request(self, ep: Any, msg: Any) -> list[Reply]:
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = int(getattr(msg, "mission_type", 0))
        if mtype not in TYPES:
            return [(ep, self._ack(peer, M.MAV_MISSION_UNSUPPORTED, mtype))]
        plan = self.plans[mtype]
        seq = int(msg.seq)
        if not 0 <= seq < len(plan):
            return [(ep, self._ack(peer, M.MAV_MISSION_INVALID_SEQUENCE, mtype))]
        as_int = msg.get_msgId() == M.MAVLINK_MSG_ID_MISSION_REQUEST_INT
        return [(ep, plan[seq].to_message(peer, as_int))]

    def on_clear_all(self, ep: Any, msg: Any) -> list[Reply]:
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = int(getattr(msg, "mission_type", 0))
        if mtype == M.MAV_MISSION_TYPE_ALL:
            for t in TYPES:
                self._set_plan(t, [])
        elif mtype in TYPES:
            self._set_plan(mtype, [])
        else:
            return [(ep, self._ack(peer, M.MAV_MISSION_UNSUPPORTED, mtype))]
        self.upload = None
        return [(ep, self._ack(peer, M.MAV_MISSION_ACCEPTED, mtype))]
