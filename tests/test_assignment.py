"""Which UAV flies to which slot (planner.assignment): the least-squares assignment against
every permutation, height layers kept, and the hysteresis that keeps a swarm near its slots."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from planner.assignment import KEEP_M2, assignment_costs, best_assignment, reassigned

pytestmark = pytest.mark.unit


def test_the_assignment_is_the_cheapest_permutation() -> None:
    """Against every permutation; the cost is horizontal (each UAV keeps its own height)."""
    rng = np.random.default_rng(4)
    for _ in range(20):
        p = rng.uniform(-200, 200, (5, 3))
        s = rng.uniform(-200, 200, (5, 3))
        alt = s[:, 2] + rng.uniform(-1, 1, 5)  # one layer
        order, cost = best_assignment(p, s, alt, layer_m=500.0)
        brute = min(sum(float(np.sum((p[perm[k], :2] - s[k, :2]) ** 2)) for k in range(5))
                    for perm in itertools.permutations(range(5)))
        assert cost == pytest.approx(brute, rel=1e-12)
        assert sorted(order.tolist()) == list(range(5))
        assert cost == pytest.approx(sum(float(np.sum((p[order[k], :2] - s[k, :2]) ** 2))
                                         for k in range(5)))


def test_a_uav_behind_another_in_its_lane_takes_the_rear_slot() -> None:
    """The case that found it (a cued acquisition, seed 12): slots along the lane at −38, 0
    and +40 m, UAV 0 at −35, UAV 2 at −55 behind it, flown by number UAV 2 had to pass UAV 0."""
    slots = np.array([[-38.0, -93.0, 300.0], [40.0, -93.0, 301.0], [0.0, -100.0, 302.0]])
    uavs = np.array([[-35.5, -92.7, 298.4], [39.5, -93.4, 301.9], [-56.2, -98.6, 301.1]])
    alt = np.array([300.0, 301.0, 302.0])
    order = reassigned(uavs, slots, alt, layer_m=7.5)
    assert order is not None and order.tolist() == [2, 1, 0]  # UAV 2 to the rear, UAV 0 ahead


def test_a_swarm_near_its_slots_keeps_them() -> None:
    """Two UAVs 2 m from their slots and 3 m from each other's: no swap (the cost falls
    by far less than KEEP_M2)."""
    slots = np.array([[0.0, 0.0, 300.0], [3.0, 0.0, 300.0]])
    uavs = np.array([[2.0, 0.5, 300.0], [1.0, -0.5, 300.0]])  # each nearer the other slot
    alt = np.array([300.0, 300.0])
    order, best = best_assignment(uavs, slots, alt, 7.5)
    assert order.tolist() == [1, 0] and float(np.trace(
        assignment_costs(uavs, slots, alt, 7.5))) - best < KEEP_M2
    assert reassigned(uavs, slots, alt, 7.5) is None


def test_height_layers_are_kept() -> None:
    """A stack: UAV 0 at 300 m stands over the 325 m slot; it may not take it, the two
    300 m UAVs trade instead."""
    slots = np.array([[0.0, 0.0, 300.0], [100.0, 0.0, 300.0], [50.0, 0.0, 325.0]])
    uavs = np.array([[50.0, 0.0, 300.0], [0.0, 0.0, 300.0], [100.0, 0.0, 325.0]])
    alt = np.array([300.0, 300.0, 325.0])
    order, _ = best_assignment(uavs, slots, alt, layer_m=7.5)
    assert order[2] == 2  # the 325 m slot keeps the 325 m UAV
    assert order.tolist() == [1, 0, 2]
    assert best_assignment(uavs, slots, alt, layer_m=50.0)[0].tolist() != [1, 0, 2]


def test_the_pipeline_gives_a_new_slot_from_where_the_uav_stands() -> None:
    """``TrackingPipeline._assign_slots``: UAV 2 behind UAV 0 in their lane takes the rear
    slot; its slot is flown at its own height, its assembly starts where it stands (no
    reference jump, whatever the phase) and its warm start towards the old slot is gone. A
    swarm that loses a UAV keeps its members' order, a newcomer joins after them."""
    from gcs.pipeline import TrackingPipeline
    from planner.config import load_scenario, resolve_scenario_path

    pipeline = TrackingPipeline(load_scenario(resolve_scenario_path("paper")))
    slots = np.array([[-38.0, -93.0, 300.0], [40.0, -93.0, 301.0], [0.0, -100.0, 302.0]])
    refs = np.tile(np.concatenate([slots, np.zeros((3, 2))], axis=1), (5, 1, 1))  # [5, 3, 5]
    here = {0: [-35.5, -92.7, 298.4], 1: [39.5, -93.4, 301.9], 2: [-56.2, -98.6, 301.1]}
    beliefs = {i: (np.array([*p, 0.0, 0.0]), np.eye(5)) for i, p in here.items()}
    pipeline.warm = {i: np.zeros((4, 3)) for i in here}
    ids = pipeline._in_slot_order([0, 1, 2])
    assert ids == [0, 1, 2] and pipeline.slots_pending
    new = pipeline._assign_slots(ids, beliefs, refs, np.array([300.0, 301.0, 302.0]), True)
    assert new == [2, 1, 0] and pipeline.slot_ids == [2, 1, 0]
    np.testing.assert_allclose(refs[:, 0, 2], 302.0)  # the rear slot at UAV 2's height
    np.testing.assert_allclose(refs[:, 2, 2], 300.0)
    np.testing.assert_allclose(refs[0, 0, :3] + pipeline.assembly[2], here[2])
    np.testing.assert_allclose(refs[0, 2, :3] + pipeline.assembly[0], here[0])
    assert 1 not in pipeline.assembly and set(pipeline.warm) == {1}
    pipeline.slots_pending = False
    assert pipeline._in_slot_order([1, 2]) == [2, 1] and pipeline.slots_pending
    assert pipeline._in_slot_order([1, 2, 3]) == [2, 1, 3]


