"""The REST API over an in-memory station (the :class:`api.service.StationPort` Protocol).

:class:`MemoryStation` keeps a scenario's vehicles, target, formation config and obstacles in
memory (positions from the scenario's initial state, advanced by :meth:`advance`);
:func:`make_app` wires it to the real app with the test token, :func:`call` sends one request
in process (no sockets).
"""


import asyncio
import math
from collections.abc import Callable
from typing import Any

import httpx
import numpy as np

from api.app import create_app
from api.live import ellipse95
from api.schemas import (
    CuePublic,
    FormationPublic,
    LinkPublic,
    ObstaclePublic,
    PositionPublic,
    TargetPublic,
    TargetState,
    TrackPage,
    TrackPoint,
    VehiclePublic,
)
from api.service import Mission, MissionService
from api.settings import Settings
from planner.config import (
    FormationConfig,
    ObstacleConfig,
    Scenario,
)

TOKEN = "unit-test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


class MemoryStation:
    """A StationPort whose state lives in memory (no links, no solver)."""

    def __init__(self, scenario: Scenario, on_end: Callable[[dict[str, Any]], None]) -> None:
        self.scenario = scenario
        self.on_end = on_end
        self.t_s = 0.0
        self.paused = False
        self.stopped = False
        self.cfg = scenario.formation
        self._obstacles = dict(enumerate(scenario.obstacles, start=1))
        self._next = len(self._obstacles) + 1
        self.history: list[tuple[float, np.ndarray]] = []
        self.vehicle_commands: list[tuple[int, str]] = []
        self.cues: list[tuple[tuple[float, float], float]] = []

    def advance(self, dt_s: float) -> None:
        self.t_s += dt_s
        self.history.append((self.t_s, np.array([20.0 * self.t_s, 0.0, 0.0, 20.0, 0.0])))

    def finish(self, reason: str = "duration") -> None:
        self.on_end({"end_reason": reason, "control_steps": len(self.history),
                     "estimation_error_rms_m": float("nan")})

    def vehicles(self) -> list[VehiclePublic]:
        out = []
        for i, u in enumerate(self.scenario.uavs):
            p = list(u.initial_position_m)
            p[0] += 20.0 * self.t_s
            out.append(VehiclePublic(
                system_id=i + 1, mode="AUTO.LOITER" if self.paused else "OFFBOARD", armed=True,
                in_formation=True, t_s=self.t_s,
                position=PositionPublic(enu_m=p, lat_deg=0.0, lon_deg=0.0, alt_m=p[2]),
                pitch_rad=0.0, yaw_rad=0.0, covariance=np.eye(5).tolist(), reference_enu_m=p,
                link=LinkPublic(heartbeat_age_s=0.1, packets_received=10, packets_lost=0,
                                loss_fraction=0.0, rtt_s=None, rtt_smoothed_s=None)))
        return out

    def target(self) -> TargetPublic:
        cov = np.diag([4.0, 1.0, 0.01, 0.1, 0.001])
        return TargetPublic(
            tracking=True, lost=False, phase="track", t_s=self.t_s,
            state=TargetState(x_m=20.0 * self.t_s, y_m=0.0, heading_rad=0.0, speed_mps=20.0,
                              turn_rate_radps=0.0), covariance=cov.tolist(), position=None,
            ellipse95=ellipse95(cov[:2, :2]), truth=None)

    def track(self, offset: int, limit: int) -> TrackPage:
        items = [TrackPoint(t_s=t, x_m=float(m[0]), y_m=float(m[1]), heading_rad=0.0,
                            speed_mps=20.0, turn_rate_radps=0.0, covariance_xy=np.eye(2).tolist())
                 for t, m in self.history[offset:offset + limit]]
        return TrackPage(total=len(self.history), offset=offset, limit=limit, items=items)

    def formation(self) -> FormationPublic:
        c = self.cfg
        return FormationPublic(mode=c.mode, alpha_rad=c.alpha_rad, angles_rad=[
            -c.alpha_rad, c.alpha_rad, 0.0], range_m=c.range_m, rotation_rad=c.rotation_rad,
            fim_logdet=1.0, fim=np.eye(2).tolist(), feasible=True, violations=[],
            members=[1, 2, 3], config=c.model_dump(mode="json"))

    def formation_config(self) -> FormationConfig:
        return self.cfg

    def set_formation_config(self, cfg: FormationConfig) -> None:
        self.cfg = cfg

    def obstacles(self) -> list[ObstaclePublic]:
        return [ObstaclePublic(id=k, center_xy_m=o.center_xy_m, height_m=o.height_m,
                               radius_m=o.radius_m) for k, o in self._obstacles.items()]

    def add_obstacle(self, obstacle: ObstacleConfig) -> ObstaclePublic:
        k, self._next = self._next, self._next + 1
        self._obstacles[k] = obstacle
        return self.obstacles()[-1]

    def remove_obstacle(self, obstacle_id: int) -> bool:
        return self._obstacles.pop(obstacle_id, None) is not None

    def pause(self) -> None:
        self.paused = True

    def resume(self) -> None:
        self.paused = False

    def stop(self) -> None:
        self.stopped = True
        self.finish("aborted")

    def command_vehicle(self, system_id: int, action: str) -> None:
        self.vehicle_commands.append((system_id, action))

    def cue(self) -> CuePublic:
        xy, sigma = self.cues[-1] if self.cues else (self.scenario.target.initial_xy_m, 50.0)
        return CuePublic(xy_m=(float(xy[0]), float(xy[1])), sigma_m=sigma, searching=False)

    def set_cue(self, xy_m: tuple[float, float], sigma_m: float) -> CuePublic:
        self.cues.append((xy_m, sigma_m))
        return self.cue()

    def mission_time_s(self) -> float | None:
        return self.t_s

    def metrics(self) -> dict[str, Any]:
        return {"control_steps": len(self.history), "mission_time_s": self.t_s}

    def counters(self) -> dict[str, float]:
        return {"control_steps": float(len(self.history)), "radar_used": 0.0,
                "radar_gated": 0.0, "command_refusals": 0.0, "formation_members": 3.0,
                "target_lost": 0.0, "latency_median_s": math.nan}


class MemoryLauncher:
    vehicle_count = 3

    def __init__(self) -> None:
        self.stations: list[MemoryStation] = []

    def busy(self) -> bool:
        return False

    def launch(self, mission: Mission, on_end: Callable[[dict[str, Any]], None]) -> MemoryStation:
        st = MemoryStation(mission.scenario, on_end)
        self.stations.append(st)
        return st


def make_app() -> tuple[Any, MissionService, MemoryLauncher]:
    launcher = MemoryLauncher()
    service = MissionService(launcher)
    return create_app(service, TOKEN, Settings()), service, launcher


def call(app: Any, method: str, path: str, **kw: Any) -> httpx.Response:
    async def go() -> httpx.Response:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://test") as c:
            return await c.request(method, path, **kw)
    return asyncio.run(go())
