"""``swarmtrack evaluate``: the paper's comparisons over seeds, with the offline closed loop.

``swarmtrack evaluate [--suite paper|stress] [--seeds N] [--workers W] [--scheduler ADDRESS]
[--duration S] [--configs NAME,...] [--output DIR]`` runs every configuration of the suite —
``paper``: :data:`CONFIGURATIONS` (Table 2's Cases 1–4; CILQG against IPOPT with and without
obstacles); ``stress``: :data:`STRESS_CONFIGURATIONS` (``scenarios/stress/``, the safety
envelope's cases, with their aims and the envelope's figures in the table) — for seeds
``1..N`` through :func:`swarmtrack.offline.simulate`, and writes to ``DIR``:

- ``runs.json``: every run's metrics (one object per configuration and seed),
- ``summary.md`` / ``summary.csv`` / ``summary.json``: per configuration the mean ± standard
  deviation (population, ``ddof = 0``) of every numeric metric, beside the paper's figures,
- ``estimation_error.png``, ``tracking_error.png``, ``solve_time.png``: bar charts with
  ±1 standard deviation error bars.

Locally the jobs run on a :class:`concurrent.futures.ProcessPoolExecutor` (``--workers``,
default every core); with ``--scheduler tcp://host:8786`` the same jobs go to that Dask
cluster through ``distributed.Client(address).get_executor()`` — the same ``Executor``
interface, so the two paths share every line but the executor's construction.

Each job is one ``(configuration, seed)`` and returns plain JSON data; the table is computed
from those values only, so the table's numbers are the runs' numbers. Timings
(:data:`TIMING_METRICS`) depend on the machine; every other metric depends only on the seed.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import multiprocessing
import os
import sys
import time
from collections.abc import Iterable, Iterator
from concurrent.futures import Executor, ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from swarmtrack import output


@dataclass(frozen=True)
class Configuration:
    """One row of the study: a shipped scenario flown with one controller."""

    name: str
    scenario: str
    controller: str
    paper: str  # what the paper reports for it


CONFIGURATIONS: tuple[Configuration, ...] = (
    Configuration("case1", "case1", "cilqg",
                  "Table 2 Case 1 (±π/6, 0, 100 m): tracks the target"),
    Configuration("case2", "case2", "cilqg",
                  "Case 2 (±π/36, 0, 100 m): highest error of the successful cases"),
    Configuration("case3", "case3", "cilqg",
                  "Case 3 (±π/2, 0, 100 m): loses the target around the 270 s manoeuvre"),
    Configuration("case4", "case4", "cilqg",
                  "Case 4 (±π/6, 0, 50 m): lowest error"),
    Configuration("paper-cilqg", "paper", "cilqg",
                  "target error < 4 m, tracking error < 3 m; 0.0097 s per solve"),
    Configuration("paper-ipopt", "paper", "ipopt",
                  "loses the target after the first turn, tracking error diverges; "
                  "0.71 s per solve"),
    Configuration("obstacles-cilqg", "paper_obstacles", "cilqg",
                  "target error < 4 m, tracking error < 3 m (unchanged by obstacles)"),
    Configuration("obstacles-ipopt", "paper_obstacles", "ipopt",
                  "loses the target after the first turn, tracking error diverges"),
)

#: scenarios/stress/, each with the aims it is held to (docs/design.md#standoff, #envelope)
STRESS_CONFIGURATIONS: tuple[Configuration, ...] = tuple(
    Configuration(f"stress-{name}", f"stress/{name}", "cilqg", aim) for name, aim in (
        ("stop_and_go", "standoff: estimation RMS ≤ 2 m, ≥ 2 UAVs see ≥ 90 %, never lost"),
        ("parked", "standoff: estimation RMS ≤ 2 m, ≥ 2 UAVs see ≥ 90 %, never lost"),
        ("slow_12", "abeam just above V_min: tracked, envelope held"),
        ("s_curve", "≥ 2 UAVs see ≥ 97 %"),
        ("tight_turns", "≥ 2 UAVs see ≥ 97 %"),
        ("obstacles_near", "slots clear of the obstacles, pairs ≥ 15 m"),
        ("gap", "infeasible formation reported; no collision; pairs ≥ 15 m"),
    ))

STRESS_METRICS: tuple[str, ...] = (
    "estimation_error_rms_m", "hfov_visible_fraction", "lost_events", "min_altitude_m",
    "max_altitude_m", "min_pair_distance_m", "min_obstacle_clearance_m", "collisions",
    "formation_infeasible_s", "comm_radius_violation_s", "separation_interventions",
    "geofence_breaches",
)
"""The stress table's metrics: the aims' and the envelope's."""

