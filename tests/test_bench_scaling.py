"""`swarmtrack bench scaling`'s rows: the split adds up, the filter's state is the swarm's, and
the table prints one line per swarm (figures only; nothing here is timed)."""

from __future__ import annotations

import pytest

from swarmtrack.bench_scaling import bench_scaling
from swarmtrack.output import columns

pytestmark = pytest.mark.unit


def test_the_split_of_a_step_adds_up_and_the_state_is_the_swarms() -> None:
    out = bench_scaling(sizes=(2, 4), sim_s=6.0)
    rows = out["rows"]
    assert [r["uavs"] for r in rows] == [2, 4]
    for r in rows:
        assert r["ukf_state_dim"] == 5 + 10 * r["uavs"]  # target, each UAV's nav and motion
        parts = r["ukf_ms"] + r["formation_ms"] + r["cilqg_ms"] + r["other_ms"]
        assert parts == pytest.approx(r["step_ms"], rel=0.5)
        assert r["cilqg_ms"] > 0 and r["steps"] == 60
        assert r["cilqg_per_uav_ms"] == pytest.approx(r["cilqg_ms"] / r["uavs"], rel=1e-2)
    text = columns(rows).splitlines()
    assert len(text) == 3 and text[0].split()[0] == "uavs"
