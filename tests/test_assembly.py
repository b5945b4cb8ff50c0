"""The assembly's references (``TrackingPipeline._assemble``): every UAV's offset from its
slot shrinks by one common fraction, so the swarm's references move on straight lines in
step and reach the slots together (concurrent assignment and planning of trajectories,
Turpin, Michael & Kumar 2014, over the least-squares assignment the pipeline makes)."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.phases import Phase
from gcs.pipeline import ASSEMBLY_SPARE_FRACTION, StepOutput, TrackingPipeline
from planner.config import load_scenario, resolve_scenario_path

pytestmark = pytest.mark.unit


def _step(pipeline: TrackingPipeline, t_s: float, beliefs: dict, slots: np.ndarray,
          phase: Phase) -> np.ndarray:
    refs = np.tile(np.concatenate([slots, np.zeros((len(slots), 2))], axis=1), (5, 1, 1))
    out = StepOutput({}, {}, None, np.zeros(5), np.eye(5))
    out.phase = phase
    pipeline._assemble(t_s, sorted(beliefs), beliefs, refs, 0.1, out)
    return refs


def test_the_references_reach_their_slots_together_on_straight_lines() -> None:
    """Offsets of 10, 60 and 150 m: each reference stays on the line from its start to its
    slot, all at one fraction of the way, and all arrive at the step the longest does (at the
    closing speed); shrunk each by the speed, the 10 m one arrived in 0.3 s while the 150 m
    one was still 145 m out, and references crossed (six parked UAVs, 30 m minimum: two 2.5 m
    apart, the pair 27.9 m apart in truth)."""
    pipeline = TrackingPipeline(load_scenario(resolve_scenario_path("paper")))
    a = pipeline.scenario.airframe
    rate = max(pipeline.scenario.formation.range_rate_max_mps,
               ASSEMBLY_SPARE_FRACTION * a.speed_max_mps)  # the target's speed is 0 here
    slots = np.array([[0.0, 0.0, 300.0], [40.0, 0.0, 301.0], [-40.0, 0.0, 302.0]])
    starts = slots + np.array([[10.0, 0.0, 0.0], [0.0, -60.0, 0.0], [90.0, -120.0, 0.0]])
    beliefs = {i: (np.array([*p, 0.0, 0.0]), np.eye(5)) for i, p in enumerate(starts)}
    refs = _step(pipeline, 0.0, beliefs, slots, Phase.ASSEMBLE)
    np.testing.assert_allclose(refs[0, :, :3], starts)
    offsets = starts - slots  # [3, 3]
    arrival_s = float(np.max(np.linalg.norm(offsets, axis=1))) / rate
    t_s = 0.0
    while True:
        t_s += 0.1
        refs = _step(pipeline, t_s, beliefs, slots, Phase.ASSEMBLE)
        left = refs[:, :, :3] - slots[None, :, :]  # [5, 3, 3]: stage, UAV, axis
        # the fraction of its offset each reference has left, by projection onto it
        fraction = np.einsum("jik,ik->ji", left, offsets) / np.sum(offsets**2, axis=1)
        np.testing.assert_allclose(left, fraction[:, :, None] * offsets[None], atol=1e-9)
        np.testing.assert_allclose(fraction, fraction[:, :1] * np.ones((1, 3)), atol=1e-12)
        assert np.all(fraction >= 0.0) and np.all(fraction <= 1.0)
        if fraction[0, 0] == 0.0:
            break
        assert t_s < arrival_s + 0.1
    assert t_s == pytest.approx(np.ceil(arrival_s / 0.1 - 1e-9) * 0.1)
    assert all(not np.any(o) for o in pipeline.assembly.values())