def test_the_fit_finds_the_order_a_swarm_flies_its_slots_in() -> None:
    """``assigned_fit``: UAVs flying the slots of a frame in a random order, with 1 m of
    noise, from an estimate 8 m and 0.15 rad off: the fit finds the order and the frame, its
    distance is the least over every permutation's fit, never above the identity's, and a
    swarm in UAV-number order keeps :func:`fit_frame`'s result to the last bit."""
    from planner.assignment import assigned_fit
    from planner.formation import fit_frame, reference_states

    rng = np.random.default_rng(11)
    for trial in range(20):
        count = 3 + trial % 3
        alt = np.full(count, 300.0) + np.arange(count)
        offsets = reference_states(np.zeros(5), 0.6, 100.0, float(rng.uniform(-0.5, 0.5)),
                                   alt)[:, :3]
        frame = np.array([rng.uniform(-500, 500), rng.uniform(-500, 500), rng.uniform(-3, 3)])
        c, s = np.cos(frame[2]), np.sin(frame[2])
        slots = frame[:2] + offsets[:, :2] @ np.array([[c, s], [-s, c]])
        perm = rng.permutation(count)  # UAV perm[k] flies slot k
        positions = np.empty((count, 2))
        positions[perm] = slots + rng.normal(0.0, 1.0, (count, 2))
        guess = frame + np.array([8.0, -8.0, 0.15])
        order, fit, rms = assigned_fit(positions, alt, offsets, guess, layer_m=7.5)
        assert order.tolist() == perm.tolist()
        assert abs(fit[2] - frame[2]) < 0.05 and np.hypot(*(fit[:2] - frame[:2])) < 4.0
        brute = min(fit_frame(positions[list(q)], offsets[:, :2])[1]
                    for q in itertools.permutations(range(count)))
        assert rms == pytest.approx(brute, rel=1e-9)
        assert rms <= fit_frame(positions, offsets[:, :2])[1]
        # in number order: fit_frame's frame, bit for bit
        in_order = slots + rng.normal(0.0, 1.0, (count, 2))
        order, fit, rms = assigned_fit(in_order, alt, offsets, guess, layer_m=7.5)
        ref_fit, ref_rms = fit_frame(in_order, offsets[:, :2])
        assert order.tolist() == list(range(count))
        assert np.array_equal(fit, ref_fit) and rms == ref_rms


def test_a_restarted_station_joins_a_swarm_flying_its_slots_out_of_number_order() -> None:
    """The case that found it: a station restarted mid-mission knows no slot order (it
    starts with UAV k in slot k), so a swarm that flew UAV 2 in slot 0 did not fit the
    frame (RMS ≥ 10 m), the references started from the estimate and every UAV chased a
    jump of the heading error times the range. Now the restored track's first step fits
    the frame in the order flown: the references stay at the UAVs, and the slots go to the
    UAVs flying them."""
    from gcs.pipeline import TrackingPipeline
    from planner.config import load_scenario, resolve_scenario_path
    from planner.formation import reference_states

    s = load_scenario(resolve_scenario_path("paper"))
    truth = np.array([400.0, 20.0, 0.3, 20.0, 0.0])
    alt = np.array([u.initial_position_m[2] for u in s.uavs])
    slots = reference_states(truth, s.formation.alpha_rad, s.formation.range_m,
                             s.formation.rotation_rad, alt)
    flown = [2, 0, 1]  # UAV flown[k] in slot k
    beliefs = {}
    for k, i in enumerate(flown):
        state = slots[k].copy()
        state[2] = alt[i]
        beliefs[i] = (state, np.eye(5))
    est = truth + np.array([6.0, -4.0, 0.15, 0.5, 0.0])  # heading 0.15 rad off (σ 0.1)
    cov = np.diag([9.0, 9.0, 0.01, 1.0, 1e-4])
    pipe = TrackingPipeline(s)
    pipe.restore_track(est, cov, 100.0)
    out = pipe.plan(100.0, beliefs, 0.1)
    assert pipe.slot_ids == flown
    # the frame the swarm flies (the estimate is 7.2 m and 0.15 rad from it), not the estimate
    assert pipe.frame is not None
    assert np.hypot(*(pipe.frame[:2] - truth[:2])) < 0.5 and abs(pipe.frame[2] - truth[2]) < 0.01
    for k, i in enumerate(flown):
        ref = out.references[i]
        assert np.hypot(*(ref[:2] - slots[k][:2])) < 1.0, (i, ref[:2], slots[k][:2])
