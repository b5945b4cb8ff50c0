"""Request (``*Create`` / ``*Update``) and response (``*Public``) bodies of the REST API.

Units are in the names (``_m``, ``_rad``, ``_s``); positions are ENU metres about the scenario's
origin (x east, y north, z up), geodetic positions WGS-84 (:mod:`planner.frames`).
"""

from __future__ import annotations

import enum
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, model_validator

from planner.config import Angle_rad, AngleMargin_rad, Coordinate_m, Distance_m, Margin_m

Coordinate = Annotated[float, Field(ge=-1e7, le=1e7, allow_inf_nan=False)]
Matrix = list[list[float | None]]


def _not_a_boolean(value: Any) -> Any:
    """JSON ``true`` is not the number 1 (pydantic's lax mode would take it as 1)."""
    if isinstance(value, bool):
        raise ValueError("a number is needed, not a boolean")
    return value


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ErrorPublic(BaseModel):
    detail: str


# ------------------------------------------------------------------------------ vehicles
class LinkPublic(BaseModel):
    heartbeat_age_s: float | None
    packets_received: int
    packets_lost: int
    loss_fraction: float
    rtt_s: float | None
    rtt_smoothed_s: float | None
    rejected_frames: int = Field(default=0, description="frames refused on this link, any sender")
    rejected_by_reason: dict[str, int] = Field(
        default_factory=dict, description="garbage, bad_crc, truncated, malformed, unsigned, "
        "bad_signature, replay, unknown_message, conflict (another address claiming the vehicle)")


class PositionPublic(BaseModel):
    enu_m: list[float] = Field(description="[x east, y north, z up] about the scenario origin")
    lat_deg: float
    lon_deg: float
    alt_m: float


class VehiclePublic(BaseModel):
    system_id: int
    mode: str = Field(description="PX4 mode from the last HEARTBEAT, 'unknown' before one")
    armed: bool | None
    in_formation: bool
    t_s: float | None = Field(description="mission time of the belief")
    position: PositionPublic | None
    pitch_rad: float | None
    yaw_rad: float | None
    covariance: Matrix | None = Field(description="belief covariance [5, 5] of x, y, z, φ, β")
    reference_enu_m: list[float] | None
    link: LinkPublic | None
    silent_s: float | None = Field(default=None,
                                   description="wall seconds since anything was heard from it")
    stale: bool = Field(default=False, description="silent for over 3 s: out of the formation")
    operator_goal: str | None = Field(
        default=None, description="hold | rtl while the operator keeps it out of the formation")


class VehicleCommand(enum.StrEnum):
    """An operator's command for one vehicle."""

    HOLD = "hold"
    RTL = "rtl"
    LEAVE = "leave"
    REJOIN = "rejoin"


class VehicleCommandAccepted(BaseModel):
    system_id: int
    action: VehicleCommand
    detail: str


class VehicleList(BaseModel):
    items: list[VehiclePublic]


# ------------------------------------------------------------------------------ target
class TargetState(BaseModel):
    x_m: float
    y_m: float
    heading_rad: float
    speed_mps: float
    turn_rate_radps: float


class EllipsePublic(BaseModel):
    """The 95 % confidence ellipse of the position estimate (χ²₂ = 5.991)."""

    semi_major_m: float
    semi_minor_m: float
    angle_rad: float = Field(description="of the major axis, CCW from east")


class TruthPublic(BaseModel):
    t_s: float
    x_m: float
    y_m: float
    heading_rad: float


class TargetPublic(BaseModel):
    tracking: bool
    lost: bool
    phase: str = Field(default="acquire", description="the mission's phase: acquire | assemble "
                       "| track | reacquire | hold (gcs.phases)")
    t_s: float | None
    state: TargetState | None
    covariance: Matrix | None = Field(description="[5, 5] of x, y, θ, V, ω")
    position: PositionPublic | None
    ellipse95: EllipsePublic | None
    truth: TruthPublic | None = Field(description="simulator truth (evaluation only)")


class CueUpdate(_Body):
    """Where to look for the target until a track is confirmed: a disc of 3 σ about the
    centre (ENU metres from the scenario's origin)."""

    xy_m: tuple[Coordinate_m, Coordinate_m]
    sigma_m: Distance_m


class CuePublic(BaseModel):
    xy_m: tuple[float, float]
    sigma_m: float
    searching: bool = Field(description="the swarm is sweeping the cue's region now")


class TrackPoint(BaseModel):
    t_s: float
    x_m: float
    y_m: float
    heading_rad: float
    speed_mps: float
    turn_rate_radps: float
    covariance_xy: Matrix


class TrackPage(BaseModel):
    total: int
    offset: int
    limit: int
    items: list[TrackPoint]


