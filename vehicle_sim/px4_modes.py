"""PX4 flight modes and their MAVLink encoding (HEARTBEAT.custom_mode, DO_SET_MODE).

PX4 packs its mode into the 32-bit ``custom_mode`` as ``main << 16 | sub << 24``
(``px4_custom_mode.h``); ``base_mode`` carries ``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED`` and the
armed flag. ``MAV_CMD_DO_SET_MODE`` takes ``param1 = base_mode``, ``param2 = main``,
``param3 = sub``. The emulator flies these modes (see :mod:`vehicle_sim.vehicle`):

- ``OFFBOARD``: track SET_POSITION_TARGET_LOCAL_NED velocity setpoints.
- ``AUTO.LOITER`` ("Hold"): circle the point where the mode was entered, at minimum speed.
- ``POSCTL``: with no pilot input, hold heading and altitude (straight and level).
- ``AUTO.RTL``: fly home at cruise speed and the return altitude, then loiter above it.
- ``AUTO.LAND``: descend along the current heading at minimum speed until on the ground.
- ``AUTO.TAKEOFF``: climb along the current heading to the take-off altitude, then loiter.
"""

from __future__ import annotations

from dataclasses import dataclass

from planner.dialect.px4 import AutoSubMode, MainMode

__all__ = ["AutoSubMode", "MainMode", "Px4Mode"]


@dataclass(frozen=True)
class Px4Mode:
    """A PX4 mode as (main, sub); ``sub`` is 0 outside AUTO."""

    main: int
    sub: int = 0

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode: ``main << 16 | sub << 24``."""
        return (self.main << 16) | (self.sub << 24)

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
        return cls((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


OFFBOARD = Px4Mode(MainMode.OFFBOARD)
POSCTL = Px4Mode(MainMode.POSCTL)
LOITER = Px4Mode(MainMode.AUTO, AutoSubMode.LOITER)
RTL = Px4Mode(MainMode.AUTO, AutoSubMode.RTL)
LAND = Px4Mode(MainMode.AUTO, AutoSubMode.LAND)
TAKEOFF = Px4Mode(MainMode.AUTO, AutoSubMode.TAKEOFF)

#: The modes this emulator can fly; requests for any other mode are denied.
SUPPORTED_MODES: tuple[Px4Mode, ...] = (OFFBOARD, POSCTL, LOITER, RTL, LAND, TAKEOFF)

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
