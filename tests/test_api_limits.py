"""Bounded input (issue 14, "What broke" 1, 2, 6, 7, 9): body size, stream count, non-finite
and absurd values, what a 422 may echo, metric labels — over the in-memory station."""

from __future__ import annotations

import asyncio
import json
import math
from collections.abc import AsyncIterator
from typing import Any

import httpx
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from api.limits import BodyLimit, StreamSlots, validation_details
from tests.support.api_memory import AUTH, call, make_app

pytestmark = pytest.mark.unit

JSON = {**AUTH, "content-type": "application/json"}


def _flying() -> tuple[Any, Any]:
    app, service, _launcher = make_app()
    assert call(app, "POST", "/api/v1/missions", json={"scenario_name": "paper"},
                headers=AUTH).status_code == 201
    assert call(app, "POST", "/api/v1/missions/1/start", headers=AUTH).status_code == 200
    return app, service


# ------------------------------------------------------------------------------ body size
def test_a_body_over_the_limit_is_413_and_reaches_no_route() -> None:
    app, service = _flying()
    body = json.dumps({"scenario_name": "paper", "x": "a" * (2 << 20)})
    r = call(app, "POST", "/api/v1/missions", content=body, headers=JSON)
    assert r.status_code == 413 and "1048576" in r.json()["detail"]
    assert len(service.missions) == 1


def test_a_body_without_a_length_is_cut_at_the_limit() -> None:
    app, service = _flying()

    async def chunks() -> AsyncIterator[bytes]:
        yield b'{"scenario_name": "paper", "x": "'
        for _ in range(40):
            yield b"a" * 65536
        yield b'"}'

    async def go() -> httpx.Response:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://test") as c:
            return await c.post("/api/v1/missions", content=chunks(), headers=JSON)

    r = asyncio.run(go())
    assert r.status_code == 413
    assert len(service.missions) == 1


def test_the_limit_reads_nothing_when_the_length_says_too_much() -> None:
    pulled = []

    async def receive() -> dict[str, Any]:
        pulled.append(1)
        return {"type": "http.request", "body": b"x" * 1024, "more_body": True}

    sent: list[dict[str, Any]] = []

    async def send(message: dict[str, Any]) -> None:
        sent.append(message)

    async def never(*_args: Any) -> None:
        raise AssertionError("the app must not be called")

    limit = BodyLimit(never, max_bytes=4096)
    scope = {"type": "http", "method": "POST", "headers": [(b"content-length", b"43000000")]}
    asyncio.run(limit(scope, receive, send))
    assert pulled == [] and sent[0]["status"] == 413 and limit.refused.count == 1


def test_without_the_token_a_large_body_is_401_not_413() -> None:
    app, _service, _launcher = make_app()
    r = call(app, "POST", "/api/v1/missions", content=b"[" + b"1," * (1 << 20) + b"1]",
             headers={"content-type": "application/json"})
    assert r.status_code == 401


def test_refusals_are_counted_in_metrics() -> None:
    app, _ = _flying()
    call(app, "POST", "/api/v1/obstacles", content=b"x" * (2 << 20), headers=JSON)
    text = call(app, "GET", "/metrics", headers=AUTH).text
    assert 'swarmtrack_http_refused_total{limit="body_bytes"} 1.0' in text
    assert 'swarmtrack_http_requests_total{method="POST",status="413"} 1.0' in text


# ------------------------------------------------------------------------------ streams
def test_streams_past_the_cap_get_503_with_retry_after() -> None:
    app, _ = _flying()
    slots: StreamSlots = app.state.streams
    slots.open = slots.capacity  # as if that many dashboards were watching
    r = call(app, "GET", "/api/v1/stream?max_events=1", headers=AUTH)
    assert r.status_code == 503 and r.headers["retry-after"] == "5"
    slots.release()
    r = call(app, "GET", "/api/v1/stream?max_events=1", headers=AUTH)
    assert r.status_code == 200 and r.text.startswith("event: state")
    assert slots.open == slots.capacity - 1  # the finished stream gave its slot back
    assert 'swarmtrack_http_refused_total{limit="streams"} 1.0' in \
        call(app, "GET", "/metrics", headers=AUTH).text


def test_stream_slots_count() -> None:
    slots = StreamSlots(2)
    assert slots.acquire() and slots.acquire() and not slots.acquire()
    slots.release()
    assert slots.acquire() and slots.refused == 1 and slots.open == 2


# ------------------------------------------------------------------------------ values
@pytest.mark.parametrize("method, path, body, field", [
    ("POST", "/api/v1/obstacles", '{"center_xy_m": [NaN, 0], "height_m": 10, "radius_m": 5}',
     ["body", "center_xy_m", 0]),
    ("POST", "/api/v1/obstacles", '{"center_xy_m": [0, 0], "height_m": Infinity, '
     '"radius_m": 5}', ["body", "height_m"]),
    ("PATCH", "/api/v1/formation", '{"range_max_m": 1e999}', ["body", "range_max_m"]),
    ("PATCH", "/api/v1/formation", '{"alpha_rad": -Infinity}', ["body", "alpha_rad"]),
    ("POST", "/api/v1/missions", '{"scenario_name": "paper", "duration_s": NaN}',
     ["body", "duration_s"]),
])
def test_non_finite_numbers_are_422_naming_the_field(method: str, path: str, body: str,
                                                      field: list[Any]) -> None:
    app, _ = _flying()
    r = call(app, method, path, content=body, headers=JSON)
    assert r.status_code == 422, r.text
    assert [e["loc"] for e in r.json()["detail"]] == [field]


