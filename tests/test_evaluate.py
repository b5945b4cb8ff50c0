"""``swarmtrack evaluate`` on a tiny study (2 configurations × 2 seeds × 20 s): the local
process pool and a real local Dask cluster give the same table, and the table's numbers are
the runs' numbers (mean and population standard deviation over the seeds)."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from swarmtrack.evaluate import TIMING_METRICS, main, target_loss

CONFIGS = "case4,paper-cilqg"
ARGS = ["--seeds", "2", "--duration", "20", "--configs", CONFIGS]


def _load(out: Path) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    runs = json.loads((out / "runs.json").read_text())
    summary = json.loads((out / "summary.json").read_text())
    return runs, summary


def _deterministic(summary: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{**s, "metrics": {k: v for k, v in s["metrics"].items() if k not in TIMING_METRICS}}
            for s in summary]


@pytest.mark.integration
@pytest.mark.slow
def test_pool_and_dask_give_the_same_table(tmp_path: Path) -> None:
    from distributed import LocalCluster

    pool_out, dask_out = tmp_path / "pool", tmp_path / "dask"
    assert main([*ARGS, "--workers", "2", "--output", str(pool_out)]) == 0
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        assert main([*ARGS, "--scheduler", cluster.scheduler_address,
                     "--output", str(dask_out)]) == 0
    runs, summary = _load(pool_out)
    dask_runs, dask_summary = _load(dask_out)
    assert [(r["configuration"], r["seed"]) for r in runs] == [
        ("case4", 1), ("case4", 2), ("paper-cilqg", 1), ("paper-cilqg", 2)]
    for a, b in zip(runs, dask_runs, strict=True):
        assert {k: v for k, v in a.items() if k not in TIMING_METRICS} == \
            {k: v for k, v in b.items() if k not in TIMING_METRICS}
    assert _deterministic(summary) == _deterministic(dask_summary)
    # the table's numbers are the runs' numbers
    for s in summary:
        mine = [r for r in runs if r["configuration"] == s["configuration"]]
        assert s["seeds"] == [1, 2] and len(mine) == 2
        for metric in ("estimation_error_rms_m", "tracking_error_rms_m", "wall_time_s",
                       "hfov_visible_fraction", "steps"):
            vals = [r[metric] for r in mine]
            assert s["metrics"][metric]["mean"] == pytest.approx(np.mean(vals), rel=1e-12)
            assert s["metrics"][metric]["std"] == pytest.approx(np.std(vals), rel=1e-12, abs=1e-15)
        assert all(r["steps"] == 200 and r["duration_s"] == pytest.approx(20.0) for r in mine)
    # seeds differ (else the standard deviation would say nothing)
    assert runs[0]["estimation_error_rms_m"] != runs[1]["estimation_error_rms_m"]
    md = (pool_out / "summary.md").read_text()
    m = summary[0]["metrics"]["estimation_error_rms_m"]
    assert f"| case4 | cilqg | {m['mean']:.2f} ± " in md
    assert "the paper reports" in md and "lowest error" in md
    with (pool_out / "summary.csv").open() as f:
        table = list(csv.DictReader(f))
    assert [r["configuration"] for r in table] == ["case4", "paper-cilqg"]
    assert float(table[1]["tracking_error_rms_m_mean"]) == \
        summary[1]["metrics"]["tracking_error_rms_m"]["mean"]
    for fig in ("estimation_error.png", "tracking_error.png", "solve_time.png"):
        assert (pool_out / fig).stat().st_size > 5000


@pytest.mark.unit
def test_target_loss() -> None:
    t = np.arange(1, 101) * 0.1
    vis = np.ones((100, 3), dtype=bool)
    assert target_loss(vis, t, 3.0) == {"target_unseen_fraction": 0.0,
                                        "target_lost_first_s": None}
    vis[20:40] = False  # 2 s unseen: not lost
    vis[50:, :] = False  # unseen from t = 5.1 s on: lost once 3 s have passed
    out = target_loss(vis, t, 3.0)
    assert out["target_lost_first_s"] == pytest.approx(5.1)
    assert out["target_unseen_fraction"] == pytest.approx(0.7)


@pytest.mark.unit
def test_bad_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--configs", "nope"]) == 2
    assert "unknown configuration" in capsys.readouterr().err
    assert main(["--seeds", "0"]) == 2


@pytest.mark.unit
def test_the_stress_suite_is_every_stress_scenario_and_loads() -> None:
    """``evaluate --suite stress`` (issue 16): one configuration per scenarios/stress/ file,
    each scenario valid, each with its aim; unknown suites are refused by the parser."""
    import argparse

    from planner.config import SCENARIO_DIR, load_scenario, resolve_scenario_path
    from swarmtrack.evaluate import add_evaluate_args, configurations

    stress = configurations(None, "stress")
    files = sorted(p.stem for p in (SCENARIO_DIR / "stress").glob("*.toml"))
    assert sorted(c.scenario.removeprefix("stress/") for c in stress) == files
    for c in stress:
        assert load_scenario(resolve_scenario_path(c.scenario)).scenario.name == \
            "stress_" + c.scenario.removeprefix("stress/")
        assert c.paper
    parser = argparse.ArgumentParser()
    add_evaluate_args(parser)
    assert parser.parse_args(["--suite", "stress"]).suite == "stress"
    with pytest.raises(SystemExit):
        parser.parse_args(["--suite", "nope"])