TABLE_METRICS: tuple[str, ...] = (
    "estimation_error_rms_m", "estimation_error_max_m", "tracking_error_rms_m",
    "tracking_error_max_m", "tracking_error_max_outside_avoidance_m", "hfov_visible_fraction",
    "target_unseen_fraction",
    "target_lost_first_s", "comm_radius_violation_s", "min_obstacle_clearance_m",
    "collisions", "solve_time_median_ms", "solve_time_p99_ms", "wall_time_s",
)
"""The metrics of the Markdown table, in order (CSV/JSON carry every numeric metric)."""

TIMING_METRICS = frozenset({"solve_time_median_ms", "solve_time_p99_ms", "wall_time_s"})


SUITES = {"paper": (CONFIGURATIONS, TABLE_METRICS), "stress": (STRESS_CONFIGURATIONS,
                                                                  STRESS_METRICS)}


def configurations(names: Iterable[str] | None = None,
                   suite: str = "paper") -> list[Configuration]:
    """The configurations called ``names`` (every one of ``suite`` if None), in the given
    order."""
    if names is None:
        return list(SUITES[suite][0])
    by_name = {c.name: c for c in CONFIGURATIONS + STRESS_CONFIGURATIONS}
    out = []
    for n in names:
        if n not in by_name:
            raise ValueError(f"unknown configuration {n!r}; known: {', '.join(by_name)}")
        out.append(by_name[n])
    return out


def target_loss(visible: np.ndarray, t_s: np.ndarray, lost_after_s: float) -> dict[str, Any]:
    """From ``visible [T, I]``: the fraction of steps no UAV saw the target, and the first
    time (s) the target had been unseen by every UAV for ``lost_after_s`` (None if never)."""
    unseen = ~np.any(visible.astype(bool), axis=1)
    first: float | None = None
    run_start: float | None = None
    for t, u in zip(t_s, unseen, strict=True):
        if not u:
            run_start = None
            continue
        run_start = float(t) if run_start is None else run_start
        if float(t) - run_start >= lost_after_s - 1e-9:
            first = round(run_start, 3)
            break
    return {"target_unseen_fraction": round(float(np.mean(unseen)), 4) if unseen.size else None,
            "target_lost_first_s": first}


def run_job(config: dict[str, Any], seed: int, duration_s: float | None) -> dict[str, Any]:
    """One ``(configuration, seed)`` run; plain data only (it crosses process boundaries)."""
    from planner.config import load_scenario, resolve_scenario_path
    from swarmtrack.offline import simulate

    scenario = load_scenario(resolve_scenario_path(config["scenario"]))
    metrics, rec = simulate(scenario, config["controller"], duration_s, seed)
    a = rec.arrays()
    metrics.update(target_loss(a["visible"], a["t_s"], scenario.tracker.lost_after_s))
    metrics["configuration"] = config["name"]
    metrics["duration_s"] = round(float(a["t_s"][-1]), 3) if len(a["t_s"]) else 0.0
    return {k: _plain(v) for k, v in metrics.items()}


def _plain(v: Any) -> Any:
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


# -- executors ---------------------------------------------------------------------------------
@contextmanager
def executor(workers: int | None = None, scheduler: str | None = None) -> Iterator[Executor]:
    """A process pool on ``workers`` cores (default all), or the Dask cluster at
    ``scheduler`` through its ``concurrent.futures`` executor."""
    if scheduler is not None:
        from distributed import Client

        with Client(scheduler) as client:  # type: ignore[no-untyped-call]
            yield client.get_executor()
        return
    n = workers or os.cpu_count() or 1
    # spawn: the parent may hold threads (a Dask client, asyncio) that fork would copy
    with ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("spawn")) as pool:
        yield pool


def run_study(configs: list[Configuration], seeds: list[int], duration_s: float | None,
              pool: Executor) -> list[dict[str, Any]]:
    """Every ``(configuration, seed)`` job on ``pool``; results in job order (the slow IPOPT
    jobs are submitted first so that the pool does not end on one of them)."""
    jobs = [(c, s) for c in configs for s in seeds]
    order = sorted(range(len(jobs)), key=lambda j: jobs[j][0].controller != "ipopt")
    futures = {j: pool.submit(run_job, asdict(jobs[j][0]), jobs[j][1], duration_s)
               for j in order}
    return [futures[j].result() for j in range(len(jobs))]