# ------------------------------------------------------------------------------ formation
class FormationPublic(BaseModel):
    mode: str
    alpha_rad: float | None = Field(description="half spread α of the formation")
    angles_rad: list[float] | None = Field(description="α_i of each member slot")
    range_m: float | None
    rotation_rad: float | None
    fim_logdet: float | None
    fim: Matrix | None = Field(description="position FIM [2, 2] over the horizon")
    feasible: bool | None = Field(description="whether the optimiser's last solve met every "
                                  "constraint")
    violations: list[str] = Field(description="the constraints it could not meet")
    fallback: bool = Field(default=False, description="flying the last feasible formation, as "
                           "nothing feasible was found")
    members: list[int] = Field(description="system ids in the formation, in slot order")
    config: dict[str, Any] = Field(description="the optimiser's FormationConfig")


def table2_case(case: int) -> dict[str, Any]:
    """The ``[formation]`` of the shipped ``scenarios/case<N>.toml`` (Table 2, fixed)."""
    from planner.config import SCENARIO_DIR, load_scenario

    return load_scenario(SCENARIO_DIR / f"case{case}.toml").formation.model_dump()


class FormationUpdate(_Body):
    """A live change: ``case`` (Table 2, fixed) or any of the config fields; the result is
    validated by :class:`planner.config.FormationConfig` as a whole."""

    case: Annotated[Literal[1, 2, 3, 4], BeforeValidator(_not_a_boolean)] | None = Field(
        default=None, description="Table 2 case: the formation of scenarios/case<N>.toml, fixed "
        "±α, 0 at R (1: π/6, 100 m; 2: π/36, 100 m; 3: π/2, 100 m; 4: π/6, 50 m)")
    mode: Literal["optimise", "fixed"] | None = None
    # the ranges of planner.config.FormationConfig, so that a bad value is refused here,
    # field by field, before the configuration is merged
    alpha_rad: AngleMargin_rad | None = None
    range_m: Distance_m | None = None
    rotation_rad: Angle_rad | None = None
    range_min_m: Distance_m | None = None
    range_max_m: Distance_m | None = None
    comm_margin_m: Margin_m | None = None
    hfov_margin_rad: AngleMargin_rad | None = None
    separation_min_m: Margin_m | None = None
    obstacle_margin_m: Margin_m | None = None

    def changes(self) -> dict[str, Any]:
        out = {k: v for k, v in self.model_dump().items() if v is not None and k != "case"}
        if self.case is not None:
            out = {**table2_case(self.case), **out}
        return out


# ------------------------------------------------------------------------------ obstacles
class ObstacleCreate(_Body):
    center_xy_m: tuple[Coordinate, Coordinate]
    height_m: Annotated[float, Field(gt=0.0, le=1e5, allow_inf_nan=False)]
    radius_m: Annotated[float, Field(gt=0.0, le=1e5, allow_inf_nan=False)]


class ObstaclePublic(BaseModel):
    id: int
    center_xy_m: tuple[float, float]
    height_m: float
    radius_m: float


class ObstacleList(BaseModel):
    items: list[ObstaclePublic]


# ------------------------------------------------------------------------------ missions
class MissionState(enum.StrEnum):
    CREATED = "created"
    RUNNING = "running"
    PAUSED = "paused"
    DONE = "done"
    ABORTED = "aborted"
    FAILED = "failed"


class MissionCreate(_Body):
    """Exactly one of ``scenario_name`` (a shipped scenario) and ``scenario`` (inline, the
    scenario-file schema, validated by :func:`planner.config.parse_scenario`)."""

    scenario_name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,64}$")] | None = None
    scenario: dict[str, Any] | None = None
    duration_s: Annotated[float, Field(gt=0.0, le=1e6, allow_inf_nan=False)] | None = None

    @model_validator(mode="after")
    def _one_source(self) -> MissionCreate:
        if (self.scenario_name is None) == (self.scenario is None):
            raise ValueError("give exactly one of scenario_name and scenario")
        return self


class MissionPublic(BaseModel):
    id: int
    name: str
    source: str
    state: MissionState
    created_at: str
    started_at: str | None
    ended_at: str | None
    mission_time_s: float | None
    duration_s: float
    end_reason: str | None
    outcome: str | None = Field(
        default=None, description="completed | completed_with_losses | target_not_acquired | "
        "aborted | failed (gcs.outcome), once the mission has ended")
    actions: list[str] = Field(description="transitions allowed now")


class MissionList(BaseModel):
    items: list[MissionPublic]


class MissionMetrics(BaseModel):
    mission_id: int
    state: MissionState
    metrics: dict[str, Any]


class HealthPublic(BaseModel):
    status: Literal["ok", "degraded"] = Field(
        description="degraded while a flying mission is not in its track phase (acquiring, "
        "assembling, reacquiring)")
    mission_state: MissionState | None
