"""Scenario files: pydantic models for the TOML scenarios in ``scenarios/``.

A scenario holds everything a run needs: the target's route, the UAVs and their airframe,
the radar, the navigation unit's error model, obstacles, formation and controller settings.
Unknown keys are rejected so that a typo is an error that names the field, not a silent
default. :func:`load_scenario` raises :class:`ScenarioError` with ``field: reason`` lines.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

# Every number has a physical range: a value outside it is a typo or an attack, never a
# setting (``1e308`` m of range, a 1 ns step, a seed of 2²⁰⁰). Booleans are not numbers.
TWO_PI = 2.0 * math.pi
# ranges, radii, heights: ≤ 100 km
Distance_m = Annotated[float, Field(gt=0.0, le=1e5, allow_inf_nan=False, strict=True)]
Margin_m = Annotated[float, Field(ge=0.0, le=1e4, allow_inf_nan=False, strict=True)]
# ENU about the origin: ≤ 10,000 km
Coordinate_m = Annotated[float, Field(ge=-1e7, le=1e7, allow_inf_nan=False, strict=True)]
Altitude_m = Annotated[float, Field(ge=-1e3, le=1e5, allow_inf_nan=False, strict=True)]
Angle_rad = Annotated[float, Field(ge=-TWO_PI, le=TWO_PI, allow_inf_nan=False, strict=True)]
AngleMargin_rad = Annotated[float, Field(ge=0.0, le=math.pi, allow_inf_nan=False, strict=True)]
Speed_mps = Annotated[float, Field(ge=0.0, le=300.0, allow_inf_nan=False, strict=True)]
PositiveSpeed_mps = Annotated[float, Field(gt=0.0, le=300.0, allow_inf_nan=False, strict=True)]
TurnRate_radps = Annotated[float, Field(ge=-10.0, le=10.0, allow_inf_nan=False, strict=True)]
RateLimit_radps = Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False, strict=True)]
RateMargin_radps = Annotated[float, Field(ge=0.0, le=10.0, allow_inf_nan=False, strict=True)]
Accel_mps2 = Annotated[float, Field(ge=-100.0, le=100.0, allow_inf_nan=False, strict=True)]
# ≤ 11.6 days
Duration_s = Annotated[float, Field(gt=0.0, le=1e6, allow_inf_nan=False, strict=True)]
TimeConstant_s = Annotated[float, Field(ge=0.0, le=1e5, allow_inf_nan=False, strict=True)]
# integration and control steps
Step_s = Annotated[float, Field(ge=1e-3, le=10.0, allow_inf_nan=False, strict=True)]
# standard deviations, per unit
Noise = Annotated[float, Field(ge=0.0, le=1e3, allow_inf_nan=False, strict=True)]
Variance = Annotated[float, Field(gt=0.0, le=1e6, allow_inf_nan=False, strict=True)]
Weight = Annotated[float, Field(gt=0.0, le=1e9, allow_inf_nan=False, strict=True)]
NonNegativeWeight = Annotated[float, Field(ge=0.0, le=1e9, allow_inf_nan=False, strict=True)]
# dimensionless (UKF α, barrier q)
Positive = Annotated[float, Field(gt=0.0, le=1e6, allow_inf_nan=False, strict=True)]
NonNegative = Annotated[float, Field(ge=0.0, le=1e6, allow_inf_nan=False, strict=True)]
Finite = Annotated[float, Field(ge=-1e6, le=1e6, allow_inf_nan=False, strict=True)]
FieldOfView_rad = Annotated[float, Field(gt=0.0, le=TWO_PI, allow_inf_nan=False, strict=True)]
PitchLimit_rad = Annotated[float, Field(gt=0.0, le=math.pi / 2, allow_inf_nan=False, strict=True)]
Rate_hz = Annotated[float, Field(gt=0.0, le=1e3, allow_inf_nan=False, strict=True)]
SigmaCount = Annotated[float, Field(ge=0.0, le=100.0, allow_inf_nan=False, strict=True)]
Latitude_deg = Annotated[float, Field(ge=-90.0, le=90.0, allow_inf_nan=False, strict=True)]
Longitude_deg = Annotated[float, Field(ge=-180.0, le=180.0, allow_inf_nan=False, strict=True)]
OriginAltitude_m = Annotated[float, Field(ge=-1e3, le=1e4, allow_inf_nan=False, strict=True)]
Seed = Annotated[int, Field(ge=0, le=2**32 - 1, strict=True)]
# a scenario's name names its mission directory: letters, digits and ``_ . -``, no separators
Name = Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class RouteSegment(_Model):
    """A piece of the target's route: constant acceleration and turn rate for a duration."""

    duration_s: Duration_s
    accel_mps2: Accel_mps2 = 0.0
    turn_rate_radps: TurnRate_radps = 0.0