# -- the table ---------------------------------------------------------------------------------
def summarise(configs: list[Configuration], runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per configuration: ``{metric: {"mean", "std", "n"}}`` over the runs with a value, and
    the paper's figure. ``n`` below the seed count means some runs had no value (e.g.
    ``target_lost_first_s`` for runs that never lost the target)."""
    out = []
    for c in configs:
        mine = [r for r in runs if r["configuration"] == c.name]
        metrics: dict[str, dict[str, float | int | None]] = {}
        names = sorted({k for r in mine for k, v in r.items()
                        if isinstance(v, int | float) and not isinstance(v, bool)} - {"seed"})
        for m in names:
            vals = np.array([float(r[m]) for r in mine if isinstance(r.get(m), int | float)])
            metrics[m] = {"mean": float(np.mean(vals)) if vals.size else None,
                          "std": float(np.std(vals)) if vals.size else None,
                          "n": int(vals.size)}
        out.append({"configuration": c.name, "scenario": c.scenario,
                    "controller": c.controller, "seeds": [r["seed"] for r in mine],
                    "paper": c.paper, "metrics": metrics})
    return out


def _fmt(x: float | None) -> str:
    if x is None:
        return "—"
    a = abs(x)
    if a >= 100:
        return f"{x:.0f}"
    if a >= 10:
        return f"{x:.1f}"
    if a >= 1:
        return f"{x:.2f}"
    return f"{x:.3g}" if a > 0 else "0"


def cell(stat: dict[str, Any] | None, seeds: int) -> str:
    """``mean ± std`` (with ``(n/N)`` when only ``n`` of ``N`` runs had a value)."""
    if stat is None or stat["n"] == 0:
        return "—"
    text = f"{_fmt(stat['mean'])} ± {_fmt(stat['std'])}"
    return text if stat["n"] == seeds else f"{text} ({stat['n']}/{seeds})"


def markdown(summary: list[dict[str, Any]], duration_s: float | None,
             metrics: tuple[str, ...] = TABLE_METRICS) -> str:
    """The study as a Markdown table, one row per configuration, and the paper's figures."""
    head = ["configuration", "controller", *metrics]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for s in summary:
        n = len(s["seeds"])
        row = [s["configuration"], s["controller"],
               *(cell(s["metrics"].get(m), n) for m in metrics)]
        lines.append("| " + " | ".join(row) + " |")
    seeds = summary[0]["seeds"] if summary else []
    lines += ["", f"Mean ± standard deviation over seeds {seeds}, "
              f"{'the scenario' if duration_s is None else f'{duration_s:g} s'} of flight "
              "each; `target_lost_first_s` is the first time no UAV had seen the target for "
              "the tracker's `lost_after_s` (n/N: the runs that lost it).", "",
              "| configuration | the paper reports (stress: the aim) |", "|---|---|"]
    lines += [f"| {s['configuration']} | {s['paper']} |" for s in summary]
    return "\n".join(lines) + "\n"


def write_csv(summary: list[dict[str, Any]], path: Path) -> None:
    """One row per configuration: ``<metric>_mean``, ``<metric>_std``, ``<metric>_n``."""
    names = sorted({m for s in summary for m in s["metrics"]})
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["configuration", "scenario", "controller", "seeds", "paper",
                    *(f"{m}_{k}" for m in names for k in ("mean", "std", "n"))])
        for s in summary:
            row: list[Any] = [s["configuration"], s["scenario"], s["controller"],
                              " ".join(map(str, s["seeds"])), s["paper"]]
            for m in names:
                st = s["metrics"].get(m) or {"mean": None, "std": None, "n": 0}
                row += ["" if st["mean"] is None else repr(st["mean"]),
                        "" if st["std"] is None else repr(st["std"]), st["n"]]
            w.writerow(row)


