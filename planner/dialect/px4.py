"""PX4's mode numbers (``px4_custom_mode.h``), shared by the emulators and the ground station.

HEARTBEAT ``custom_mode`` carries a PX4 mode as ``main << 16 | sub << 24``; ``sub`` is only
used inside AUTO. It lives beside the dialect for the same reason: ``gcs`` and ``vehicle_sim``
both need it and may not import each other.
"""

from __future__ import annotations

import enum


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