class TargetConfig(_Model):
    initial_xy_m: tuple[Coordinate_m, Coordinate_m] = (0.0, 0.0)
    initial_heading_rad: Angle_rad = 0.0
    initial_speed_mps: Speed_mps = 20.0
    route: list[RouteSegment] = Field(default_factory=list)
    # truth noise on the target's inputs (white, per step): the paper's m_k in eq. 8
    speed_noise_mps: Noise = 0.1
    turn_noise_radps: Noise = 0.001
    speed_min_mps: Speed_mps = 0.0
    speed_max_mps: PositiveSpeed_mps = 40.0
    # first-order lag of the actual turn rate behind the route's (steering is not instant)
    steering_time_constant_s: TimeConstant_s = 0.0
    # where the station looks for the target until it has a track (gcs/phases.py): a disc
    # of 3 cue_sigma_m about cue_xy_m (default: the initial position); the operator can move it
    cue_xy_m: tuple[Coordinate_m, Coordinate_m] | None = None
    cue_sigma_m: Distance_m = 50.0


class TrackerConfig(_Model):
    """The target UKF: random-walk strengths of V and ω and sigma-point parameters."""

    accel_std_mps2: Variance = 0.3
    # the speed walk while the swarm orbits a target too slow for the abeam formation: such a
    # target stops and starts (a car's 1 m/s² against the paper route's 0.18 m/s²)
    standoff_accel_std_mps2: Variance = 0.5
    turn_accel_std_radps2: Variance = 0.01
    ukf_alpha: Positive = 1.0
    ukf_beta: NonNegative = 2.0
    ukf_kappa: Finite = 0.0
    init_window_s: Duration_s = 1.0
    # the longest a track start waits for the target's heading to show (then it starts as a
    # target at rest, without a heading)
    init_window_max_s: Duration_s = 3.0
    lost_after_s: Duration_s = 5.0
    # a restarted station resumes a stored track at most this old, predicted forward as a
    # lost track (the swarm flies to where the target should be, to reacquire it)
    restore_max_age_s: Duration_s = 60.0
    # correlation time the fusion assumes for each UAV's navigation error (its Gauss–Markov
    # model); matches [navigation] in the shipped scenarios
    nav_correlation_time_s: Duration_s = 10.0
    # each UAV's true position and wind are states, the position flown by the UAV model
    # (planner.target_ukf): the error of the flown speed it is given (the navigation unit's,
    # else the commanded one), a slack for motion the model lacks, the wind's prior σ and its
    # random walk (m/s per √s)
    uav_motion_coupling: bool = True
    uav_speed_std_mps: Noise = 0.1
    uav_motion_slack_mps: PositiveSpeed_mps = 0.05
    uav_wind_std_mps: Speed_mps = 5.0
    uav_wind_walk_mps: Noise = 0.005


class RadarConfig(_Model):
    hfov_rad: FieldOfView_rad = math.pi / 3
    mount_yaw_rad: Angle_rad = math.pi / 2
    max_range_m: Distance_m = 1000.0
    rate_hz: Rate_hz = 10.0
    range_var_m2: Variance = 0.01
    angle_var_rad2: Variance = 0.0003
    # the emulators': when the first measurement is taken (then every 1 / rate_hz), and the
    # sensor latency, drawn uniformly from [min, max] per measurement, before it is sent
    phase_s: TimeConstant_s = 0.0
    latency_s: tuple[TimeConstant_s, TimeConstant_s] = (0.0, 0.0)
    # the emulators' radar outages, [start, end] in sim seconds: no return is sent
    outages_s: list[tuple[TimeConstant_s, TimeConstant_s]] = Field(default_factory=list)

    @model_validator(mode="after")
    def _latency_range(self) -> RadarConfig:
        if self.latency_s[0] > self.latency_s[1]:
            raise ValueError("latency_s must be [min, max] with min <= max")
        if self.latency_s[1] > 1.0:
            raise ValueError("latency_s above 1 s is no radar this station can fuse")
        if any(a > b for a, b in self.outages_s):
            raise ValueError("each of outages_s must be [start, end] with start <= end")
        return self