def plot(summary: list[dict[str, Any]], out_dir: Path) -> list[Path]:
    """Bar charts (mean, ±1 std error bars) of estimation, tracking error and solve time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figures = {
        "estimation_error.png": (("estimation_error_rms_m", "RMS"),
                                 ("estimation_error_max_m", "max"), "target estimation error (m)"),
        "tracking_error.png": (("tracking_error_rms_m", "RMS"),
                               ("tracking_error_max_m", "max"), "reference tracking error (m)"),
        "solve_time.png": (("solve_time_median_ms", "median"),
                           ("solve_time_p99_ms", "p99"), "per-UAV solve time (ms)"),
    }
    paper_lines = {"estimation_error.png": [(4.0, "paper: < 4 m (CILQG)")],
                   "tracking_error.png": [(3.0, "paper: < 3 m (CILQG)")],
                   "solve_time.png": [(9.7, "paper CILQG 9.7 ms"), (710.0, "paper IPOPT 710 ms")]}
    names = [s["configuration"] for s in summary]
    x = np.arange(len(names))
    written = []
    for file, (first, second, ylabel) in figures.items():
        fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(names)), 4.0))
        for j, (metric, label) in enumerate((first, second)):
            mean = [(s["metrics"].get(metric) or {}).get("mean") for s in summary]
            std = [(s["metrics"].get(metric) or {}).get("std") for s in summary]
            ax.bar(x + (j - 0.5) * 0.4, [np.nan if v is None else v for v in mean], 0.4,
                   yerr=[0.0 if v is None else v for v in std], capsize=3, label=label)
        for y, label in paper_lines[file]:
            ax.axhline(y, color="k", linestyle="--", linewidth=0.8)
            ax.annotate(label, (x[-1] + 0.45, y), ha="right", va="bottom", fontsize=8)
        ax.set_xticks(x, names, rotation=30, ha="right")
        ax.set_ylabel(ylabel)
        if file == "solve_time.png":
            ax.set_yscale("log")
        ax.legend()
        ax.grid(axis="y", alpha=0.3)
        fig.tight_layout()
        path = out_dir / file
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def write_outputs(configs: list[Configuration], runs: list[dict[str, Any]],
                  duration_s: float | None, out_dir: Path,
                  metrics: tuple[str, ...] = TABLE_METRICS) -> list[dict[str, Any]]:
    """``runs.json``, ``summary.{md,csv,json}`` and the figures; returns the summary."""
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = summarise(configs, runs)
    (out_dir / "runs.json").write_text(json.dumps(runs, indent=1) + "\n", encoding="utf-8")
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=1) + "\n",
                                          encoding="utf-8")
    (out_dir / "summary.md").write_text(markdown(summary, duration_s, metrics),
                                        encoding="utf-8")
    write_csv(summary, out_dir / "summary.csv")
    plot(summary, out_dir)
    return summary


# -- the command -------------------------------------------------------------------------------
def add_evaluate_args(parser: argparse.ArgumentParser) -> None:
    """The ``swarmtrack evaluate`` arguments."""
    parser.add_argument("--suite", choices=sorted(SUITES), default="paper",
                        help="paper: the reproduction study (default); stress: "
                             "scenarios/stress/, the safety envelope's cases")
    parser.add_argument("--seeds", type=int, default=3, metavar="N",
                        help="seeds 1..N per configuration (default 3)")
    parser.add_argument("--workers", type=int, default=None, metavar="W",
                        help="local worker processes (default: every core)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="run on this Dask distributed scheduler (e.g. tcp://host:8786)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="sim seconds per run (default: the scenario's, 500 s)")
    parser.add_argument("--configs", default=None, metavar="NAME,...",
                        help="configurations to run (default all: "
                        + ", ".join(c.name for c in CONFIGURATIONS) + ")")
    parser.add_argument("--output", type=Path, default=Path("evaluation"), metavar="DIR",
                        help="where to write the table and figures (default ./evaluation)")


def evaluate(args: argparse.Namespace) -> int:
    """Run ``swarmtrack evaluate``; returns the exit status."""
    if args.seeds < 1 or (args.workers is not None and args.workers < 1):
        output.error("evaluate", "--seeds and --workers must be at least 1")
        return 2
    if args.duration is not None and not args.duration > 0:
        output.error("evaluate", "--duration must be positive")
        return 2
    try:
        configs = configurations(None if args.configs is None else
                                 [n.strip() for n in args.configs.split(",") if n.strip()],
                                 args.suite)
    except ValueError as exc:
        output.error("evaluate", str(exc))
        return 2
    seeds = list(range(1, args.seeds + 1))
    wall0 = time.perf_counter()
    try:
        with executor(args.workers, args.scheduler) as pool:
            runs = run_study(configs, seeds, args.duration, pool)
    except OSError as exc:
        output.error("evaluate", f"cannot reach the workers: {exc}")
        return 1
    write_outputs(configs, runs, args.duration, args.output, SUITES[args.suite][1])
    output.text((args.output / "summary.md").read_text(encoding="utf-8"))
    output.text(f"\n{len(runs)} runs in {time.perf_counter() - wall0:.0f} s; "
                f"written to {args.output}/")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="swarmtrack evaluate",
                                     description=__doc__.splitlines()[0])
    add_evaluate_args(parser)
    return evaluate(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
