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
from typing import Any

import httpx
import pytest

from api.settings import Settings, resolve_token
from planner.config import (
    load_scenario,
    scenario_to_toml,
)
from planner.config import resolve_scenario_path as resolve
from tests.support.api_memory import AUTH, call, make_app

pytestmark = pytest.mark.unit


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
    # a slow client may ask for one event in 10 s (issue 18: 5 Hz was a minimum); not slower
    assert call(app, "GET", "/api/v1/stream?rate_hz=0.01", headers=AUTH).status_code == 422
    slow = call(app, "GET", "/api/v1/stream?rate_hz=1&max_events=1", headers=AUTH)
    assert slow.status_code == 200 and slow.text.count("event: state") == 1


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


def test_per_vehicle_commands() -> None:
    app, _service, launcher = make_app()
    assert call(app, "POST", "/api/v1/vehicles/2/hold", headers=AUTH).status_code == 409
    call(app, "POST", "/api/v1/missions", json={"scenario_name": "paper"}, headers=AUTH)
    call(app, "POST", "/api/v1/missions/1/start", headers=AUTH)
    r = call(app, "POST", "/api/v1/vehicles/2/rtl", headers=AUTH)
    assert r.status_code == 202 and r.json()["action"] == "rtl"
    assert call(app, "POST", "/api/v1/vehicles/2/rejoin", headers=AUTH).status_code == 202
    assert launcher.stations[0].vehicle_commands == [(2, "rtl"), (2, "rejoin")]
    assert call(app, "POST", "/api/v1/vehicles/9/hold", headers=AUTH).status_code == 404
    assert call(app, "POST", "/api/v1/vehicles/2/selfdestruct", headers=AUTH).status_code == 422
    assert call(app, "POST", "/api/v1/vehicles/2/hold").status_code == 401


def test_the_cue_is_read_and_changed_and_a_bad_one_refused() -> None:
    app, _service, launcher = make_app()
    cue = {"xy_m": [600.0, -300.0], "sigma_m": 300.0}
    assert call(app, "PUT", "/api/v1/target/cue", json=cue, headers=AUTH).status_code == 409
    call(app, "POST", "/api/v1/missions", json={"scenario_name": "paper"}, headers=AUTH)
    call(app, "POST", "/api/v1/missions/1/start", headers=AUTH)
    r = call(app, "PUT", "/api/v1/target/cue", json=cue, headers=AUTH)
    assert r.status_code == 200 and r.json()["xy_m"] == [600.0, -300.0]
    assert call(app, "GET", "/api/v1/target/cue", headers=AUTH).json()["sigma_m"] == 300.0
    assert launcher.stations[0].cues == [((600.0, -300.0), 300.0)]
    for bad in ({"xy_m": [1.0], "sigma_m": 5.0}, {"xy_m": [0.0, 0.0], "sigma_m": -1.0},
                {"xy_m": [0.0, 0.0], "sigma_m": 5.0, "extra": 1}, {"xy_m": ["a", 0.0],
                                                                     "sigma_m": 5.0}):
        assert call(app, "PUT", "/api/v1/target/cue", json=bad, headers=AUTH).status_code == 422
    assert call(app, "PUT", "/api/v1/target/cue", json=cue).status_code == 401
    assert len(launcher.stations[0].cues) == 1  # the refused changed nothing