class NavigationConfig(_Model):
    """First-order Gauss–Markov navigation error (the paper gives no values)."""

    correlation_time_s: Duration_s = 10.0
    sigma_horizontal_m: Noise = 1.0
    sigma_vertical_m: Noise = 1.5
    sigma_pitch_rad: AngleMargin_rad = math.radians(0.5)
    sigma_yaw_rad: AngleMargin_rad = math.radians(0.5)
    # the emulators' ODOMETRY stream (the navigation unit's reports), until a GCS changes it
    report_rate_hz: Rate_hz = 10.0


class AirframeConfig(_Model):
    speed_min_mps: PositiveSpeed_mps = 10.0
    speed_max_mps: PositiveSpeed_mps = 35.0
    pitch_limit_rad: PitchLimit_rad = math.pi / 20
    pitch_rate_limit_radps: RateLimit_radps = 0.2
    yaw_rate_limit_radps: RateLimit_radps = 0.4
    # process noise on the inputs (the paper's m_k in eq. 3)
    speed_noise_mps: Noise = 0.5
    pitch_rate_noise_radps: Noise = 0.01
    yaw_rate_noise_radps: Noise = 0.01
    offboard_loss_timeout_s: Duration_s = 1.0

    @model_validator(mode="after")
    def _speed_range(self) -> AirframeConfig:
        if self.speed_min_mps >= self.speed_max_mps:
            raise ValueError("speed_min_mps must be below speed_max_mps")
        return self


class UavConfig(_Model):
    initial_position_m: tuple[Coordinate_m, Coordinate_m, Altitude_m]
    initial_speed_mps: PositiveSpeed_mps = 20.0
    initial_yaw_rad: Angle_rad = 0.0
    initial_pitch_rad: Angle_rad = 0.0
    # the emulator's clock: booted this long before the world's start (its time_usec and
    # time_boot_ms run ahead of the world's time by as much)
    clock_offset_s: TimeConstant_s = 0.0


class ObstacleConfig(_Model):
    center_xy_m: tuple[Coordinate_m, Coordinate_m]
    height_m: Distance_m
    radius_m: Distance_m


class FormationConfig(_Model):
    """Configuration (α, R, δ) of docs/design.md#configuration-optimisation: optimised each step,
    or fixed (Table 2)."""

    mode: Literal["optimise", "fixed"] = "optimise"
    alpha_rad: AngleMargin_rad = math.pi / 6
    range_m: Distance_m = 100.0
    rotation_rad: Angle_rad = 0.0
    range_min_m: Distance_m = 30.0
    range_max_m: Distance_m = 100.0
    comm_radius_m: Distance_m = 100.0
    comm_margin_m: Margin_m = 0.0
    hfov_margin_rad: AngleMargin_rad = 0.0
    separation_min_m: Margin_m = 20.0
    # slots are planned this much farther apart than the minimum: slots exactly at the minimum
    # are broken by any flying error (the separation guard acts inside the minimum)
    separation_margin_m: Margin_m = 5.0
    obstacle_margin_m: Margin_m = 20.0
    preview_s: Duration_s = 30.0
    range_rate_max_mps: PositiveSpeed_mps = 3.0
    angle_rate_max_radps: RateLimit_radps = 0.04
    # time constant of the formation frame's complementary filter (0: use the estimate as is)
    reference_smoothing_s: TimeConstant_s = 2.0
    # heading standard deviation above which the frame's heading follows the estimate less
    # (weight (σ_ref/σ_θ)²; 0: never); the steady-state σ_θ of the paper's track is ≈ 0.027
    reference_heading_sigma_rad: AngleMargin_rad = 0.03
    # largest rate of the frame heading's correction towards the estimate, beyond the
    # estimate's own turn rate (0: unbounded)
    reference_heading_rate_max_radps: RateMargin_radps = 0.03

    @property
    def planned_separation_m(self) -> float:
        """``d_req``: how far apart slots are planned, the minimum plus its margin."""
        return self.separation_min_m + self.separation_margin_m

    @model_validator(mode="after")
    def _range_bounds(self) -> FormationConfig:
        if self.range_min_m > self.range_max_m:
            raise ValueError("range_min_m must not exceed range_max_m")
        return self


