"""PX4's mode numbers, setpoint masks and command magic, as MAVLink carries them.

Shared by the emulators and the ground station (``px4_custom_mode.h``, PX4 ``commander``):

- HEARTBEAT ``custom_mode`` carries a PX4 mode as ``main << 16 | sub << 24``; ``sub`` is only
  used inside AUTO. ``base_mode`` carries ``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED`` and the armed
  flag.
- A mode change is MAV_CMD_DO_SET_MODE with ``param1 = base_mode`` (custom-mode flag),
  ``param2 = main``, ``param3 = sub``.

The modes the emulator flies (see :mod:`vehicle_sim.vehicle`):

- ``OFFBOARD``: track SET_POSITION_TARGET_LOCAL_NED velocity setpoints.
- ``AUTO.LOITER`` ("Hold"): circle the point where the mode was entered, at minimum speed.
- ``POSCTL``: with no pilot input, hold heading and altitude (straight and level).
- ``AUTO.RTL``: fly home at cruise speed and the return altitude, then loiter above it.
- ``AUTO.LAND``: descend along the current heading at minimum speed until on the ground.
- ``AUTO.TAKEOFF``: climb along the current heading to the take-off altitude, then loiter.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class MainMode(enum.IntEnum):
    """``PX4_CUSTOM_MAIN_MODE``."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class AutoSubMode(enum.IntEnum):
    """``PX4_CUSTOM_SUB_MODE_AUTO`` (sub modes of AUTO)."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


Px4MainMode = MainMode
Px4AutoSubMode = AutoSubMode


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT ``custom_mode`` for a PX4 mode: ``main << 16 | sub << 24``."""
    if not (0 <= main <= 255 and 0 <= sub <= 255):
        raise ValueError(f"PX4 main/sub mode must be 0..255, got {main}/{sub}")
    return (main << 16) | (sub << 24)


def px4_mode_from_custom(custom_mode: int) -> tuple[int, int]:
    """``(main, sub)`` from a HEARTBEAT ``custom_mode``."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


@dataclass(frozen=True)
class Px4Mode:
    """A PX4 mode as (main, sub); ``sub`` is 0 outside AUTO."""

    main: int
    sub: int = 0

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode: ``main << 16 | sub << 24``."""
        return px4_custom_mode(self.main, self.sub)

    @property
    def name(self) -> str:
        """PX4's name of the mode (``AUTO.LOITER``, ``OFFBOARD``...)."""
        try:
            main = MainMode(self.main).name
        except ValueError:
            return f"UNKNOWN({self.main},{self.sub})"
        if self.main != MainMode.AUTO:
            return main
        try:
            return f"AUTO.{AutoSubMode(self.sub).name}"
        except ValueError:
            return f"AUTO.UNKNOWN({self.sub})"

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> Px4Mode:
        """Decode HEARTBEAT/SET_MODE ``custom_mode``."""
        return cls(*px4_mode_from_custom(custom_mode))


OFFBOARD = Px4Mode(MainMode.OFFBOARD)
POSCTL = Px4Mode(MainMode.POSCTL)
LOITER = Px4Mode(MainMode.AUTO, AutoSubMode.LOITER)
RTL = Px4Mode(MainMode.AUTO, AutoSubMode.RTL)
LAND = Px4Mode(MainMode.AUTO, AutoSubMode.LAND)
TAKEOFF = Px4Mode(MainMode.AUTO, AutoSubMode.TAKEOFF)
MISSION = Px4Mode(MainMode.AUTO, AutoSubMode.MISSION)

#: The modes the emulator can fly; requests for any other mode are denied.
SUPPORTED_MODES: tuple[Px4Mode, ...] = (OFFBOARD, POSCTL, LOITER, RTL, LAND, TAKEOFF, MISSION)

#: Base-mode flags (MAV_MODE_FLAG).
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = 64
MAV_MODE_FLAG_SAFETY_ARMED = 128


def base_mode(mode: Px4Mode, armed: bool) -> int:
    """HEARTBEAT.base_mode as PX4 fills it for ``mode``."""
    flags = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED
    if mode.main in (MainMode.AUTO, MainMode.OFFBOARD):
        flags |= MAV_MODE_FLAG_AUTO_ENABLED | MAV_MODE_FLAG_GUIDED_ENABLED
    if mode.main == MainMode.POSCTL:
        flags |= MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | MAV_MODE_FLAG_GUIDED_ENABLED
    if armed:
        flags |= MAV_MODE_FLAG_SAFETY_ARMED
    return flags


def mode_from_set_mode(base: int, main: int, sub: int) -> Px4Mode | None:
    """The mode a DO_SET_MODE/SET_MODE asks for, or ``None`` if it is not a PX4 custom mode."""
    if not base & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return None
    return Px4Mode(main, sub if main == MainMode.AUTO else 0)


#: SET_POSITION_TARGET_LOCAL_NED type_mask: use vx, vy, vz and yaw_rate; ignore position,
#: acceleration and yaw (POSITION_TARGET_TYPEMASK bits 1|2|4, 64|128|256, 1024).
VELOCITY_YAW_RATE_TYPE_MASK = 1 | 2 | 4 | 64 | 128 | 256 | 1024

#: MAV_CMD_COMPONENT_ARM_DISARM param2 that forces (dis)arming (PX4 commander).
ARM_FORCE_MAGIC = 21196

#: MAVLink 2 signing timestamps count 10 µs units from 2015-01-01T00:00:00Z.
SIGNING_EPOCH_UNIX_S = 1420070400
