"""Missions and the station behind the API: a state machine per mission, one flight at a time.

The routes only talk to :class:`MissionService`, and through it to a :class:`StationPort` (the
live view and controls of the station flying the current mission) started by a
:class:`Launcher`. :mod:`api.live` implements both over a real :class:`gcs.station.GroundStation`;
unit tests use an in-memory implementation of the same Protocols.

Mission states and actions (anything else is ``409 Conflict``, nothing changes)::

    created --start--> running --pause--> paused --resume--> running
    created | running | paused --abort--> aborted
    running | paused --(duration reached)--> done      (station error: failed)

One mission flies at a time: ``start`` is refused while another mission is running or paused,
or while the previous flight is still handing its vehicles over (``409``). Created missions
wait in ``created`` until started. A mission's scenario must have as many UAVs as the station
has vehicle links (``422`` otherwise). ``abort`` ends the mission at once (state ``aborted``);
the station then switches the vehicles to hold and its final metrics appear on the mission.
Pausing holds the vehicles (AUTO.LOITER) while the mission clock, and its duration, go on.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from api.schemas import (
    CuePublic,
    FormationPublic,
    MissionCreate,
    MissionPublic,
    MissionState,
    ObstaclePublic,
    TargetPublic,
    TrackPage,
    VehiclePublic,
)
from planner.config import (
    SCENARIO_DIR,
    FormationConfig,
    ObstacleConfig,
    Scenario,
    ScenarioError,
    load_scenario,
    parse_scenario,
)

log = logging.getLogger(__name__)

ACTIONS: dict[str, dict[MissionState, MissionState]] = {
    "start": {MissionState.CREATED: MissionState.RUNNING},
    "pause": {MissionState.RUNNING: MissionState.PAUSED},
    "resume": {MissionState.PAUSED: MissionState.RUNNING},
    "abort": {MissionState.CREATED: MissionState.ABORTED, MissionState.RUNNING:
              MissionState.ABORTED, MissionState.PAUSED: MissionState.ABORTED},
}
ACTIVE = (MissionState.RUNNING, MissionState.PAUSED)
ENDED = (MissionState.DONE, MissionState.ABORTED, MissionState.FAILED)


class ApiError(Exception):
    """An HTTP error with its status and detail (a string, or FastAPI's list of
    ``{loc, msg, type}`` for 422)."""

    def __init__(self, status: int, detail: str | list[dict[str, Any]],
                 headers: dict[str, str] | None = None) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail
        self.headers = headers or {}


def field_error(loc: list[str | int], msg: str, kind: str = "value_error") -> ApiError:
    return ApiError(422, [{"loc": loc, "msg": msg, "type": kind}])


class StationPort(Protocol):
    """The live view and controls of the station flying a mission (see :mod:`api.live`)."""

    scenario: Scenario

    def vehicles(self) -> list[VehiclePublic]: ...
    def target(self) -> TargetPublic: ...
    def track(self, offset: int, limit: int) -> TrackPage: ...
    def formation(self) -> FormationPublic: ...
    def formation_config(self) -> FormationConfig: ...
    def set_formation_config(self, cfg: FormationConfig) -> None: ...
    def obstacles(self) -> list[ObstaclePublic]: ...
    def add_obstacle(self, obstacle: ObstacleConfig) -> ObstaclePublic: ...
    def remove_obstacle(self, obstacle_id: int) -> bool: ...
    def pause(self) -> None: ...
    def resume(self) -> None: ...
    def stop(self) -> None: ...
    def command_vehicle(self, system_id: int, action: str) -> None: ...
    def cue(self) -> CuePublic: ...
    def set_cue(self, xy_m: tuple[float, float], sigma_m: float) -> CuePublic: ...
    def mission_time_s(self) -> float | None: ...
    def metrics(self) -> dict[str, Any]: ...
    def counters(self) -> dict[str, float]: ...


class Launcher(Protocol):
    """Starts flights. ``launch`` returns at once; the flight calls ``on_end(summary)`` once
    when it is over (``summary["error"]`` set if it failed)."""

    vehicle_count: int

    def busy(self) -> bool: ...
    def launch(self, mission: Mission,
               on_end: Callable[[dict[str, Any]], None]) -> StationPort: ...


def _now() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="milliseconds")


@dataclass
class Mission:
    id: int
    name: str
    source: str
    scenario: Scenario
    scenario_path: Path | None
    raw: dict[str, Any] | None
    duration_s: float
    state: MissionState = MissionState.CREATED
    created_at: str = field(default_factory=_now)
    started_at: str | None = None
    ended_at: str | None = None
    end_reason: str | None = None
    outcome: str | None = None
    metrics: dict[str, Any] = field(default_factory=dict)
    flight: StationPort | None = None
    finished: asyncio.Event = field(default_factory=asyncio.Event)

    def public(self) -> MissionPublic:
        t = None if self.flight is None else self.flight.mission_time_s()
        return MissionPublic(
            id=self.id, name=self.name, source=self.source, state=self.state,
            created_at=self.created_at, started_at=self.started_at, ended_at=self.ended_at,
            mission_time_s=t, duration_s=self.duration_s, end_reason=self.end_reason,
            outcome=self.outcome,
            actions=[a for a, moves in ACTIONS.items() if self.state in moves])


def shipped_scenarios() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


class MissionService:
    """Every mission of this station process, and the flight of the current (or last) one."""

    def __init__(self, launcher: Launcher | None, max_missions: int = 200) -> None:
        self.launcher = launcher
        self.max_missions = max_missions
        self.missions: dict[int, Mission] = {}
        self._next_id = 1

    # -- queries ----------------------------------------------------------------------------
    def get(self, mission_id: int) -> Mission:
        m = self.missions.get(mission_id)
        if m is None:
            raise ApiError(404, f"no mission {mission_id}")
        return m

    @property
    def active(self) -> Mission | None:
        for m in self.missions.values():
            if m.state in ACTIVE:
                return m
        return None

    @property
    def flight(self) -> StationPort | None:
        """The flight of the active mission, else of the last one flown (its final state)."""
        flown = [m for m in self.missions.values() if m.flight is not None]
        active = self.active
        if active is not None and active.flight is not None:
            return active.flight
        return flown[-1].flight if flown else None

    def require_flight(self) -> StationPort:
        active = self.active
        if active is None or active.flight is None:
            raise ApiError(409, "no mission is flying (start one first)")
        return active.flight

    # -- create -----------------------------------------------------------------------------
    def create(self, body: MissionCreate) -> Mission:
        if len(self.missions) >= self.max_missions:
            raise ApiError(409, f"this station holds at most {self.max_missions} missions")
        path: Path | None = None
        if body.scenario_name is not None:
            known = shipped_scenarios()
            if body.scenario_name not in known:
                raise field_error(["body", "scenario_name"], f"no shipped scenario "
                                  f"{body.scenario_name!r} (known: {', '.join(known)})")
            path = SCENARIO_DIR / f"{body.scenario_name}.toml"
            try:
                scenario = load_scenario(path)
            except ScenarioError as err:  # a broken shipped file: still the client's choice
                raise field_error(["body", "scenario_name"], str(err)) from err
            source = f"shipped:{body.scenario_name}"
        else:
            assert body.scenario is not None
            try:
                scenario = parse_scenario(body.scenario, "<request body>")
            except ScenarioError as err:
                raise ApiError(422, _scenario_errors(err)) from err
            source = "inline"
        return self.add(scenario, source, path, body.scenario, body.duration_s)

    def add(self, scenario: Scenario, source: str, path: Path | None,
            raw: dict[str, Any] | None = None, duration_s: float | None = None) -> Mission:
        """Register a mission in ``created`` (the station's command-line mission uses this)."""
        if self.launcher is not None and len(scenario.uavs) != self.launcher.vehicle_count:
            raise field_error(["body", "scenario", "uavs"],
                              f"the station flies {self.launcher.vehicle_count} vehicles, the "
                              f"scenario has {len(scenario.uavs)} UAVs")
        m = Mission(self._next_id, scenario.scenario.name, source, scenario, path, raw,
                    duration_s if duration_s is not None else scenario.scenario.duration_s)
        self.missions[m.id] = m
        self._next_id += 1
        return m

    # -- actions ----------------------------------------------------------------------------
    def act(self, mission_id: int, action: str) -> Mission:
        m = self.get(mission_id)
        moves = ACTIONS[action]
        if m.state not in moves:
            raise ApiError(409, f"cannot {action} mission {m.id}: it is {m.state.value}")
        new = moves[m.state]
        if action == "start":
            self._start(m)
            m.state = new
        elif action == "pause":
            assert m.flight is not None
            m.flight.pause()
            m.state = new
        elif action == "resume":
            assert m.flight is not None
            m.flight.resume()
            m.state = new
        elif action == "abort":
            m.state, m.end_reason, m.ended_at = new, "aborted", _now()
            if m.flight is not None:
                m.flight.stop()  # its final metrics arrive through on_end
            else:
                m.outcome = "aborted"
                m.finished.set()
        return m

    def _start(self, m: Mission) -> None:
        active = self.active
        if active is not None:
            raise ApiError(409, f"mission {active.id} is {active.state.value}; one mission "
                           "flies at a time")
        if self.launcher is None:
            raise ApiError(409, "this API has no station attached")
        if self.launcher.busy():
            raise ApiError(409, "the previous flight is still ending; try again shortly")

        def on_end(summary: dict[str, Any]) -> None:
            self._ended(m, summary)

        m.flight = self.launcher.launch(m, on_end)
        m.started_at = _now()

    def _ended(self, m: Mission, summary: dict[str, Any]) -> None:
        m.metrics = dict(summary)
        if m.state in ACTIVE:
            if summary.get("error"):
                m.state, m.end_reason = MissionState.FAILED, "error"
            elif summary.get("end_reason") == "duration":
                m.state, m.end_reason = MissionState.DONE, "duration"
            else:
                m.state, m.end_reason = MissionState.ABORTED, str(
                    summary.get("end_reason") or "aborted")
            m.ended_at = _now()
        m.outcome = "failed" if summary.get("error") else str(
            summary.get("outcome") or ("aborted" if m.state is MissionState.ABORTED else
                                       "completed"))
        m.finished.set()

    def metrics(self, mission_id: int) -> dict[str, Any]:
        m = self.get(mission_id)
        if m.state in ACTIVE and m.flight is not None:
            return m.flight.metrics()
        return dict(m.metrics)


def _scenario_errors(err: ScenarioError) -> list[dict[str, Any]]:
    from pydantic import ValidationError

    cause = err.__cause__
    if isinstance(cause, ValidationError):
        return [{"loc": ["body", "scenario", *e["loc"]], "msg": e["msg"], "type": e["type"]}
                for e in cause.errors()]
    return [{"loc": ["body", "scenario"], "msg": str(err), "type": "value_error"}]