class ControlConfig(_Model):
    """CILQG settings. Weights are per unit² (m, rad, m/s, rad/s). The radar is body-fixed and
    looks down 72° at 300 m, so 1° of pitch moves its footprint 5 m along the track and the
    target out of the outer UAVs' HFOV: pitch and pitch rate are weighted far above position."""

    controller: Literal["cilqg", "ipopt"] = "cilqg"
    horizon: Annotated[int, Field(ge=1, le=50, strict=True)] = 4
    dt_s: Step_s = 0.1
    max_iterations: Annotated[int, Field(ge=1, le=200, strict=True)] = 20
    # position 20, yaw 30, terminal ×30 (chosen by 500 s runs of both paper scenarios, seeds
    # 1–3): over a 0.4 s horizon a UAV can only close a sideways error by turning, which the
    # yaw weight resists; the heavier terminal term stands in for the rest of the approach
    weight_position: Weight = 20.0
    # altitude 5: the belief's altitude carries the navigation unit's vertical error (σ 1.5 m,
    # 10 s), which a weaker weight leaves uncorrected for seconds (chosen by 500 s runs)
    weight_altitude: Weight = 5.0
    weight_pitch: Weight = 500.0
    weight_yaw: Weight = 30.0
    weight_covariance: NonNegativeWeight = 0.1
    weight_terminal: Weight = 30.0
    weight_speed: Weight = 0.5
    weight_pitch_rate: Weight = 1000.0
    weight_yaw_rate: Weight = 50.0
    # move suppression, off unless set: every stage's input against the command sent at the
    # last step, per (unit)² (planner.tracking_problem: TrackingProblem.input_reference); 300
    # on the yaw rate cut its reversals by a third offline, but the shipped figures are not
    # measured with it (docs/control.md#move-suppression)
    weight_speed_change: NonNegativeWeight = 0.0
    weight_pitch_rate_change: NonNegativeWeight = 0.0
    weight_yaw_rate_change: NonNegativeWeight = 0.0
    barrier_q1: Weight = 1.0
    barrier_q2: Weight = 5.0
    obstacle_sigma_margin: SigmaCount = 3.0
    obstacle_clearance_m: Margin_m = 5.0


class EnvelopeConfig(_Model):
    """Where every UAV must stay, whatever the estimate does (planner.envelope). Unset
    altitudes: ``default_band_m`` below the lowest and above the highest initial altitude."""

    altitude_min_m: Altitude_m | None = None
    altitude_max_m: Altitude_m | None = None
    default_band_m: Margin_m = 60.0
    # the guard starts this far inside the limits, so that its own overshoot stays inside
    margin_m: Margin_m = 10.0
    # an inclusion polygon (ENU x, y, m; empty: none) the emulators enforce as their geofence
    # (breach: GF_ACTION, AUTO.LOITER by default) and the metrics count breaches of
    geofence_xy_m: tuple[tuple[Coordinate_m, Coordinate_m], ...] = ()
    # the station keeps every reference this far inside the geofence: a fixed wing that meets
    # a reference held at the fence turns about it (62.5 m at 25 m/s and 0.4 rad/s)
    geofence_margin_m: Margin_m = 80.0
    # CILQG keeps every UAV's predicted path this far inside the geofence (a barrier row per
    # stage on the fence's tangent; planner.envelope.fence_slots): the references' clamp
    # keeps them far inside, this holds a UAV that strays from them
    geofence_clearance_m: Margin_m = 20.0

    @model_validator(mode="after")
    def _ordered(self) -> EnvelopeConfig:
        if self.altitude_min_m is not None and self.altitude_max_m is not None and \
                self.altitude_max_m - self.altitude_min_m <= 2 * self.margin_m:
            raise ValueError("altitude_max_m must exceed altitude_min_m by more than 2 margin_m")
        if self.geofence_xy_m and len(self.geofence_xy_m) < 3:
            raise ValueError("geofence_xy_m needs at least 3 vertices (or none)")
        return self


class GeodeticOrigin(_Model):
    lat_deg: Latitude_deg = 47.397742
    lon_deg: Longitude_deg = 8.545594
    alt_m: OriginAltitude_m = 488.0


class RunConfig(_Model):
    name: Name = "unnamed"
    description: Annotated[str, Field(max_length=2000)] = ""
    duration_s: Duration_s = 500.0
    dt_s: Step_s = 0.1
    seed: Seed = 0
    # below this share of tracking steps after acquisition a run exits non-zero (gcs.outcome)
    min_tracked_fraction: Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)] = 0.9


#: swarm size bound: MAVLink system ids leave room for it, and it bounds what a hostile
#: scenario costs (the target filter's state grows as 5 + 10·I, its covariance as the square)
MAX_UAVS = 128


