"""What an operator may change while a mission flies, as data, and how the station applies it.

An observer (the API, in another thread or process) never calls into the station: it sends
one of the commands below, which is plain, picklable data, and the station runs
:func:`apply` on its own loop between two control steps (``GroundStation.post``). Each change
is a mission event (the store's ``events`` table), so the record says who changed what, when.

===================  ====================================================================
command              effect at the next step
===================  ====================================================================
``SetFormation``     the formation configuration (a new mode forgets the last goal;
                     ``fixed`` is flown as asked, its violations reported)
``SetObstacles``     the obstacles the formation avoids (the whole list)
``SetCue``           where to look for the target until a track is confirmed (a sweep in
                     progress starts again about it)
``CommandVehicle``   ``hold`` / ``leave`` (out of the formation, AUTO.LOITER), ``rtl``
                     (out, AUTO.RTL), ``rejoin`` (back in)
``Pause``            every vehicle holds; fusion, track and mission clock carry on
``Resume``           back to tracking (setpoints first, then OFFBOARD again)
``Stop``             abort: every vehicle to the end goal, the run returns
===================  ====================================================================
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from gcs.lifecycle import Goal
from planner.config import FormationConfig, ObstacleConfig

if TYPE_CHECKING:
    from gcs.station import GroundStation

VehicleAction = Literal["hold", "leave", "rtl", "rejoin"]


@dataclass(frozen=True)
class SetFormation:
    config: FormationConfig


@dataclass(frozen=True)
class SetObstacles:
    obstacles: tuple[tuple[int, ObstacleConfig], ...]  # (API id, obstacle)


@dataclass(frozen=True)
class SetCue:
    xy_m: tuple[float, float]
    sigma_m: float


@dataclass(frozen=True)
class CommandVehicle:
    system_id: int
    action: VehicleAction


@dataclass(frozen=True)
class Pause:
    pass


@dataclass(frozen=True)
class Resume:
    pass


@dataclass(frozen=True)
class Stop:
    pass


OperatorCommand = SetFormation | SetObstacles | SetCue | CommandVehicle | Pause | Resume | Stop


def apply(station: GroundStation, command: OperatorCommand) -> None:
    """Apply ``command`` (on the station's loop: between steps, never during one)."""
    if isinstance(command, SetFormation):
        set_formation(station, command.config)
    elif isinstance(command, SetObstacles):
        station.pipeline.set_obstacles([o for _, o in command.obstacles])
        station.note("obstacles_changed", {"obstacles": [
            {"id": k, **o.model_dump(mode="json")} for k, o in command.obstacles]})
    elif isinstance(command, SetCue):
        station.pipeline.set_cue(np.array(command.xy_m, dtype=float), command.sigma_m)
        station.note("cue_changed", {"xy_m": list(command.xy_m), "sigma_m": command.sigma_m})
    elif isinstance(command, CommandVehicle):
        command_vehicle(station, command.system_id - 1, command.action)
    elif isinstance(command, Pause):
        pause(station)
    elif isinstance(command, Resume):
        resume(station)
    elif isinstance(command, Stop):
        station.stop()
    else:  # pragma: no cover - the union above is closed
        raise TypeError(f"not an operator command: {command!r}")


def set_formation(station: GroundStation, cfg: FormationConfig) -> None:
    pipeline = station.pipeline
    opt = pipeline.formation
    if cfg.mode != opt.cfg.mode:
        opt.reset()  # the last optimised goal means nothing for the new mode
    if cfg.mode == "fixed":
        # the pipeline keeps its last feasible formation when a solve is infeasible; a fixed
        # configuration asked for is flown as asked (its violations are reported)
        pipeline.last_formation = None
    opt.cfg = cfg
    station.note("formation_changed", {"config": cfg.model_dump(mode="json")})


def command_vehicle(station: GroundStation, index: int, action: str) -> None:
    """One vehicle's command (``index`` = system id − 1)."""
    lc = station.lifecycles[index]
    if action == "rejoin":
        if station.released.pop(index, None) is not None:
            lc.set_goal(Goal.HOLD if station.paused else Goal.TRACK)
            station.note("vehicle_rejoined", {"system_id": index + 1})
        return
    goal = {"hold": Goal.HOLD, "leave": Goal.HOLD, "rtl": Goal.RTL}[action]
    station.released[index] = goal
    lc.set_goal(goal)
    lc.reset_stream()
    if index in station.members:
        station.members = [i for i in station.members if i != index]
        station.leave(index, station.fusion.now_s, {"operator": action})
    station.note("vehicle_released", {"system_id": index + 1, "action": action,
                                       "goal": goal.value})


def pause(station: GroundStation) -> None:
    if station.paused:
        return
    station.paused = True
    for i, lc in station.lifecycles.items():
        lc.set_goal(Goal.RTL if station.released.get(i) == Goal.RTL else Goal.HOLD)
        lc.reset_stream()


def resume(station: GroundStation) -> None:
    if not station.paused:
        return
    station.paused = False
    for i, lc in station.lifecycles.items():
        lc.set_goal(station.released.get(i, Goal.TRACK))


__all__ = ["CommandVehicle", "ObstacleConfig", "OperatorCommand", "Pause", "Resume",
           "SetCue", "SetFormation", "SetObstacles", "Stop", "apply"]