@pytest.mark.parametrize("method, path, body, field", [
    ("PATCH", "/api/v1/formation", {"range_max_m": 1e308}, "range_max_m"),
    ("PATCH", "/api/v1/formation", {"mode": "fixed", "alpha_rad": 1e308}, "alpha_rad"),
    ("PATCH", "/api/v1/formation", {"case": True}, "case"),
    ("POST", "/api/v1/missions", {"scenario_name": "paper", "duration_s": 1e308}, "duration_s"),
    ("POST", "/api/v1/missions", {"scenario": {"uavs": [{"initial_position_m": [0, 0, 300]}],
                                               "scenario": {"dt_s": 1e-9}}}, "dt_s"),
    ("POST", "/api/v1/missions", {"scenario": {"uavs": [{"initial_position_m": [0, 0, 300]}],
                                               "scenario": {"seed": 2**200}}}, "seed"),
    ("POST", "/api/v1/missions", {"scenario": {"uavs": [{"initial_position_m": [0, 0, 300]}],
                                               "scenario": {"seed": True}}}, "seed"),
    ("POST", "/api/v1/missions", {"scenario": {"uavs": [{"initial_position_m": [0, 0, 300]}],
                                               "scenario": {"duration_s": 1e308}}},
     "duration_s"),
    ("POST", "/api/v1/missions", {"scenario": {"uavs": [{"initial_position_m": [0, 0, 300]}],
                                               "scenario": {"name": "../../etc"}}}, "name"),
])
def test_absurd_values_are_refused(method: str, path: str, body: dict[str, Any],
                                   field: str) -> None:
    app, _ = _flying()
    r = call(app, method, path, json=body, headers=AUTH)
    assert r.status_code == 422, r.text
    assert field in json.dumps(r.json()["detail"])


def test_a_422_does_not_echo_its_input() -> None:
    app, _ = _flying()
    r = call(app, "POST", "/api/v1/missions", json=[1] * 100_000, headers=AUTH)
    assert r.status_code == 422 and len(r.content) < 500
    r = call(app, "POST", "/api/v1/obstacles", headers=AUTH,
             json={"center_xy_m": ["x" * 500_000, 0], "height_m": 1, "radius_m": 1})
    assert r.status_code == 422 and len(r.content) < 500


def test_validation_details_are_bounded() -> None:
    errors = [{"loc": ("body", "x" * 1000, i), "msg": "m" * 10_000, "type": "t",
               "input": math.nan} for i in range(100)]
    out = validation_details(errors)
    assert len(out) == 21 and out[-1]["type"] == "too_many_errors"
    assert len(json.dumps(out, allow_nan=False)) < 8000


def test_unknown_methods_share_one_metric_label() -> None:
    app, _service, _launcher = make_app()
    for i in range(50):
        call(app, f"M{i}", "/health")
    lines = [line for line in call(app, "GET", "/metrics", headers=AUTH).text.splitlines()
             if line.startswith("swarmtrack_http_requests_total")]
    assert 'swarmtrack_http_requests_total{method="other",status="405"} 50.0' in lines
    assert len(lines) <= 3


# ------------------------------------------------------------------------------ property
HOSTILE = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 2**64, 2**200, -1, 0,
                     True, False, None, "", "x" * 300, "../x", [], {}, [1e308] * 3]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(),
    st.text(max_size=20),
)
FIELDS = {
    ("POST", "/api/v1/obstacles"): {"center_xy_m": [1.0, 2.0], "height_m": 10.0,
                                    "radius_m": 5.0},
    ("PATCH", "/api/v1/formation"): {"mode": "fixed", "alpha_rad": 0.5, "range_m": 100.0,
                                     "range_max_m": 100.0, "case": 1},
    ("POST", "/api/v1/missions"): {"scenario_name": "paper", "duration_s": 10.0},
}


@settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
@given(route=st.sampled_from(sorted(FIELDS)), data=st.data())
def test_hostile_values_in_any_field_never_give_a_5xx(route: tuple[str, str],
                                                      data: st.DataObject) -> None:
    app, _ = _flying()
    body = dict(FIELDS[route])
    field = data.draw(st.sampled_from(sorted(body)))
    body[field] = data.draw(HOSTILE)
    r = call(app, route[0], route[1], content=json.dumps(body, allow_nan=True), headers=JSON)
    assert r.status_code < 500, (route, body, r.text[:300])
    if r.status_code == 422:
        assert len(r.content) < 2000


def test_docs_load_offline() -> None:
    """Issue 18: /docs was a blank page offline (Swagger UI from a CDN), /redoc a 404. Both
    pages reference only this server; their assets come from the installed package."""
    import re

    app, _service, _launcher = make_app()
    for path, asset in (("/docs", "swagger-ui-bundle.js"), ("/redoc", "redoc.standalone.js")):
        page = call(app, "GET", path)
        assert page.status_code == 200 and "/openapi.json" in page.text
        assert f"/docs-assets/{asset}" in page.text
        assert not re.search(r"(src|href|url)[=:] *[\"'`]?https?://", page.text), page.text
        script = call(app, "GET", f"/docs-assets/{asset}")
        assert script.status_code == 200 and len(script.content) > 100_000
        assert b"cdn.redoc.ly" not in script.content
    assert call(app, "GET", "/docs-assets/swagger-ui.css").status_code == 200
    assert call(app, "GET", "/openapi.json").json()["paths"]