class Scenario(_Model):
    scenario: RunConfig = Field(default_factory=RunConfig)
    target: TargetConfig = Field(default_factory=TargetConfig)
    tracker: TrackerConfig = Field(default_factory=TrackerConfig)
    radar: RadarConfig = Field(default_factory=RadarConfig)
    navigation: NavigationConfig = Field(default_factory=NavigationConfig)
    airframe: AirframeConfig = Field(default_factory=AirframeConfig)
    formation: FormationConfig = Field(default_factory=FormationConfig)
    control: ControlConfig = Field(default_factory=ControlConfig)
    origin: GeodeticOrigin = Field(default_factory=GeodeticOrigin)
    envelope: EnvelopeConfig = Field(default_factory=EnvelopeConfig)
    uavs: list[UavConfig] = Field(min_length=1, max_length=MAX_UAVS)
    obstacles: list[ObstacleConfig] = Field(default_factory=list, max_length=256)

    @model_validator(mode="after")
    def _consistent(self) -> Scenario:
        ratio = self.control.dt_s / self.scenario.dt_s
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError("control.dt_s must be a whole multiple of scenario.dt_s")
        return self


class ScenarioError(ValueError):
    """A scenario file that cannot be read or does not validate; the message names fields."""


def _format_validation(err: ValidationError) -> str:
    lines = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "(top level)"
        lines.append(f"{loc}: {e['msg']}")
    return "\n".join(lines)


def parse_scenario(data: dict[str, Any], source: str = "<inline>") -> Scenario:
    """Validate a scenario given as a mapping (a parsed TOML file or a REST body)."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(f"invalid scenario {source}:\n{_format_validation(err)}") from err


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a TOML scenario file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise ScenarioError(f"cannot read scenario {p}: {err.strerror or err}") from err
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"invalid scenario {p}: not valid TOML: {err}") from err
    return parse_scenario(data, str(p))


SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"


def with_overrides(scenario: Scenario, assignments: list[str]) -> Scenario:
    """The scenario with ``section.field=value`` assignments applied and re-validated.

    ``value`` is read as a TOML value (``0.5``, ``true``, ``[1, 2]``, ``"text"``; a bare word
    is taken as a string, so quote a string that reads as another value, ``"true"``). Unknown
    sections or fields and invalid values raise :class:`ScenarioError` naming them, like a
    scenario file would.
    """
    data = scenario.model_dump()
    for item in assignments:
        key, sep, raw = item.partition("=")
        section, dot, name = (part.strip() for part in key.partition("."))
        if not sep or not dot or not section or not name:
            raise ScenarioError(f"override {item!r}: expected section.field=value")
        if isinstance(data.get(section), list):
            raise ScenarioError(f"override {item!r}: {section!r} is a list of entries; change "
                                "it in the scenario file")
        if not isinstance(data.get(section), dict):
            raise ScenarioError(f"override {item!r}: no section {section!r}")
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        data[section][name] = value
    return parse_scenario(data, "with overrides " + " ".join(assignments))


def scenario_to_toml(scenario: Scenario) -> str:
    """The scenario as TOML text that :func:`load_scenario` reads back to an equal scenario
    (every field written but unset optionals, comments not kept): tables for the sections,
    arrays of tables for ``uavs`` and ``obstacles``, inline tables for the route's segments."""

    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int | float):
            return repr(v)  # floats as Python writes them: TOML reads 1e-05, inf, nan alike
        if isinstance(v, str):
            return json.dumps(v)  # JSON's escapes are TOML's
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        if isinstance(v, list | tuple):
            return "[" + ", ".join(value(x) for x in v) + "]"
        raise TypeError(f"cannot write {type(v).__name__} as TOML")

    lines: list[str] = []
    for section, body in scenario.model_dump().items():
        if isinstance(body, dict):  # an unset optional (None) is left out: TOML has no null
            lines += [f"[{section}]", *(f"{k} = {value(v)}" for k, v in body.items()
                                        if v is not None), ""]
        else:
            for item in body:
                lines += [f"[[{section}]]", *(f"{k} = {value(v)}" for k, v in item.items()), ""]
    return "\n".join(lines)


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """A path as given, or the name of a shipped scenario (``paper`` ->
    ``scenarios/paper.toml``, ``stress/parked`` -> ``scenarios/stress/parked.toml``; never
    outside ``scenarios/``)."""
    p = Path(name_or_path)
    if p.exists():
        return p
    rel = p if p.suffix == ".toml" else p.with_name(f"{p.name}.toml")
    root = SCENARIO_DIR.resolve()
    for candidate in ((SCENARIO_DIR / rel).resolve(), SCENARIO_DIR / rel.name):
        if candidate.is_relative_to(root) and candidate.exists():
            return candidate
    raise ScenarioError(f"no scenario file {name_or_path!s} (and no shipped scenario by that name)")
