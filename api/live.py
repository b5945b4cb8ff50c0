r"""The API's side of a flying :class:`gcs.station.GroundStation`, read through its views.

:class:`LiveStation` implements :class:`api.service.StationPort` from a feed of the station's
published :class:`gcs.view.StationView`\ s only — :class:`api.station_process.ProcessFeed` for
a station in its own process (what the API flies), :class:`gcs.view_feed.LocalFeed` for one in
this process — so a request never touches the station's internals and never waits for, or
delays, a control step. Every live change is sent as a :mod:`gcs.operator` command, which the
station applies between two steps: the formation configuration (a validated copy), the
obstacles (the whole list, for optimiser and controller), vehicle commands, pause, resume,
stop. Derived figures are computed here, once per published view however many clients ask:
the Fisher information of the applied formation; the metrics so far come folded, step by
step, by the feed's :class:`gcs.running_metrics.RunningMetrics`.

:func:`write_mission_files` writes a flown mission's directory (``timeseries.npz``,
``metrics.json``, ``scenario.toml``; :func:`gcs.records.mission_dir.write_mission_dir`).
"""

from __future__ import annotations

import logging
import math
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from api.schemas import (
    CuePublic,
    EllipsePublic,
    FormationPublic,
    LinkPublic,
    ObstaclePublic,
    PositionPublic,
    TargetPublic,
    TargetState,
    TrackPage,
    TrackPoint,
    TruthPublic,
    VehiclePublic,
)
from api.service import StationPort
from gcs.operator import (
    CommandVehicle,
    OperatorCommand,
    Pause,
    Resume,
    SetCue,
    SetFormation,
    SetObstacles,
    Stop,
)
from gcs.records.mission_dir import MissionError, write_mission_dir
from gcs.station import GroundStation
from gcs.view import StationView
from gcs.view_feed import LocalFeed
from planner.config import FormationConfig, ObstacleConfig, Scenario, scenario_to_toml
from planner.formation import fim_logdet, predict_track
from planner.frames import enu_to_geodetic
from swarmlink.px4 import Px4AutoSubMode, Px4MainMode

log = logging.getLogger(__name__)

CHI2_2DOF_95 = -2.0 * math.log(0.05)


def json_safe(value: Any) -> Any:
    """``value`` with NumPy scalars and arrays as Python ones and non-finite floats as None."""
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def matrix(a: np.ndarray) -> list[list[float | None]]:
    out: list[list[float | None]] = json_safe(np.asarray(a, float))
    return out


def ellipse95(cov_xy: np.ndarray) -> EllipsePublic | None:
    c = 0.5 * (np.asarray(cov_xy, float) + np.asarray(cov_xy, float).T)
    if not np.all(np.isfinite(c)):
        return None
    w, v = np.linalg.eigh(c)
    w = np.clip(w, 0.0, None)
    return EllipsePublic(semi_major_m=float(math.sqrt(CHI2_2DOF_95 * w[1])),
                         semi_minor_m=float(math.sqrt(CHI2_2DOF_95 * w[0])),
                         angle_rad=float(math.atan2(v[1, 1], v[0, 1])))


def mode_name(mode: tuple[int, int]) -> str:
    main, sub = mode
    try:
        name = Px4MainMode(main).name
    except ValueError:
        return f"custom({main},{sub})"
    if main == Px4MainMode.AUTO:
        try:
            return f"AUTO.{Px4AutoSubMode(sub).name}"
        except ValueError:
            return f"AUTO.{sub}"
    return name


def geodetic(scenario: Scenario, enu: np.ndarray) -> PositionPublic:
    o = scenario.origin
    lat, lon, alt = enu_to_geodetic(enu, o.lat_deg, o.lon_deg, o.alt_m)
    return PositionPublic(enu_m=[float(x) for x in enu], lat_deg=lat, lon_deg=lon, alt_m=alt)


class StationFeed(Protocol):
    """Where a :class:`LiveStation` reads and sends (see the module docstring)."""

    scenario: Scenario

    @property
    def view(self) -> StationView: ...

    def figures(self) -> dict[str, Any]: ...

    def send(self, command: OperatorCommand) -> None: ...


