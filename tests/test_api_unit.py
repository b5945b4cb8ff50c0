"""REST API over an in-memory station (the :class:`api.service.StationPort` Protocol).

:class:`MemoryStation` keeps a scenario's vehicles, target, formation config and obstacles in
memory (positions from the scenario's initial state, advanced by :meth:`advance`); the routes,
the mission state machine, auth, validation and the stream are tested over it. The real
station is covered by ``test_api_e2e.py``.
"""

from __future__ import annotations

import asyncio
import json
import math
from collections.abc import Callable
from typing import Any

import httpx
import numpy as np
import pytest

from api.app import create_app
from api.live import ellipse95
from api.schemas import (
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
from api.settings import Settings, resolve_token
from planner.config import (
    FormationConfig,
    ObstacleConfig,
    Scenario,
    load_scenario,
    scenario_to_toml,
)
from planner.config import resolve_scenario_path as resolve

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
            tracking=True, lost=False, t_s=self.t_s,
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


def test_health_and_dashboard_are_open_api_needs_the_token() -> None:
    app, _, _ = make_app()
    assert call(app, "GET", "/health").json() == {"status": "ok", "mission_state": None}
    page = call(app, "GET", "/")
    assert page.status_code == 200 and "<canvas" in page.text
    assert call(app, "GET", "/static/app.js").status_code == 200
    for path in ("/api/v1/vehicles", "/api/v1/missions", "/api/v1/target", "/metrics"):
        r = call(app, "GET", path)
        assert r.status_code == 401, path
        assert r.headers["www-authenticate"] == "Bearer"
        assert call(app, "GET", path, headers={"Authorization": "Bearer wrong"}).status_code == 401
        assert call(app, "GET", path, headers=AUTH).status_code == 200, path


def test_mission_state_machine_and_conflicts() -> None:
    app, service, launcher = make_app()
    r = call(app, "POST", "/api/v1/missions", json={"scenario_name": "paper"}, headers=AUTH)
    assert r.status_code == 201 and r.json()["state"] == "created"
    assert r.json()["actions"] == ["start", "abort"]
    second = call(app, "POST", "/api/v1/missions", json={"scenario_name": "case1",
                                                         "duration_s": 20}, headers=AUTH)
    assert second.status_code == 201 and second.json()["duration_s"] == 20
    for action in ("pause", "resume"):
        r = call(app, "POST", f"/api/v1/missions/1/{action}", headers=AUTH)
        assert r.status_code == 409 and "created" in r.json()["detail"]
    assert call(app, "POST", "/api/v1/missions/1/start", headers=AUTH).json()["state"] == "running"
    # one mission flies at a time
    r = call(app, "POST", "/api/v1/missions/2/start", headers=AUTH)
    assert r.status_code == 409 and "one mission flies at a time" in r.json()["detail"]
    assert service.missions[2].state == "created"
    assert call(app, "POST", "/api/v1/missions/1/start", headers=AUTH).status_code == 409
    assert call(app, "POST", "/api/v1/missions/1/pause", headers=AUTH).json()["state"] == "paused"
    assert launcher.stations[0].paused
    assert call(app, "POST", "/api/v1/missions/1/pause", headers=AUTH).status_code == 409
    assert call(app, "POST", "/api/v1/missions/1/resume", headers=AUTH).json()["state"] == "running"
    assert not launcher.stations[0].paused
    launcher.stations[0].advance(0.1)
    m = call(app, "GET", "/api/v1/missions/1/metrics", headers=AUTH).json()
    assert m["state"] == "running" and m["metrics"]["control_steps"] == 1
    r = call(app, "POST", "/api/v1/missions/1/abort", headers=AUTH)
    assert r.json()["state"] == "aborted" and launcher.stations[0].stopped
    assert call(app, "POST", "/api/v1/missions/1/abort", headers=AUTH).status_code == 409
    assert call(app, "POST", "/api/v1/missions/1/start", headers=AUTH).status_code == 409
    # the final metrics: NaN as null
    m = call(app, "GET", "/api/v1/missions/1/metrics", headers=AUTH).json()
    assert m["metrics"]["estimation_error_rms_m"] is None
    # now the next one may fly, and reaches done at its duration
    assert call(app, "POST", "/api/v1/missions/2/start", headers=AUTH).json()["state"] == "running"
    launcher.stations[1].finish()
    done = call(app, "GET", "/api/v1/missions/2", headers=AUTH).json()
    assert done["state"] == "done" and done["end_reason"] == "duration" and done["actions"] == []
    created = call(app, "POST", "/api/v1/missions", json={"scenario_name": "paper"}, headers=AUTH)
    mid = created.json()["id"]
    r = call(app, "POST", f"/api/v1/missions/{mid}/abort", headers=AUTH)
    assert r.json()["state"] == "aborted"
    assert call(app, "GET", "/api/v1/missions/999", headers=AUTH).status_code == 404
    listing = call(app, "GET", "/api/v1/missions", headers=AUTH).json()["items"]
    assert [x["state"] for x in listing] == ["aborted", "done", "aborted"]


def test_inline_scenario_validated_with_field_and_reason() -> None:
    app, service, _ = make_app()
    base = json.loads(load_scenario(resolve("paper")).model_dump_json())
    r = call(app, "POST", "/api/v1/missions", json={"scenario": base}, headers=AUTH)
    assert r.status_code == 201 and r.json()["source"] == "inline"
    bad = {**base, "radar": {**base["radar"], "hfov_rad": -1}}
    r = call(app, "POST", "/api/v1/missions", json={"scenario": bad}, headers=AUTH)
    assert r.status_code == 422
    (err,) = r.json()["detail"]
    assert err["loc"] == ["body", "scenario", "radar", "hfov_rad"]
    assert "greater than 0" in err["msg"]
    r = call(app, "POST", "/api/v1/missions", json={"scenario": {**base, "typo": 1}},
             headers=AUTH)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "typo"
    two = {**base, "uavs": base["uavs"][:2]}
    r = call(app, "POST", "/api/v1/missions", json={"scenario": two}, headers=AUTH)
    assert r.status_code == 422 and "3 vehicles" in r.json()["detail"][0]["msg"]
    for body in ({}, {"scenario_name": "paper", "scenario": base}, {"scenario_name": "../x"},
                 {"scenario_name": "nope"}):
        r = call(app, "POST", "/api/v1/missions", json=body, headers=AUTH)
        assert r.status_code == 422, body
    assert len(service.missions) == 1  # nothing changed on a rejected request


def test_live_resources_over_a_flying_mission() -> None:
    app, _, launcher = make_app()
    assert call(app, "GET", "/api/v1/formation", headers=AUTH).status_code == 409
    assert call(app, "POST", "/api/v1/obstacles", headers=AUTH, json={
        "center_xy_m": [0, 0], "height_m": 10, "radius_m": 5}).status_code == 409
    call(app, "POST", "/api/v1/missions", json={"scenario_name": "paper_obstacles"}, headers=AUTH)
    call(app, "POST", "/api/v1/missions/1/start", headers=AUTH)
    st = launcher.stations[0]
    for _ in range(5):
        st.advance(0.1)
    v = call(app, "GET", "/api/v1/vehicles", headers=AUTH).json()["items"]
    assert [x["system_id"] for x in v] == [1, 2, 3]
    assert call(app, "GET", "/api/v1/vehicles/2", headers=AUTH).json()["system_id"] == 2
    assert call(app, "GET", "/api/v1/vehicles/9", headers=AUTH).status_code == 404
    assert call(app, "GET", "/api/v1/vehicles/0", headers=AUTH).status_code == 422
    page = call(app, "GET", "/api/v1/target/track?offset=1&limit=2", headers=AUTH).json()
    assert page["total"] == 5 and [p["t_s"] for p in page["items"]] == pytest.approx([0.2, 0.3])
    assert call(app, "GET", "/api/v1/target/track?limit=0", headers=AUTH).status_code == 422
    # formation: Table 2 case, then bounds; a rejected change changes nothing
    f = call(app, "PATCH", "/api/v1/formation", json={"case": 4}, headers=AUTH).json()
    assert f["mode"] == "fixed" and f["range_m"] == 50 and f["alpha_rad"] == pytest.approx(
        math.pi / 6)
    r = call(app, "PATCH", "/api/v1/formation", json={"range_min_m": 120}, headers=AUTH)
    assert r.status_code == 422 and "range_min_m must not exceed" in r.json()["detail"][0]["msg"]
    r = call(app, "PATCH", "/api/v1/formation", json={"range_m": -3}, headers=AUTH)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "range_m"]
    assert st.cfg.range_m == 50 and st.cfg.range_min_m == 30
    f = call(app, "PATCH", "/api/v1/formation", json={"mode": "optimise", "range_max_m": 80},
             headers=AUTH).json()
    assert f["mode"] == "optimise" and f["config"]["range_max_m"] == 80
    # obstacles
    obs = call(app, "GET", "/api/v1/obstacles", headers=AUTH).json()["items"]
    assert [o["id"] for o in obs] == [1, 2, 3]
    new = call(app, "POST", "/api/v1/obstacles", headers=AUTH, json={
        "center_xy_m": [500, 200], "height_m": 400, "radius_m": 50})
    assert new.status_code == 201 and new.json()["id"] == 4
    assert call(app, "POST", "/api/v1/obstacles", headers=AUTH, json={
        "center_xy_m": [500, 200], "height_m": 400, "radius_m": 0}).status_code == 422
    assert call(app, "DELETE", "/api/v1/obstacles/2", headers=AUTH).status_code == 204
    assert call(app, "DELETE", "/api/v1/obstacles/2", headers=AUTH).status_code == 404
    ids = [o["id"] for o in call(app, "GET", "/api/v1/obstacles", headers=AUTH).json()["items"]]
    assert ids == [1, 3, 4]
    text = call(app, "GET", "/metrics", headers=AUTH)
    assert text.headers["content-type"].startswith("text/plain; version=0.0.4")
    assert 'swarmtrack_missions{state="running"} 1.0' in text.text
    assert "swarmtrack_control_steps_total 5.0" in text.text
    assert 'swarmtrack_vehicle_heartbeat_age_seconds{system_id="3"} 0.1' in text.text


