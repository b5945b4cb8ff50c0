"""Command-line handlers of the planning side: ``configure``, ``simulate`` and ``bench``."""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from planner.config import resolve_scenario_path
from swarmtrack import output
from swarmtrack.arguments import add_set_arg, scenario_from


def _scenario_arg(p: argparse.ArgumentParser, optional: bool = False) -> None:
    if optional:
        p.add_argument("scenario", nargs="?", default="paper",
                       help="scenario file or shipped name (default: paper)")
    else:
        p.add_argument("scenario", help="scenario file or shipped name (e.g. paper)")


def _load_with(args: argparse.Namespace, command: str) -> Any:
    loaded = scenario_from(command, args.scenario, args.set)
    return None if loaded is None else loaded[1]


def add_configure_args(p: argparse.ArgumentParser) -> None:
    _scenario_arg(p)
    add_set_arg(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")


def configure(args: argparse.Namespace) -> int:
    from planner.formation import FormationOptimizer

    s = _load_with(args, "configure")
    if s is None:
        return 2
    t = s.target
    mean = np.array([t.initial_xy_m[0], t.initial_xy_m[1], t.initial_heading_rad,
                     t.initial_speed_mps, 0.0])
    alt = np.array([u.initial_position_m[2] for u in s.uavs])
    opt = FormationOptimizer(s.formation, s.radar, s.control.horizon, s.control.dt_s,
                             obstacles=list(s.obstacles))
    first = opt.solve(mean, alt)
    out = (first if not first.feasible or s.formation.mode == "fixed"
           else opt.goal_result(mean, alt)).as_dict()
    if args.json:
        output.json_line(out)
    else:
        output.table(out, width=14)
    return 0 if out["feasible"] else 1


def add_bench_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("what", choices=["estimation", "control", "sim", "e2e", "scaling",
                                          "api-load", "faults"])
    p.add_argument("--json", action="store_true")
    p.add_argument("--repeats", type=int, default=2000, help="timed repetitions")
    p.add_argument("--repeat-unloaded", action="store_true",
                   help="api-load: a third run, unloaded, to show what two runs without "
                   "load differ by")
    p.add_argument("--load-priority", choices=["idle", "nice", "normal"], default="idle",
                   help="api-load: the load generator's scheduling priority (normal: it "
                   "competes with the station for the CPU)")
    p.add_argument("--station-cpus", default="auto",
                   help="api-load: the CPUs the mission's station flies on alone "
                   "(SWARMTRACK_API_STATION_CPUS; the API, emulators and load on the others); "
                   "auto: CPU 0 of two or more, none: shared")


def bench(args: argparse.Namespace) -> int:
    from swarmtrack import bench as benches

    name = args.what.replace("-", "_")
    fn = getattr(benches, f"bench_{name}", None)
    if fn is None:
        import importlib

        mod = {"sim": "swarmtrack.bench_sim", "e2e": "swarmtrack.bench_e2e",
               "scaling": "swarmtrack.bench_scaling",
               "api_load": "swarmtrack.bench_api_load",
               "faults": "swarmtrack.bench_faults"}[name]
        try:
            fn = getattr(importlib.import_module(mod), f"bench_{name}")
        except (ImportError, AttributeError) as err:
            output.error("bench", f"{args.what} is not available: {err}")
            return 2
    if args.what in ("estimation", "control"):
        result = fn(repeats=args.repeats)
    elif args.what == "api-load":
        result = fn(load_priority=args.load_priority,
                    repeat_unloaded=args.repeat_unloaded, station_cpus=args.station_cpus)
    else:
        result = fn()
    if args.json:
        output.json_line(result)
    elif "rows" in result:  # one row per case (bench scaling)
        output.text(output.columns(result.pop("rows")))
        output.table(result)
    else:
        output.table(result)
    return 0


def add_simulate_args(p: argparse.ArgumentParser) -> None:
    _scenario_arg(p)
    p.add_argument("--controller", choices=["cilqg", "ipopt"], default=None,
                   help="tracking controller (default: the scenario's, cilqg)")
    p.add_argument("--duration", type=float, default=None, help="seconds of sim time")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--output", default=None,
                   help="write the time series here (.npz; default: none, or into --mission-dir)")
    p.add_argument("--mission-dir", default=None,
                   help="also write a mission directory (timeseries, metrics, scenario) for report")
    add_set_arg(p)
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON line")


def simulate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from gcs.outcome import exit_code
    from gcs.records.recording import save_recording
    from swarmtrack.offline import simulate as run

    s = _load_with(args, "simulate")
    if s is None:
        return 2
    duration = s.scenario.duration_s if args.duration is None else args.duration
    if not duration >= s.control.dt_s:
        output.error("simulate", f"--duration {args.duration}: must be at least one control "
                     f"step ({s.control.dt_s} s)")
        return 2
    bar = None
    progress = None
    if not args.json and output.interactive():
        bar = output.progress_bar(round(duration, 1), "sim s")
        last = {"t": 0.0}

        def progress(t: float) -> None:
            assert bar is not None
            bar.update(round(t - last["t"], 3))
            last["t"] = t

    metrics, rec = run(s, args.controller, duration, args.seed, progress)
    if bar is not None:
        bar.close()
    if args.output is not None:  # never a file the user did not ask for
        save_recording(rec, Path(args.output))
        metrics["recording"] = str(args.output)
    if args.mission_dir:
        from gcs.records.mission_dir import write_mission_dir

        write_mission_dir(Path(args.mission_dir), resolve_scenario_path(args.scenario), metrics,
                          rec, args.set)
    if args.json:
        output.json_line(metrics)
    else:
        output.table(metrics)
    return exit_code(metrics["outcome"], metrics, s)
