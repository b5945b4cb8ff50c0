"""The API's view of a real :class:`gcs.station.GroundStation`, on the station's event loop.

:class:`LiveStation` implements :class:`api.service.StationPort` by reading the station's
fusion, pipeline and recorder between control steps (every route is ``async`` and nothing in
a step awaits, so a request never sees half a step) and applies live changes the same way:
the formation optimiser's frozen config is replaced by a validated copy, obstacles go through
:meth:`gcs.pipeline.TrackingPipeline.set_obstacles` (optimiser and controller).

:class:`StationLauncher` implements :class:`api.service.Launcher`: each started mission is one
``GroundStation.run()`` task on the links of one :class:`gcs.station.StationConfig`; at its
end the mission directory gets ``timeseries.npz``, ``metrics.json`` and ``scenario.toml``
(:func:`gcs.records.mission_dir.write_mission_dir`; the first mission in ``mission_dir``, later
ones in
``mission_dir/mission-<id>``).
"""

from __future__ import annotations

import asyncio
import logging
import math
import tempfile
from collections.abc import Callable, Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from api.schemas import (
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
from api.service import Mission, StationPort
from gcs.metrics import compute_metrics
from gcs.records.mission_dir import MissionError, write_mission_dir
from gcs.station import GroundStation, StationConfig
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


class LiveStation(StationPort):
    """The :class:`~api.service.StationPort` of one running :class:`GroundStation`."""

    def __init__(self, station: GroundStation) -> None:
        self.station = station
        self.scenario = station.scenario
        self._obstacles = dict(enumerate(station.pipeline.obstacles, start=1))
        self._next_obstacle = len(self._obstacles) + 1

    # -- reads ------------------------------------------------------------------------------
    def mission_time_s(self) -> float | None:
        st = self.station
        now = st.fusion.now_s
        if st.start_t_s is None or now is None:
            return None
        return max(0.0, now - st.start_t_s)

    def _last_reference(self, index: int) -> list[float] | None:
        rec = self.station.recorder
        if rec is None or not rec.steps["reference"]:
            return None
        ref = np.asarray(rec.steps["reference"][-1][index], float)
        return None if not np.all(np.isfinite(ref[:3])) else [float(x) for x in ref[:3]]

    def vehicles(self) -> list[VehiclePublic]:
        st = self.station
        now = st.fusion.now_s
        members = set(st.members)
        out = []
        for i in range(len(st.config.urls)):
            status = st.status.get(i)
            link = st.links.get(i)
            uav = None if link is None else link.vehicles.get(i + 1)
            belief = None if now is None else st.fusion.belief(i, now)
            health = None
            if uav is not None:
                h = uav.health()
                health = LinkPublic(heartbeat_age_s=h.heartbeat_age_s,
                                    packets_received=h.packets_received,
                                    packets_lost=h.packets_lost,
                                    loss_fraction=float(h.loss_fraction), rtt_s=h.rtt_s,
                                    rtt_smoothed_s=h.rtt_smoothed_s,
                                    rejected_frames=h.rejected_frames,
                                    rejected_by_reason=dict(h.rejected_by_reason))
            out.append(VehiclePublic(
                system_id=i + 1, mode="unknown" if status is None else mode_name(status.mode),
                armed=None if status is None else status.armed, in_formation=i in members,
                t_s=now if belief is not None else None,
                position=None if belief is None else geodetic(self.scenario, belief[0][:3]),
                pitch_rad=None if belief is None else float(belief[0][3]),
                yaw_rad=None if belief is None else float(belief[0][4]),
                covariance=None if belief is None else matrix(belief[1]),
                reference_enu_m=self._last_reference(i), link=health))
        return out

    def target(self) -> TargetPublic:
        st = self.station
        truth = None
        if st.truth_target_latest is not None:
            t, s = st.truth_target_latest
            truth = TruthPublic(t_s=t, x_m=float(s[0]), y_m=float(s[1]), heading_rad=float(s[2]))
        ukf = st.pipeline.ukf
        if ukf is None:
            return TargetPublic(tracking=False, lost=True, t_s=None, state=None, covariance=None,
                                position=None, ellipse95=None, truth=truth)
        m, c = np.asarray(ukf.mean, float), np.asarray(ukf.cov, float)
        return TargetPublic(
            tracking=True, lost=st.target_lost, t_s=st._last_t,
            state=TargetState(x_m=float(m[0]), y_m=float(m[1]), heading_rad=float(m[2]),
                              speed_mps=float(m[3]), turn_rate_radps=float(m[4])),
            covariance=matrix(c), position=geodetic(self.scenario, np.array([m[0], m[1], 0.0])),
            ellipse95=ellipse95(c[:2, :2]), truth=truth)

    def track(self, offset: int, limit: int) -> TrackPage:
        rec = self.station.recorder
        if rec is None:
            return TrackPage(total=0, offset=offset, limit=limit, items=[])
        s = rec.steps
        idx = [k for k, e in enumerate(s["target_est"]) if np.isfinite(e[0])]
        items = []
        for k in idx[offset:offset + limit]:
            e, c = s["target_est"][k], np.asarray(s["target_cov"][k], float)
            items.append(TrackPoint(t_s=float(s["t_s"][k]), x_m=float(e[0]), y_m=float(e[1]),
                                    heading_rad=float(e[2]), speed_mps=float(e[3]),
                                    turn_rate_radps=float(e[4]), covariance_xy=matrix(c[:2, :2])))
        return TrackPage(total=len(idx), offset=offset, limit=limit, items=items)

    def formation(self) -> FormationPublic:
        st = self.station
        p = st.pipeline
        f = p.last_formation
        cfg = p.formation.cfg
        members = [i + 1 for i in st.members]
        base: dict[str, Any] = dict(mode=cfg.mode, members=members,
                                    config=cfg.model_dump(mode="json"))
        if f is None:
            return FormationPublic(alpha_rad=None, angles_rad=None, range_m=None,
                                   rotation_rad=None, fim_logdet=None, fim=None, feasible=None,
                                   violations=[], **base)
        fim = None
        if p.frame is not None and st.members:
            alt = np.array([p.altitudes.get(i, 300.0 + i) for i in st.members])
            track = predict_track(p.frame, p.problem.dt_s, p.problem.horizon)
            if len(alt) == len(f.angles_rad):
                _, _, fim_m = fim_logdet(np.array([f.alpha_rad, f.range_m, f.rotation_rad]),
                                         track, alt, self.scenario.radar)
                fim = matrix(fim_m)
        base["mode"] = f.mode
        return FormationPublic(
            alpha_rad=float(f.alpha_rad), angles_rad=[float(a) for a in f.angles_rad],
            range_m=float(f.range_m), rotation_rad=float(f.rotation_rad),
            fim_logdet=json_safe(float(f.fim_logdet)), fim=fim, feasible=bool(f.feasible),
            violations=list(f.violations), **base)

    def obstacles(self) -> list[ObstaclePublic]:
        return [ObstaclePublic(id=k, center_xy_m=o.center_xy_m, height_m=o.height_m,
                               radius_m=o.radius_m) for k, o in self._obstacles.items()]

    def metrics(self) -> dict[str, Any]:
        rec = self.station.recorder
        out: dict[str, Any] = {}
        if rec is not None and rec.steps["t_s"]:
            out.update(compute_metrics(rec.arrays(), self.scenario))
        out.update(self.counters())
        out["mission_time_s"] = self.mission_time_s()
        out["mode"] = self.station.mode
        out["paused"] = self.station.paused
        return json_safe(out)  # type: ignore[no-any-return]

    def counters(self) -> dict[str, float]:
        st = self.station
        c = st.fusion.counters
        lat = st.latencies_s[-200:]
        return {
            "control_steps": float(st.steps), "skipped_ticks": float(st.skipped_ticks),
            "radar_received": float(c.radar_received), "radar_used": float(c.radar_used),
            "radar_gated": float(c.radar_gated), "radar_stale_dropped":
            float(c.radar_stale_dropped), "clock_resets": float(c.clock_resets),
            "command_refusals": float(sum(lc.refusals for lc in st.lifecycles.values())),
            "formation_members": float(len(st.members)),
            "target_lost": float(st.target_lost),
            "latency_median_s": float(np.median(lat)) if lat else math.nan,
        }

    # -- controls ---------------------------------------------------------------------------
    def formation_config(self) -> FormationConfig:
        return self.station.pipeline.formation.cfg

    def set_formation_config(self, cfg: FormationConfig) -> None:
        pipeline = self.station.pipeline
        opt = pipeline.formation
        if cfg.mode != opt.cfg.mode:
            opt.reset()  # the last optimised goal means nothing for the new mode
        if cfg.mode == "fixed":
            # the pipeline keeps its last feasible formation when a solve is infeasible; a
            # fixed configuration asked for is flown as asked (its violations are reported)
            pipeline.last_formation = None
        opt.cfg = cfg

    def add_obstacle(self, obstacle: ObstacleConfig) -> ObstaclePublic:
        k = self._next_obstacle
        self._next_obstacle += 1
        self._obstacles[k] = obstacle
        self.station.pipeline.set_obstacles(list(self._obstacles.values()))
        return ObstaclePublic(id=k, center_xy_m=obstacle.center_xy_m,
                              height_m=obstacle.height_m, radius_m=obstacle.radius_m)

    def remove_obstacle(self, obstacle_id: int) -> bool:
        if self._obstacles.pop(obstacle_id, None) is None:
            return False
        self.station.pipeline.set_obstacles(list(self._obstacles.values()))
        return True

    def pause(self) -> None:
        self.station.pause()

    def resume(self) -> None:
        self.station.resume()

    def stop(self) -> None:
        self.station.stop()


# ------------------------------------------------------------------------------ scenario TOML
def write_mission_files(directory: Path, mission: Mission, station: GroundStation,
                        summary: Mapping[str, Any]) -> Path | None:
    """``timeseries.npz``, ``metrics.json``, ``scenario.toml`` of a flown mission (None, with a
    log line, when it recorded no step)."""
    if station.recorder is None or not station.recorder.steps["t_s"]:
        log.warning("mission %d recorded no control step; no mission files", mission.id)
        return None
    arrays = station.arrays()
    try:
        if mission.scenario_path is not None:
            return write_mission_dir(directory, mission.scenario_path, summary, arrays)
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "scenario.toml"
            path.write_text("# written by swarmtrack's API from a mission created with an inline "
                            "scenario\n" + scenario_to_toml(mission.scenario), encoding="utf-8")
            return write_mission_dir(directory, path, summary, arrays)
    except MissionError as err:
        log.error("mission %d: cannot write the mission directory: %s", mission.id, err)
        return None


class StationLauncher:
    """Flies each started mission as one ``GroundStation.run()`` task on ``config``'s links."""

    def __init__(self, config: StationConfig) -> None:
        self.config = config
        self.vehicle_count = len(config.urls)
        self.stations: list[GroundStation] = []
        self._task: asyncio.Task[None] | None = None

    def busy(self) -> bool:
        return self._task is not None and not self._task.done()

    def mission_dir(self, mission: Mission) -> Path | None:
        root = self.config.mission_dir
        if root is None:
            return None
        return root if not self.stations else root / f"mission-{mission.id}"

    def launch(self, mission: Mission, on_end: Callable[[dict[str, Any]], None]) -> LiveStation:
        directory = self.mission_dir(mission)
        cfg = replace(self.config, duration_s=mission.duration_s, mission_dir=directory,
                      resume=self.config.resume and not self.stations)
        station = GroundStation(mission.scenario, cfg)
        self.stations.append(station)

        async def fly() -> None:
            summary: dict[str, Any]
            try:
                summary = await station.run()
                if directory is not None:
                    write_mission_files(directory, mission, station, summary)
            except Exception as err:  # the mission fails; the API stays up and says why
                log.exception("mission %d failed", mission.id)
                summary = {"error": f"{type(err).__name__}: {err}"}
            on_end(json_safe(summary))

        self._task = asyncio.create_task(fly(), name=f"mission-{mission.id}")
        return LiveStation(station)