class LiveStation(StationPort):
    """The :class:`~api.service.StationPort` of one flying station, over its ``feed``."""

    def __init__(self, feed: StationFeed | GroundStation) -> None:
        self.feed: StationFeed = LocalFeed(feed) if isinstance(feed, GroundStation) else feed
        self.scenario = self.feed.scenario
        self._obstacles = dict(enumerate(self.scenario.obstacles, start=1))
        self._next_obstacle = len(self._obstacles) + 1
        self._cfg = self.scenario.formation
        tc = self.scenario.target
        self._cue = (tuple(tc.cue_xy_m or tc.initial_xy_m), tc.cue_sigma_m)
        self._fim: tuple[int, list[list[float | None]] | None] = (-1, None)
        self._built: dict[str, tuple[StationView, Any]] = {}

    def _once_per_view(self, kind: str, build: Callable[[StationView], Any]) -> Any:
        """``build(view)`` once per published view, however many clients ask for it."""
        view = self.view
        hit = self._built.get(kind)
        if hit is None or hit[0] is not view:
            hit = self._built[kind] = (view, build(view))
        return hit[1]

    @property
    def view(self) -> StationView:
        return self.feed.view

    # -- reads ------------------------------------------------------------------------------
    def mission_time_s(self) -> float | None:
        return self.view.mission_time_s

    def vehicles(self) -> list[VehiclePublic]:
        out: list[VehiclePublic] = self._once_per_view("vehicles", self._vehicles)
        return out

    def _vehicles(self, view: StationView) -> list[VehiclePublic]:
        out = []
        for v in view.vehicles:
            health = None
            if v.health is not None:
                h = v.health
                health = LinkPublic(heartbeat_age_s=h.heartbeat_age_s,
                                    packets_received=h.packets_received,
                                    packets_lost=h.packets_lost,
                                    loss_fraction=float(h.loss_fraction), rtt_s=h.rtt_s,
                                    rtt_smoothed_s=h.rtt_smoothed_s,
                                    rejected_frames=h.rejected_frames,
                                    rejected_by_reason=dict(h.rejected_by_reason))
            has = v.mean is not None and v.cov is not None
            out.append(VehiclePublic(
                system_id=v.system_id, mode="unknown" if v.mode is None else mode_name(v.mode),
                armed=v.armed, in_formation=v.in_formation, t_s=v.belief_t_s if has else None,
                position=None if v.mean is None else geodetic(self.scenario, v.mean[:3]),
                pitch_rad=None if v.mean is None else float(v.mean[3]),
                yaw_rad=None if v.mean is None else float(v.mean[4]),
                covariance=None if v.cov is None else matrix(v.cov),
                reference_enu_m=None if v.reference_enu_m is None else list(v.reference_enu_m),
                link=health, silent_s=v.silent_s, stale=v.stale,
                operator_goal=v.operator_goal))
        return out

    def target(self) -> TargetPublic:
        out: TargetPublic = self._once_per_view("target", self._target)
        return out

    def _target(self, view: StationView) -> TargetPublic:
        t = view.target
        truth = None
        if t.truth is not None:
            ts, s = t.truth
            truth = TruthPublic(t_s=ts, x_m=float(s[0]), y_m=float(s[1]), heading_rad=float(s[2]))
        if t.mean is None or t.cov is None:
            return TargetPublic(tracking=False, lost=True, phase=t.phase, t_s=None, state=None,
                                covariance=None, position=None, ellipse95=None, truth=truth)
        m, c = t.mean, t.cov
        return TargetPublic(
            tracking=True, lost=t.lost, phase=t.phase, t_s=t.t_s,
            state=TargetState(x_m=float(m[0]), y_m=float(m[1]), heading_rad=float(m[2]),
                              speed_mps=float(m[3]), turn_rate_radps=float(m[4])),
            covariance=matrix(c), position=geodetic(self.scenario, np.array([m[0], m[1], 0.0])),
            ellipse95=ellipse95(c[:2, :2]), truth=truth)

    def track(self, offset: int, limit: int) -> TrackPage:
        log_ = self.view.track
        assert log_ is not None  # a feed's view always has its track
        items = [TrackPoint(t_s=float(t), x_m=float(e[0]), y_m=float(e[1]),
                            heading_rad=float(e[2]), speed_mps=float(e[3]),
                            turn_rate_radps=float(e[4]), covariance_xy=matrix(c))
                 for t, e, c in log_.page(offset, limit)]
        return TrackPage(total=len(log_), offset=offset, limit=limit, items=items)

    def _fim_matrix(self, view: StationView) -> list[list[float | None]] | None:
        if self._fim[0] == view.steps:  # once per published step, however many readers
            return self._fim[1]
        f = view.formation
        fim = None
        r = f.result
        if r is not None and f.frame is not None and f.altitudes_m is not None \
                and len(f.altitudes_m) == len(r.angles_rad):
            track = predict_track(f.frame, f.dt_s, f.horizon)
            _, _, fim_m = fim_logdet(np.array([r.alpha_rad, r.range_m, r.rotation_rad]),
                                     track, f.altitudes_m, self.scenario.radar)
            fim = matrix(fim_m)
        self._fim = (view.steps, fim)
        return fim

    def formation(self) -> FormationPublic:
        out: FormationPublic = self._once_per_view("formation", self._formation)
        return out

    def _formation(self, view: StationView) -> FormationPublic:
        f = view.formation
        base: dict[str, Any] = dict(mode=f.cfg.mode, members=list(f.members),
                                    config=f.cfg.model_dump(mode="json"))
        r = f.result
        if r is None:
            return FormationPublic(alpha_rad=None, angles_rad=None, range_m=None,
                                   rotation_rad=None, fim_logdet=None, fim=None, feasible=None,
                                   violations=[], **base)
        base["mode"] = r.mode
        solved = f.solved or r
        return FormationPublic(
            alpha_rad=float(r.alpha_rad), angles_rad=[float(a) for a in r.angles_rad],
            range_m=float(r.range_m), rotation_rad=float(r.rotation_rad),
            fim_logdet=json_safe(float(r.fim_logdet)), fim=self._fim_matrix(view),
            feasible=bool(solved.feasible), violations=list(solved.violations),
            fallback=solved is not r and not solved.feasible, **base)

    def obstacles(self) -> list[ObstaclePublic]:
        return [ObstaclePublic(id=k, center_xy_m=o.center_xy_m, height_m=o.height_m,
                               radius_m=o.radius_m) for k, o in self._obstacles.items()]

    def metrics(self) -> dict[str, Any]:
        view = self.view
        out: dict[str, Any] = dict(self.feed.figures())
        out.update(self.counters())
        out["mission_time_s"] = view.mission_time_s
        out["mode"] = view.mode
        out["paused"] = view.paused
        return json_safe(out)  # type: ignore[no-any-return]

    def counters(self) -> dict[str, float]:
        return dict(self.view.counters)

    # -- controls ---------------------------------------------------------------------------
    def formation_config(self) -> FormationConfig:
        return self._cfg

    def set_formation_config(self, cfg: FormationConfig) -> None:
        self._cfg = cfg
        self.feed.send(SetFormation(cfg))

    def add_obstacle(self, obstacle: ObstacleConfig) -> ObstaclePublic:
        k = self._next_obstacle
        self._next_obstacle += 1
        self._obstacles[k] = obstacle
        self.feed.send(SetObstacles(tuple(self._obstacles.items())))
        return ObstaclePublic(id=k, center_xy_m=obstacle.center_xy_m,
                              height_m=obstacle.height_m, radius_m=obstacle.radius_m)

    def remove_obstacle(self, obstacle_id: int) -> bool:
        if self._obstacles.pop(obstacle_id, None) is None:
            return False
        self.feed.send(SetObstacles(tuple(self._obstacles.items())))
        return True

    def command_vehicle(self, system_id: int, action: str) -> None:
        self.feed.send(CommandVehicle(system_id, action))  # type: ignore[arg-type]

    def cue(self) -> CuePublic:
        (x, y), sigma = self._cue
        searching = self.view.target.phase in ("acquire", "reacquire")
        return CuePublic(xy_m=(float(x), float(y)), sigma_m=float(sigma), searching=searching)

    def set_cue(self, xy_m: tuple[float, float], sigma_m: float) -> CuePublic:
        self._cue = (xy_m, sigma_m)
        self.feed.send(SetCue(xy_m, sigma_m))
        return self.cue()

    def pause(self) -> None:
        self.feed.send(Pause())

    def resume(self) -> None:
        self.feed.send(Resume())

    def stop(self) -> None:
        self.feed.send(Stop())


# ------------------------------------------------------------------------------ scenario TOML
def write_mission_files(directory: Path, mission_id: int, scenario: Scenario,
                        scenario_path: Path | None, station: GroundStation,
                        summary: Mapping[str, Any]) -> Path | None:
    """``timeseries.npz``, ``metrics.json``, ``scenario.toml`` of a flown mission (None, with a
    log line, when it recorded no step)."""
    if station.recorder is None or not station.recorder.steps["t_s"]:
        log.warning("mission %d recorded no control step; no mission files", mission_id)
        return None
    arrays = station.arrays()
    try:
        if scenario_path is not None:
            return write_mission_dir(directory, scenario_path, summary, arrays)
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "scenario.toml"
            path.write_text("# written by swarmtrack's API from a mission created with an inline "
                            "scenario\n" + scenario_to_toml(scenario), encoding="utf-8")
            return write_mission_dir(directory, path, summary, arrays)
    except MissionError as err:
        log.error("mission %d: cannot write the mission directory: %s", mission_id, err)
        return None
