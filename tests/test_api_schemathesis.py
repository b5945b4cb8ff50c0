"""Schemathesis (4.x) against the served OpenAPI, over the in-memory station: every operation
with the token (no 5xx, responses match the schema, documented status codes) and without it
(401 on every /api/v1 route). Bounded: a few examples per operation."""

from __future__ import annotations

from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.specs.openapi.checks import negative_data_rejection, positive_data_acceptance

from planner.config import SCENARIO_DIR, load_scenario
from tests.support.api_memory import TOKEN, make_app

app, service, launcher = make_app()
# one flying mission so that the live resources answer with data
service.act(service.add(load_scenario(SCENARIO_DIR / "paper.toml"), "shipped:paper", None).id,
            "start")
launcher.stations[0].advance(0.1)

schema = schemathesis.openapi.from_asgi("/openapi.json", app)
# the stream is infinite unless max_events is given; it is tested in test_api_unit.py
schema = schema.exclude(path="/api/v1/stream")

BOUNDED = settings(max_examples=8, deadline=None,
                   suppress_health_check=list(HealthCheck))


# Cross-field rules that JSON Schema cannot say (exactly one of scenario_name / scenario, a
# shipped name, an inline scenario's validators, range_min_m <= range_max_m after the merge)
# give 422 for some schema-valid bodies of these two operations; everything else must accept
# every schema-valid request.
SEMANTIC_422 = {("POST", "/api/v1/missions"), ("PATCH", "/api/v1/formation")}


@schema.parametrize()
@BOUNDED
def test_with_token(case: Any) -> None:
    excluded = [positive_data_acceptance] if (case.method, case.path) in SEMANTIC_422 else []
    if case.path == "/api/v1/target/track":
        # FastAPI ignores unknown query parameters (OpenAPI does not forbid them); schemathesis
        # counts a request with an unknown one as schema-violating
        excluded.append(negative_data_rejection)
    case.call_and_validate(headers={"Authorization": f"Bearer {TOKEN}"},
                           excluded_checks=excluded)


@schema.include(path_regex=r"^/api/v1/").parametrize()
@settings(max_examples=3, deadline=None, suppress_health_check=list(HealthCheck))
def test_without_token_is_401(case: Any) -> None:
    # undocumented methods too (schemathesis also sends e.g. TRACE): auth comes before routing,
    # so a caller without the token cannot even learn which methods a path has
    response = case.call(headers={"Authorization": "Bearer not-the-token"})
    assert response.status_code == 401, (case.method, case.path, response.text)
    response = case.call()
    assert response.status_code == 401, (case.method, case.path, response.text)


def test_schema_declares_bearer_security() -> None:
    spec = app.openapi()
    assert spec["components"]["securitySchemes"]["HTTPBearer"]["scheme"] == "bearer"
    for path, ops in spec["paths"].items():
        for op in ops.values():
            if path.startswith("/api/v1"):
                assert op["security"] == [{"HTTPBearer": []}], path
                assert "401" in op["responses"], path


pytestmark = [pytest.mark.unit,
              pytest.mark.filterwarnings("ignore::DeprecationWarning:schemathesis.*")]