def test_stream_sends_state_events_at_the_rate() -> None:
    app, _, _ = make_app()
    call(app, "POST", "/api/v1/missions", json={"scenario_name": "paper"}, headers=AUTH)
    call(app, "POST", "/api/v1/missions/1/start", headers=AUTH)

    async def go() -> tuple[list[dict[str, Any]], float]:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://test") as c:
            loop = asyncio.get_running_loop()
            t0 = loop.time()
            r = await c.get("/api/v1/stream?rate_hz=10&max_events=6", headers=AUTH)
            return ([json.loads(line[6:]) for line in r.text.splitlines()
                     if line.startswith("data: ")], loop.time() - t0)

    events, wall = asyncio.run(go())
    assert len(events) == 6
    assert 0.4 <= wall < 1.5  # 5 periods of 0.1 s
    assert [v["system_id"] for v in events[0]["vehicles"]] == [1, 2, 3]
    assert events[0]["mission"]["state"] == "running"
    assert call(app, "GET", "/api/v1/stream?rate_hz=1", headers=AUTH).status_code == 422


def test_token_from_the_environment_or_generated_once(tmp_path: Any,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SWARMTRACK_API_TOKEN", "from-env")
    assert resolve_token(Settings(), tmp_path) == ("from-env", False)
    monkeypatch.delenv("SWARMTRACK_API_TOKEN")
    token, generated = resolve_token(Settings(), tmp_path)
    assert generated and len(token) >= 32
    assert (tmp_path / "api_token").stat().st_mode & 0o777 == 0o600
    assert resolve_token(Settings(), tmp_path) == (token, False)


def test_inline_scenario_written_back_as_toml(tmp_path: Any) -> None:
    for name in ("paper", "paper_obstacles", "case3"):
        sc = load_scenario(resolve(name))
        path = tmp_path / f"{name}.toml"
        path.write_text(scenario_to_toml(sc), encoding="utf-8")
        assert load_scenario(path) == sc
