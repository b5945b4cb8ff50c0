"""``/health`` (open) and ``/metrics`` (Prometheus text exposition format 0.0.4, bearer)."""

from __future__ import annotations

import math
from collections.abc import Sequence

from fastapi import APIRouter, Depends, Request
from fastapi.responses import PlainTextResponse

from api.deps import ServiceDep, require_token
from api.limits import limit_figures
from api.schemas import ErrorPublic, HealthPublic, MissionState
from api.service import MissionService

router = APIRouter(tags=["system"])


async def health(service: ServiceDep) -> HealthPublic:
    missions = list(service.missions.values())
    active = service.active or (missions[-1] if missions else None)
    degraded = False
    if service.active is not None and service.active.state is MissionState.RUNNING:
        flight = service.active.flight
        target = None if flight is None else flight.target()
        degraded = target is None or target.phase != "track"
    return HealthPublic(status="degraded" if degraded else "ok",
                        mission_state=None if active is None else active.state)


# on the app itself (api.app), so that it is listed in ``app.routes``
health_route = {"path": "/health", "endpoint": health, "methods": ["GET"],
                "response_model": HealthPublic, "tags": ["system"]}


def _line(name: str, value: float, labels: dict[str, str] | None = None) -> str:
    text = "NaN" if math.isnan(value) else ("+Inf" if value == math.inf else repr(float(value)))
    if labels:
        inner = ",".join(f'{k}="{v}"' for k, v in labels.items())
        return f"{name}{{{inner}}} {text}"
    return f"{name} {text}"


def exposition(service: MissionService, requests: dict[tuple[str, int], int],
               limits: dict[str, float] | None = None) -> str:
    """The Prometheus text of the station's figures; ``limits``: the API's refusals
    (:mod:`api.limits`) and open streams."""
    out: list[str] = []

    def metric(name: str, kind: str, help_text: str,
               samples: Sequence[tuple[dict[str, str] | None, float]]) -> None:
        out.append(f"# HELP {name} {help_text}")
        out.append(f"# TYPE {name} {kind}")
        out.extend(_line(name, v, labels) for labels, v in samples)

    counts = {s: 0 for s in MissionState}
    for m in service.missions.values():
        counts[m.state] += 1
    metric("swarmtrack_missions", "gauge", "Missions by state.",
           [({"state": s.value}, float(n)) for s, n in counts.items()])
    flight = service.flight
    if flight is not None:
        c = flight.counters()
        metric("swarmtrack_control_steps_total", "counter", "Control steps run.",
               [(None, c["control_steps"])])
        metric("swarmtrack_radar_used_total", "counter", "Radar measurements fused.",
               [(None, c["radar_used"])])
        metric("swarmtrack_radar_gated_total", "counter", "Radar measurements gated out.",
               [(None, c["radar_gated"])])
        metric("swarmtrack_command_refusals_total", "counter", "Vehicle commands refused.",
               [(None, c["command_refusals"])])
        metric("swarmtrack_formation_members", "gauge", "UAVs in the formation.",
               [(None, c["formation_members"])])
        metric("swarmtrack_target_lost", "gauge", "1 while the target is lost.",
               [(None, c["target_lost"])])
        metric("swarmtrack_radar_to_setpoint_latency_seconds", "gauge",
               "Median wall time from a radar message to the setpoints (last 200).",
               [(None, c["latency_median_s"])])
        t = flight.mission_time_s()
        metric("swarmtrack_mission_time_seconds", "gauge", "Mission clock.",
               [(None, math.nan if t is None else t)])
        vehicles = flight.vehicles()
        hb, loss, rtt = [], [], []
        rejected: list[tuple[dict[str, str] | None, float]] = []
        for v in vehicles:
            lab = {"system_id": str(v.system_id)}
            if v.link is not None:
                rejected.extend(({**lab, "reason": reason}, float(n))
                                for reason, n in sorted(v.link.rejected_by_reason.items()))
                hb.append((lab, math.nan if v.link.heartbeat_age_s is None
                           else v.link.heartbeat_age_s))
                loss.append((lab, v.link.loss_fraction))
                rtt.append((lab, math.nan if v.link.rtt_smoothed_s is None
                            else v.link.rtt_smoothed_s))
        metric("swarmtrack_vehicle_heartbeat_age_seconds", "gauge",
               "Seconds since the vehicle's last HEARTBEAT.", hb)
        metric("swarmtrack_vehicle_link_loss_ratio", "gauge", "Packet loss fraction.", loss)
        metric("swarmtrack_vehicle_rtt_seconds", "gauge", "Smoothed TIMESYNC round trip.", rtt)
        metric("swarmtrack_link_rejected_frames_total", "counter",
               "Frames refused on a vehicle's link, by reason.", rejected)
        target = flight.target()
        if target.covariance is not None:
            cov = target.covariance
            var = (cov[0][0] or 0.0) + (cov[1][1] or 0.0)
            metric("swarmtrack_target_position_variance_m2", "gauge",
                   "Trace of the target position covariance.", [(None, var)])
    metric("swarmtrack_http_requests_total", "counter", "HTTP requests by method and status.",
           [({"method": k[0], "status": str(k[1])}, float(n)) for k, n in sorted(requests.items())])
    if limits is not None:
        metric("swarmtrack_http_refused_total", "counter",
               "Requests refused by a limit (body too large, too many streams).",
               [({"limit": "body_bytes"}, limits["bodies_refused"]),
                ({"limit": "streams"}, limits["streams_refused"])])
        metric("swarmtrack_http_streams_open", "gauge", "Live streams open.",
               [(None, limits["streams_open"])])
    return "\n".join(out) + "\n"


@router.get("/metrics", response_class=PlainTextResponse,
            dependencies=[Depends(require_token)],
            responses={200: {"content": {"text/plain": {}}}, 401: {
                "description": "no or wrong token",
                "content": {"application/json": {"schema": ErrorPublic.model_json_schema()}}}})
async def metrics(service: ServiceDep, request: Request) -> PlainTextResponse:
    return PlainTextResponse(exposition(service, request.app.state.requests,
                                        limit_figures(request.app)),
                             media_type="text/plain; version=0.0.4; charset=utf-8")
