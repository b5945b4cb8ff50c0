"""The vehicle's parameters and their PX4 wire encoding (MAVLink parameter protocol).

PX4 encodes parameters *bytewise*: an INT32 parameter's four bytes are put unchanged into
PARAM_VALUE.param_value (a float field), rather than converted to the nearest float; MAVSDK
expects this for PX4 autopilots (``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``).

Writable parameters change the vehicle's behaviour (offboard loss timeout and action, loiter
radius, return and take-off altitudes). Read-only parameters report the scenario's sensor and
airframe values; a PARAM_SET on them is answered with the unchanged value (and a STATUSTEXT).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

from planner.config import Scenario

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9
#: The emulated battery: cells and the per-cell voltage from full to empty (BATTERY_STATUS)
BATTERY_CELLS = 4
CELL_V_FULL, CELL_V_EMPTY = 4.2, 3.5

#: COM_OBL_RC_ACT values this emulator implements (PX4's numbering) and the mode they select.
OFFBOARD_LOSS_ACTIONS = {0: "POSCTL", 3: "AUTO.RTL", 4: "AUTO.LAND", 5: "AUTO.LOITER"}


@dataclass
class Param:
    """One parameter: its PX4 name (≤ 16 chars), type and value."""

    name: str
    value: float
    param_type: int = MAV_PARAM_TYPE_REAL32
    writable: bool = True
    minimum: float = -math.inf
    maximum: float = math.inf
    choices: tuple[int, ...] = ()


def encode_value(p: Param) -> float:
    """PARAM_VALUE.param_value for ``p``: bytewise for INT32, the float itself for REAL32."""
    if p.param_type == MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<f", struct.pack("<i", int(p.value)))[0])
    return float(p.value)


def decode_value(param_type: int, wire_value: float) -> float:
    """The value a PARAM_SET carries, undoing the bytewise INT32 encoding."""
    if param_type == MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", wire_value))[0])
    return float(wire_value)


@dataclass
class ParamStore:
    """The ordered parameter table of one vehicle (index = position in the list)."""

    params: list[Param] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._by_name = {p.name: p for p in self.params}

    def __len__(self) -> int:
        return len(self.params)

    def get(self, name: str) -> Param | None:
        return self._by_name.get(name)

    def index(self, name: str) -> int:
        return self.params.index(self._by_name[name])

    def value(self, name: str) -> float:
        return self._by_name[name].value

    def set(self, name: str, param_type: int,
            wire_value: float) -> tuple[Param | None, str, int]:
        """Apply a PARAM_SET; returns the parameter (``None`` if unknown), an error text and
        the MAV_PARAM_ERROR that PARAM_ERROR carries (NO_ERROR: set)."""
        p = self._by_name.get(name)
        if p is None:
            return None, f"unknown parameter {name}", PARAM_ERROR_DOES_NOT_EXIST
        if not p.writable:
            return p, f"{name} is read-only", PARAM_ERROR_READ_ONLY
        if param_type != p.param_type:
            return p, f"{name}: wrong type {param_type}", PARAM_ERROR_TYPE_MISMATCH
        v = decode_value(param_type, wire_value)
        if not math.isfinite(v) or not p.minimum <= v <= p.maximum:
            return p, f"{name}: {v:g} out of range", PARAM_ERROR_VALUE_OUT_OF_RANGE
        if p.choices and int(v) not in p.choices:
            return p, f"{name}: {int(v)} not supported", PARAM_ERROR_VALUE_OUT_OF_RANGE
        p.value = v
        return p, "", PARAM_ERROR_NO_ERROR


# MAV_PARAM_ERROR (common.xml, work in progress there; PX4, QGroundControl and MAVSDK read it)
PARAM_ERROR_NO_ERROR, PARAM_ERROR_DOES_NOT_EXIST, PARAM_ERROR_VALUE_OUT_OF_RANGE = 0, 1, 2
PARAM_ERROR_PERMISSION_DENIED, PARAM_ERROR_COMPONENT_NOT_FOUND, PARAM_ERROR_READ_ONLY = 3, 4, 5
PARAM_ERROR_TYPE_MISMATCH = 2  # the enum has no own code for it: the value is not valid


def vehicle_params(scenario: Scenario, index: int, system_id: int) -> ParamStore:
    """The parameters of UAV ``index`` of ``scenario``."""
    a, r, n = scenario.airframe, scenario.radar, scenario.navigation
    altitude_m = float(scenario.uavs[index].initial_position_m[2])
    int32 = MAV_PARAM_TYPE_INT32
    return ParamStore([
        Param("COM_OF_LOSS_T", a.offboard_loss_timeout_s, minimum=0.1, maximum=60.0),
        Param("COM_OBL_RC_ACT", 5, int32, choices=tuple(OFFBOARD_LOSS_ACTIONS)),
        Param("NAV_LOITER_RAD", 80.0, minimum=25.0, maximum=1000.0),
        Param("NAV_ACC_RAD", 25.0, minimum=1.0, maximum=500.0),
        Param("GF_ACTION", 2, int32, choices=(0, 1, 2, 3, 5)),
        Param("RTL_RETURN_ALT", altitude_m, minimum=10.0, maximum=2000.0),
        Param("MIS_TAKEOFF_ALT", altitude_m, minimum=10.0, maximum=2000.0),
        Param("FW_AIRSPD_MIN", a.speed_min_mps, writable=False),
        Param("FW_AIRSPD_MAX", a.speed_max_mps, writable=False),
        Param("FW_AIRSPD_TRIM", 0.5 * (a.speed_min_mps + a.speed_max_mps), writable=False),
        Param("FW_P_LIM_MAX", math.degrees(a.pitch_limit_rad), writable=False),
        Param("FW_P_LIM_MIN", -math.degrees(a.pitch_limit_rad), writable=False),
        Param("SIM_PITCH_RATE", a.pitch_rate_limit_radps, writable=False),
        Param("SIM_YAW_RATE", a.yaw_rate_limit_radps, writable=False),
        Param("SIM_V_NOISE", a.speed_noise_mps, writable=False),
        Param("SIM_PR_NOISE", a.pitch_rate_noise_radps, writable=False),
        Param("SIM_YR_NOISE", a.yaw_rate_noise_radps, writable=False),
        Param("RDR_HFOV", r.hfov_rad, writable=False),
        Param("RDR_MOUNT_YAW", r.mount_yaw_rad, writable=False),
        Param("RDR_MAX_RANGE", r.max_range_m, writable=False),
        Param("RDR_RATE", r.rate_hz, writable=False),
        Param("RDR_RNG_VAR", r.range_var_m2, writable=False),
        Param("RDR_ANG_VAR", r.angle_var_rad2, writable=False),
        Param("NAV_ERR_TAU", n.correlation_time_s, writable=False),
        Param("NAV_ERR_SIG_H", n.sigma_horizontal_m, writable=False),
        Param("NAV_ERR_SIG_V", n.sigma_vertical_m, writable=False),
        Param("NAV_ERR_SIG_P", n.sigma_pitch_rad, writable=False),
        Param("NAV_ERR_SIG_Y", n.sigma_yaw_rad, writable=False),
        Param("MAV_SYS_ID", system_id, int32, writable=False),
        Param("MAV_TYPE", 1, int32, writable=False),
        # what QGroundControl reads of a PX4 fixed wing, as this emulator behaves
        Param("MAV_COMP_ID", 1, int32, writable=False),
        Param("MAV_PROTO_VER", 2, int32, writable=False),
        Param("SYS_AUTOSTART", 1030, int32, writable=False),  # PX4 SITL's "plane" airframe
        Param("RTL_TYPE", 0, int32, writable=False),  # closest of home and the rally points
        Param("GF_MAX_HOR_DIST", 0.0, writable=False),  # 0: no distance fence (polygons only)
        Param("GF_MAX_VER_DIST", 0.0, writable=False),
        Param("BAT1_N_CELLS", BATTERY_CELLS, int32, writable=False),
        Param("BAT1_V_CHARGED", CELL_V_FULL, writable=False),
        Param("BAT1_V_EMPTY", CELL_V_EMPTY, writable=False),
    ])
