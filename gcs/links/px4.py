"""PX4's mode numbers and setpoint masks, as MAVLink carries them.

PX4 puts its mode in HEARTBEAT ``custom_mode`` as ``main << 16 | sub << 24`` and takes a mode
change as MAV_CMD_DO_SET_MODE with ``param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED``,
``param2 = main``, ``param3 = sub`` (PX4 ``commander``, ``px4_custom_mode.h``).
"""

from __future__ import annotations

from planner.dialect.px4 import AutoSubMode, MainMode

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


# SET_POSITION_TARGET_LOCAL_NED type_mask: use vx, vy, vz and yaw_rate; ignore position,
# acceleration and yaw (POSITION_TARGET_TYPEMASK bits 1|2|4, 64|128|256, 1024).
VELOCITY_YAW_RATE_TYPE_MASK = 1 | 2 | 4 | 64 | 128 | 256 | 1024

ARM_FORCE_MAGIC = 21196.0  # MAV_CMD_COMPONENT_ARM_DISARM param2 that forces (dis)arming
