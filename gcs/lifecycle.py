"""Each vehicle's mission lifecycle: what mode it should be in, and the commands to get it there.

Goals: ``TRACK`` (armed, OFFBOARD, following the station's setpoints), ``HOLD`` (AUTO.LOITER —
a fixed wing cannot stop, so hold is PX4's loiter) or ``RTL`` (AUTO.RTL), set at the start,
on abort and at the end of the mission.

:meth:`VehicleLifecycle.next_action` is pure logic on the vehicle's last HEARTBEAT (armed flag,
PX4 mode, crash state) and sim time: PX4 refuses OFFBOARD unless setpoints are already
streaming, so in TRACK nothing is asked before ``min_setpoints`` setpoints were sent; then
ARM if disarmed, then OFFBOARD. After an accepted command the same command is not repeated for
``confirm_s`` (the next HEARTBEAT shows the new mode); a refused or unanswered command is
reported (an event with the MAV_RESULT or the timeout) and retried after ``retry_s``, never
dropped silently. A vehicle that falls out of OFFBOARD (its offboard-loss failsafe, or a
reboot) is put back by the same rule.

:func:`perform` sends the command over a :class:`~gcs.links.vehicle.VehicleLink` and turns the
outcome into an event record. :func:`request_streams` asks a vehicle's link for the telemetry
rates the station wants (each outcome an event record too).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any

from gcs.links.errors import CommandDenied, CommandTimeout, LinkError
from gcs.links.telemetry import MAV_MODE_FLAG_SAFETY_ARMED
from gcs.links.vehicle import VehicleLink
from swarmlink.px4 import Px4AutoSubMode, Px4MainMode

MAV_STATE_FLIGHT_TERMINATION = 7


class Goal(enum.Enum):
    TRACK = "track"
    HOLD = "hold"
    RTL = "rtl"


class Action(enum.Enum):
    ARM = "arm"
    OFFBOARD = "offboard"
    LOITER = "loiter"
    RTL = "rtl"


_MODES: dict[Action, tuple[int, int]] = {
    Action.OFFBOARD: (Px4MainMode.OFFBOARD, 0),
    Action.LOITER: (Px4MainMode.AUTO, Px4AutoSubMode.LOITER),
    Action.RTL: (Px4MainMode.AUTO, Px4AutoSubMode.RTL),
}


@dataclass(frozen=True)
class VehicleStatus:
    """What one HEARTBEAT says: armed, PX4 ``(main, sub)`` mode, flight termination."""

    armed: bool
    mode: tuple[int, int]
    terminated: bool

    @classmethod
    def from_heartbeat(cls, hb: Any) -> VehicleStatus:
        custom = int(hb.custom_mode)
        return cls(bool(int(hb.base_mode) & MAV_MODE_FLAG_SAFETY_ARMED),
                   ((custom >> 16) & 0xFF, (custom >> 24) & 0xFF),
                   int(hb.system_status) == MAV_STATE_FLIGHT_TERMINATION)

    def in_mode(self, action: Action) -> bool:
        main, sub = _MODES[action]
        return self.mode[0] == main and (main != Px4MainMode.AUTO or self.mode[1] == sub)


@dataclass
class VehicleLifecycle:
    """The goal of one vehicle and the bookkeeping of the commands towards it (sim seconds)."""

    system_id: int
    goal: Goal = Goal.TRACK
    min_setpoints: int = 2
    confirm_s: float = 2.0
    retry_s: float = 1.0
    setpoints_sent: int = 0
    in_flight: Action | None = None
    last_accepted: tuple[Action, float] | None = None
    retry_at_s: dict[Action, float] | None = None
    refusals: int = 0
    terminated_reported: bool = False

    def set_goal(self, goal: Goal) -> None:
        if goal != self.goal:
            self.goal = goal
            self.last_accepted = None
            self.retry_at_s = None

    def note_setpoint(self) -> None:
        self.setpoints_sent += 1

    def reset_stream(self) -> None:
        """Setpoints stopped (the vehicle left the formation): PX4 needs a new stream first."""
        self.setpoints_sent = 0

    def next_action(self, status: VehicleStatus | None, t_s: float) -> Action | None:
        """The command to send now, or None (nothing needed, waiting, or already in flight)."""
        if status is None or self.in_flight is not None or status.terminated:
            return None
        wanted = self._wanted(status)
        if wanted is None:
            return None
        if self.last_accepted is not None:
            action, at = self.last_accepted
            if action == wanted and t_s - at < self.confirm_s:
                return None
        if self.retry_at_s is not None and t_s < self.retry_at_s.get(wanted, -1e300):
            return None
        return wanted

    def _wanted(self, status: VehicleStatus) -> Action | None:
        if self.goal == Goal.TRACK:
            if self.setpoints_sent < self.min_setpoints:
                return None
            if not status.armed:
                return Action.ARM
            return None if status.in_mode(Action.OFFBOARD) else Action.OFFBOARD
        action = Action.LOITER if self.goal == Goal.HOLD else Action.RTL
        return None if status.in_mode(action) else action

    def started(self, action: Action) -> None:
        self.in_flight = action

    def finished(self, action: Action, accepted: bool, t_s: float) -> None:
        self.in_flight = None
        if accepted:
            self.last_accepted = (action, t_s)
            if self.retry_at_s is not None:
                self.retry_at_s.pop(action, None)
        else:
            self.refusals += 1
            self.retry_at_s = {**(self.retry_at_s or {}), action: t_s + self.retry_s}


async def perform(uav: VehicleLink, action: Action) -> tuple[bool, str, dict[str, Any]]:
    """Send ``action`` to ``uav``; returns ``(accepted, event kind, detail)``."""
    detail: dict[str, Any] = {"system_id": uav.system_id, "action": action.value}
    try:
        if action == Action.ARM:
            ack = await uav.arm()
        else:
            main, sub = _MODES[action]
            ack = await uav.set_px4_mode(main, sub)
    except CommandDenied as err:
        detail.update(result=err.result, result_name=err.result_name)
        return False, "command_refused", detail
    except CommandTimeout as err:
        detail.update(attempts=err.attempts, timeout_s=err.timeout_s)
        return False, "command_timeout", detail
    detail.update(attempts=ack.attempts)
    return True, "command_accepted", detail


async def request_streams(uav: VehicleLink, rates_hz: dict[str, float],
                          ) -> list[tuple[str, dict[str, Any]]]:
    """MAV_CMD_SET_MESSAGE_INTERVAL for each ``{message name: rate_hz}`` (0 stops it), in turn;
    returns an ``(event kind, detail)`` per message. A refusal, a timeout, a send that failed
    or a name outside the dialect is reported and the rest still asked: the vehicle then
    streams that message at its own rate."""
    out: list[tuple[str, dict[str, Any]]] = []
    for name, rate_hz in rates_hz.items():
        detail: dict[str, Any] = {"system_id": uav.system_id, "message": name,
                                  "rate_hz": rate_hz}
        try:
            ack = await uav.request_message_interval(name, rate_hz)
        except CommandDenied as err:
            detail.update(result=err.result, result_name=err.result_name)
            out.append(("stream_rate_refused", detail))
            continue
        except CommandTimeout as err:
            detail.update(attempts=err.attempts, timeout_s=err.timeout_s)
            out.append(("stream_rate_timeout", detail))
            continue
        except (LinkError, AttributeError) as err:  # a send failed; a name unknown
            detail.update(error=repr(err))
            out.append(("stream_rate_failed", detail))
            continue
        detail.update(attempts=ack.attempts)
        out.append(("stream_rate_set", detail))
    return out
