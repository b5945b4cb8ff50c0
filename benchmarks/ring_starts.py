"""A hostile family for the separation guard: swarms started on a ring, flying at or across it.

Five or six UAVs on a ring of radius ``ρ`` about (0, −90) m, heights 300 + i m, each at speed
``V`` and heading at the ring's centre turned by ``(1 − f) π`` (``f`` = 1: straight at it;
0.5: 90° off, across the ring; 0.75: 45° off), behind stress slow_12's target
(``scenarios/stress/slow_12.toml``, its 15 m minimum separation), flown offline by
:func:`swarmtrack.offline.simulate` for 15 s. The family: ``f`` ∈ {1, 0.5, 0.75}, 5 or 6
UAVs, ``ρ`` ∈ {45, 60} m, ``V`` ∈ {20, 35} m/s, the seeds given (96 runs for seeds 1–4).

The guard sees the meeting coming within its first steps and some of these starts may be
unopenable for fixed wings at these speeds; what the family measures is how often, and by
how much, pairs pass inside the minimum (``separation_breaches``, ``min_pair_distance_m``).

Run (two worker processes; about 5 min for seeds 1–4 on 2 cores)::

    python benchmarks/ring_starts.py --seeds 1 2 3 4

One line per run (JSON), then a summary: the breaching runs and their closest pairs, the
median closest pair and the guard's interventions over the family. docs/measurements.md's
session-19 figures come from it.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import statistics
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from planner.config import load_scenario, parse_scenario

BASE = Path(__file__).resolve().parents[1] / "scenarios" / "stress" / "slow_12.toml"
CENTRE_XY_M = (0.0, -90.0)


def ring_scenario(count: int, radius_m: float, speed_mps: float, turn_fraction: float) -> Any:
    """slow_12 with ``count`` UAVs on the ring described in the module docstring."""
    data = load_scenario(BASE).model_dump()
    uavs = []
    for k in range(count):
        th = 2 * math.pi * k / count
        yaw = th + math.pi * turn_fraction
        uavs.append({"initial_position_m": [CENTRE_XY_M[0] + radius_m * math.cos(th),
                                            CENTRE_XY_M[1] + radius_m * math.sin(th),
                                            300.0 + k],
                     "initial_speed_mps": speed_mps,
                     "initial_yaw_rad": math.atan2(math.sin(yaw), math.cos(yaw))})
    data["uavs"] = uavs
    return parse_scenario(data, "ring")


def one_run(case: tuple[float, int, float, float, int]) -> dict[str, Any]:
    from swarmtrack.offline import simulate

    turn, count, radius, speed, seed = case
    metrics, _ = simulate(ring_scenario(count, radius, speed, turn), seed=seed, duration_s=15.0)
    return {"turn_fraction": turn, "uavs": count, "radius_m": radius, "speed_mps": speed,
            "seed": seed, **{k: metrics.get(k) for k in (
                "outcome", "min_pair_distance_m", "separation_breaches",
                "separation_interventions", "stacked_swarms")}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    cases = list(itertools.product((1.0, 0.5, 0.75), (5, 6), (45.0, 60.0), (20.0, 35.0),
                                   args.seeds))
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(one_run, cases))
    for row in rows:
        print(json.dumps(row))
    breached = sorted(r["min_pair_distance_m"] for r in rows if r["separation_breaches"])
    print(json.dumps({
        "runs": len(rows), "breaching_runs": len(breached), "breaching_closest_m": breached,
        "median_closest_m": statistics.median(r["min_pair_distance_m"] for r in rows),
        "separation_interventions": sum(r["separation_interventions"] for r in rows)}))


if __name__ == "__main__":
    main()
