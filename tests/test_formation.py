"""Formation geometry and the configuration optimiser (docs/design.md#formation-geometry,
#configuration-optimisation)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.config import load_scenario
from planner.formation import (
    FormationOptimizer,
    fim_logdet,
    formation_angles,
    formation_constraints,
    formation_constraints_near,
    link_gaps,
    predict_track,
    reference_inputs,
    reference_states,
    separation_gaps,
    slot_bearings,
    slot_offsets,
)
from planner.models import target_step

pytestmark = pytest.mark.unit

ALT = np.array([300.0, 301.0, 302.0])


def _paper(**formation):  # type: ignore[no-untyped-def]
    s = load_scenario("scenarios/paper_obstacles.toml")
    return s, s.formation.model_copy(update=formation)


def test_table1_initial_positions() -> None:
    refs = reference_states(np.array([0.0, 0.0, 0.0, 20.0, 0.0]), math.pi / 6, 100.0, 0.0, ALT)
    np.testing.assert_allclose(refs[:, :3], [[-50, -86.6025, 300], [50, -86.6025, 301],
                                             [0, -100, 302]], atol=1e-3)
    np.testing.assert_allclose(refs[:, 4], 0.0)


def test_slot_offsets_general_i() -> None:
    np.testing.assert_allclose(slot_offsets(3), [-1, 1, 0])
    np.testing.assert_allclose(slot_offsets(1), [0])
    np.testing.assert_allclose(slot_offsets(2), [-1, 1])
    assert sorted(slot_offsets(5)) == pytest.approx([-1, -0.5, 0, 0.5, 1])


def test_reference_inputs_keep_the_formation() -> None:
    """Flying ū from s̄ for one step lands on the next step's reference (turning target)."""
    from planner.models import uav_step

    x = np.array([10.0, 5.0, 0.4, 20.0, 0.05])
    refs = reference_states(x, 0.5, 80.0, 0.1, ALT)
    u = reference_inputs(x, 0.5, 80.0, 0.1, 3)
    dt = 0.01
    nxt = reference_states(predict_track(x, dt, 1)[1], 0.5, 80.0, 0.1, ALT)
    # heading of the reference point's velocity differs from θ during turns; compare positions
    moved = refs.copy()
    vel = (nxt[:, :2] - refs[:, :2]) / dt
    np.testing.assert_allclose(np.hypot(vel[:, 0], vel[:, 1]), u[:, 0], rtol=1e-3)
    moved = uav_step(refs, u, dt)
    assert np.all(np.abs(moved[:, 4] - nxt[:, 4]) < 1e-9)


def test_fim_gradient_matches_finite_differences() -> None:
    s, _ = _paper()
    track = predict_track(np.array([5.0, 3.0, 0.3, 22.0, 0.02]), 0.1, 4)
    p = np.array([0.4, 80.0, 0.05])
    val, grad, _ = fim_logdet(p, track, ALT, s.radar)
    h = np.array([1e-6, 1e-4, 1e-6])
    fd = [(fim_logdet(p + e, track, ALT, s.radar)[0] - fim_logdet(p - e, track, ALT, s.radar)[0])
          / (2 * e[k]) for k, e in enumerate(np.diag(h))]
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-8)
    assert np.isfinite(val)


def test_constraint_jacobian_matches_finite_differences() -> None:
    s, cfg = _paper()
    x = np.array([3300.0, 400.0, 0.8, 20.0, 0.0])
    opt = FormationOptimizer(cfg, s.radar, 4, 0.1, obstacles=list(s.obstacles))
    preview, taus = opt._preview(x)
    p = np.array([0.35, 75.0, 0.04])

    def g(q):  # type: ignore[no-untyped-def]
        return formation_constraints(q, 3, cfg, s.radar, preview, taus, list(s.obstacles), 3.0)

    c = g(p)
    assert any(n.startswith("obstacle") for n in c.names)
    for k, step in enumerate([1e-7, 1e-5, 1e-7]):
        e = np.zeros(3)
        e[k] = step
        fd = (g(p + e).values - g(p - e).values) / (2 * step)
        np.testing.assert_allclose(c.jacobian[:, k], fd, rtol=1e-4, atol=1e-6)


def test_the_near_constraints_of_one_evaluation_equal_two_calls_to_the_last_bit() -> None:
    """The optimiser's rate-limited step reads the constraints over the whole preview and over
    the horizon at the same point: one evaluation gives both, equal to two calls exactly."""
    s, cfg = _paper()
    opt = FormationOptimizer(cfg, s.radar, 4, 0.1, obstacles=list(s.obstacles))
    rng = np.random.default_rng(3)
    differed = 0
    for x in ([3300.0, 400.0, 0.8, 20.0, 0.0], [3200.0, 500.0, 0.6, 25.0, 0.03],
              [0.0, 0.0, 0.0, 20.0, 0.0]):
        track = predict_track(np.array(x), 0.1, 4)
        preview, taus = opt._preview(np.array(x), horizon=track)
        np.testing.assert_array_equal(opt._preview(np.array(x))[0], preview)
        for _ in range(5):
            p = np.array([rng.uniform(0, 0.5), rng.uniform(40, 120), rng.uniform(-0.3, 0.3)])
            full, near = formation_constraints_near(p, 3, cfg, s.radar, preview, taus,
                                                    list(s.obstacles), 3.0, ALT, len(track))
            want_full = formation_constraints(p, 3, cfg, s.radar, preview, taus,
                                              list(s.obstacles), 3.0, ALT)
            want_near = formation_constraints(p, 3, cfg, s.radar, track, taus[:len(track)],
                                              list(s.obstacles), 3.0, ALT)
            for got, want in ((full, want_full), (near, want_near)):
                assert got.names == want.names
                np.testing.assert_array_equal(got.values, want.values)
                np.testing.assert_array_equal(got.jacobian, want.jacobian)
            # the whole preview's obstacle rows against an oracle apart from the function's
            # worst-point choice: the least over previews of one point each
            single = [formation_constraints(p, 3, cfg, s.radar, preview[j:j + 1],
                                            taus[j:j + 1], list(s.obstacles), 3.0, ALT)
                      for j in range(len(preview))]
            rows = np.array([c.values for c in single])  # [P, rows]
            worst = np.argmin(rows, axis=0)
            obstacle = np.array([n.startswith("obstacle") for n in full.names])
            assert obstacle.any()
            np.testing.assert_array_equal(full.values[obstacle], rows.min(axis=0)[obstacle])
            np.testing.assert_array_equal(
                full.jacobian[obstacle],
                np.array([single[j].jacobian[r] for r, j in enumerate(worst)])[obstacle])
            np.testing.assert_array_equal(full.values[~obstacle], single[0].values[~obstacle])
            differed += not np.array_equal(full.values, near.values)
    assert differed >= 5  # the far preview's obstacle rows were what differed


def _rows(count: int, alt: np.ndarray, p: np.ndarray):  # type: ignore[no-untyped-def]
    """The paper's constraints (separation 15 + 5 m, link 100 − 4 m) of ``count`` UAVs at
    heights ``alt`` in the configuration ``p``, and the slots' 3-D pair distances."""
    s, cfg = _paper(separation_min_m=15.0, separation_margin_m=5.0)
    opt = FormationOptimizer(cfg, s.radar, 4, 0.1)
    preview, taus = opt._preview(np.array([0.0, 0.0, 0.0, 20.0, 0.0]))

    def g(q):  # type: ignore[no-untyped-def]
        return formation_constraints(q, count, cfg, s.radar, preview, taus, [], 3.0, alt)

    a = formation_angles(p[0], p[2], count)
    slots = np.stack([p[1] * np.sin(a), -p[1] * np.cos(a), alt], axis=1)
    return g, np.linalg.norm(slots[:, None] - slots[None], axis=2)[np.triu_indices(count, 1)]


def _assert_jacobian(g, p: np.ndarray) -> None:  # type: ignore[no-untyped-def]
    c = g(p)
    for k, step in enumerate([1e-7, 1e-5, 1e-7]):
        e = np.zeros(3)
        e[k] = step
        fd = (g(p + e).values - g(p - e).values) / (2 * step)
        np.testing.assert_allclose(c.jacobian[:, k], fd, rtol=1e-4, atol=1e-6)


def _by_place(count: int, heights: list[float]) -> np.ndarray:
    """Each UAV's height given the heights by arc place (UAV i sits at slot i)."""
    places = np.rint((slot_offsets(count) + 1) * (count - 1) / 2).astype(int)
    return np.asarray(heights, float)[places]


def test_separation_is_kept_in_three_dimensions() -> None:
    """Neighbours along the arc at one height: one row, the neighbours' chord. A swarm stacked
    in layers 25 m apart (UAV at arc place p in layer p mod 4): rows only for the gaps between
    UAVs of one layer (4 apart along the arc), since a pair 25 m apart in height is clear of a
    20 m requirement; its row is then the slots' least 3-D distance less the requirement. Four
    UAVs at 300, 310, 300, 312 m along the arc: the neighbours' row is their least height
    difference's (10 m, the chord must make up √(20² − 10²)), the pair two apart is at one
    height, the outer pair 12 m apart is dominated while chords grow. Jacobians against finite
    differences, at one height and 10 m apart."""
    assert separation_gaps((300.0, 301.0, 302.0), 20.0) == ((1, 1.0),)
    count = 12
    places = np.rint((slot_offsets(count) + 1) * (count - 1) / 2).astype(int)
    alt = 300.0 + 25.0 * (places % 4)
    assert separation_gaps(tuple(alt.tolist()), 20.0) == ((4, 0.0),)
    p = np.array([0.3, 80.0, 0.02])
    g, d = _rows(count, alt, p)
    c = g(p)
    sep = [k for k, n in enumerate(c.names) if n == "separation"]
    assert len(sep) == 1 and c.values[sep[0]] == pytest.approx(d.min() - 20.0, abs=1e-9)
    _assert_jacobian(g, p)
    four = _by_place(4, [300.0, 310.0, 300.0, 312.0])
    assert separation_gaps(tuple(four.tolist()), 20.0) == ((1, 10.0), (2, 0.0))
    assert separation_gaps(tuple(four.tolist()), 20.0, chords_grow=False) == (
        (1, 10.0), (2, 0.0), (3, 12.0))
    q = np.array([0.3, 60.0, 0.0])  # neighbours 12.0 m apart along the arc, 15.6 m in 3-D
    g4, d4 = _rows(4, four, q)
    rows = g4(q)
    sep = np.array([v for v, n in zip(rows.values, rows.names, strict=True) if n == "separation"])
    chord = 2 * 60.0 * np.sin(0.1)
    np.testing.assert_allclose(sep, [chord - np.sqrt(300.0), 2 * 60.0 * np.sin(0.2) - 20.0])
    assert (np.min(sep) < 0) == (d4.min() < 20.0)
    _assert_jacobian(g4, q)


def test_the_link_is_kept_in_three_dimensions() -> None:
    """The outer pair's row is the paper's at one height (``R⁺ − margin − 2R sin α``); an
    inner gap gets a row of its own only if its pair could pass the 96 m limit within the
    bounds (the UAV second along the arc 95 m above the rest: its pairs one and two places
    apart, √(26.8² + 95²) and √(53² + 95²) m at the widest arc; 75 m above: neither); on a
    stack of four 25 m layers the rows are all met exactly when every pair's 3-D distance is
    within the limit, on both sides of it."""
    g, _ = _rows(3, np.full(3, 300.0), np.array([0.4, 100.0, 0.0]))
    c = g(np.array([0.4, 100.0, 0.0]))
    link = [v for v, n in zip(c.values, c.names, strict=True) if n == "comm_radius"]
    assert link == [pytest.approx(96.0 - 200.0 * np.sin(0.4))]
    widest = 2 * 100.0 * np.sin(np.arange(4) * 0.4036 / 3)
    for up, expect in ((95.0, ((1, 95.0), (2, 95.0), (3, 0.0))), (75.0, ((3, 0.0),))):
        alt4 = tuple(_by_place(4, [300.0, 300.0 + up, 300.0, 300.0]).tolist())
        assert link_gaps(alt4, 96.0, widest) == expect
    count = 12
    places = np.rint((slot_offsets(count) + 1) * (count - 1) / 2).astype(int)
    alt = 300.0 + 25.0 * (places % 4)  # 4 layers, 75 m of height
    met = []
    for p in ([0.40, 100.0, 0.0], [0.30, 80.0, 0.1], [0.35, 95.0, -0.1], [0.2, 60.0, 0.0]):
        q = np.array(p)
        g, d = _rows(count, alt, q)
        c = g(q)
        link = np.array([v for v, n in zip(c.values, c.names, strict=True)
                         if n == "comm_radius"])
        assert (link.min() >= 0) == (d.max() <= 96.0), (p, link.min(), d.max())
        met.append(bool(link.min() >= 0))
        _assert_jacobian(g, q)
    assert any(met) and not all(met)


def test_optimiser_returns_case1_for_the_paper() -> None:
    s, cfg = _paper(comm_margin_m=0.0, hfov_margin_rad=0.0)
    opt = FormationOptimizer(cfg, s.radar, 4, 0.1)
    r = opt.solve(np.array([0.0, 0.0, 0.0, 20.0, 0.0]), ALT)
    assert r.feasible
    np.testing.assert_allclose(r.angles_rad, [-math.pi / 6, math.pi / 6, 0.0], atol=1e-4)
    assert r.range_m == pytest.approx(100.0, abs=1e-3)
    assert r.rotation_rad == pytest.approx(0.0, abs=1e-4)


def test_project_margins_keep_the_formation_inside_the_limits() -> None:
    s = load_scenario("scenarios/paper.toml")
    opt = FormationOptimizer(s.formation, s.radar, 4, 0.1)
    x = np.array([0.0, 0.0, 0.0, 20.0, 0.0])
    first = opt.solve(x, ALT)
    # it starts from the configured Case 1 and converges at the configured rates
    step = s.formation.angle_rate_max_radps * 0.1
    assert first.alpha_rad == pytest.approx(math.pi / 6 - step, abs=1e-6)
    for _ in range(30):
        x = predict_track(x, 0.1, 1)[1]
        r = opt.solve(x, ALT)
    assert r.feasible and r.range_m == pytest.approx(100.0)
    assert opt.goal_result(x, ALT).alpha_rad == pytest.approx(r.alpha_rad)
    assert 2 * r.range_m * math.sin(r.alpha_rad) <= 100.0 - s.formation.comm_margin_m + 1e-6
    assert r.alpha_rad <= math.pi / 6 - s.formation.hfov_margin_rad + 1e-6


@pytest.mark.parametrize("index", [0, 1, 2], ids=["O1", "O2", "O3"])
def test_formation_changes_near_each_obstacle(index: int) -> None:
    s, cfg = _paper()
    ob = s.obstacles[index]
    heading = 0.78
    # the target passes 470 m north-west of the obstacle, heading north-east
    normal = np.array([-math.sin(heading), math.cos(heading)])
    xy = np.array(ob.center_xy_m) + 470.0 * normal
    x = np.array([xy[0], xy[1], heading, 20.0, 0.0])
    free = FormationOptimizer(cfg, s.radar, 4, 0.1).solve(x, ALT)
    opt = FormationOptimizer(cfg, s.radar, 4, 0.1, obstacles=list(s.obstacles))
    r = opt.solve(x, ALT)
    assert r.feasible
    refs = reference_states(x, r.alpha_rad, r.range_m, r.rotation_rad, ALT)
    clear = np.hypot(refs[:, 0] - ob.center_xy_m[0], refs[:, 1] - ob.center_xy_m[1]) - ob.radius_m
    free_refs = reference_states(x, free.alpha_rad, free.range_m, free.rotation_rad, ALT)
    free_clear = np.hypot(free_refs[:, 0] - ob.center_xy_m[0],
                          free_refs[:, 1] - ob.center_xy_m[1]) - ob.radius_m
    assert np.min(free_clear) < 0  # the unconstrained formation would cut into it
    assert np.min(clear) >= cfg.obstacle_margin_m - 1e-6
    assert (r.range_m, r.alpha_rad, r.rotation_rad) != pytest.approx(
        (free.range_m, free.alpha_rad, free.rotation_rad))


def test_infeasibility_is_reported() -> None:
    s, cfg = _paper(separation_min_m=150.0)  # neighbours 150 m apart but the link is 100 m
    r = FormationOptimizer(cfg, s.radar, 4, 0.1).solve(np.array([0, 0, 0, 20.0, 0]), ALT)
    assert not r.feasible
    assert r.violations and set(r.violations) <= {"separation", "comm_radius", "hfov"}
    assert r.as_dict()["feasible"] is False


def test_fixed_configuration_bypasses_the_optimiser() -> None:
    s = load_scenario("scenarios/case3.toml")
    opt = FormationOptimizer(s.formation, s.radar, 4, 0.1)
    r = opt.solve(np.array([0, 0, 0, 20.0, 0]), ALT)
    np.testing.assert_allclose(r.angles_rad, [-math.pi / 2, math.pi / 2, 0.0])
    assert r.mode == "fixed" and not r.feasible and "hfov" in r.violations


def test_single_uav_formation() -> None:
    s, cfg = _paper()
    opt = FormationOptimizer(cfg, s.radar, 4, 0.1)
    x = np.array([0, 0, 0, 20.0, 0])
    r = opt.solve(x, ALT[:1])
    assert r.feasible and len(r.angles_rad) == 1
    assert cfg.range_min_m <= r.range_m <= cfg.range_max_m
    # alone, angle information dominates: the optimum is at least as good as the paper's 100 m
    other, _ = opt.evaluate(np.array([0.0, 100.0, 0.0]), x, ALT[:1])
    assert r.fim_logdet >= other - 1e-9


def test_fit_frame_recovers_the_frame_a_formation_flies() -> None:
    from planner.formation import fit_frame

    alt = np.array([300.0, 301.0, 302.0])
    offsets = reference_states(np.zeros(5), 0.45, 90.0, 0.1, alt)[:, :2]
    frame = np.array([12.0, -7.0, 0.3, 20.0, 0.0])
    positions = reference_states(frame, 0.45, 90.0, 0.1, alt)[:, :2]
    fit, rms = fit_frame(positions, offsets)
    np.testing.assert_allclose(fit, frame[:3], atol=1e-9)
    assert rms < 1e-9
    noisy = positions + np.array([[1.0, 0.0], [0.0, -1.0], [-1.0, 1.0]])
    fit, rms = fit_frame(noisy, offsets)
    assert 0.3 < rms < 1.3 and abs(fit[2] - 0.3) < 0.03
    # one UAV fixes no heading: with the heading given, the centre follows from it
    fit, rms = fit_frame(positions[:1], offsets[:1], 0.3)
    np.testing.assert_allclose(fit, frame[:3], atol=1e-9)
    assert rms < 1e-9


def test_a_new_track_starts_from_the_frame_the_swarm_flies() -> None:
    from gcs.pipeline import TrackingPipeline

    s = load_scenario("scenarios/paper.toml")
    pipe = TrackingPipeline(s)
    alt = np.array([u.initial_position_m[2] for u in s.uavs])
    truth = np.array([40.0, 1.0, 0.0, 20.0, 0.0])
    slots = reference_states(truth, s.formation.alpha_rad, s.formation.range_m,
                             s.formation.rotation_rad, alt)
    beliefs = {i: (slots[i], np.eye(5)) for i in range(3)}
    # a new track 3 m off with its heading 0.08 rad off (σ 0.1 rad)
    est = truth + np.array([3.0, -1.0, 0.08, 1.0, 0.0])
    cov = np.diag([9.0, 9.0, 0.01, 1.0, 1e-4])
    frame = pipe._join_frame([0, 1, 2], beliefs, est, cov)
    assert frame is not None
    np.testing.assert_allclose(frame[:3], truth[:3], atol=1e-6)
    np.testing.assert_allclose(frame[3:], est[3:])
    # a swarm out of formation: start from the estimate
    scattered = {i: (slots[i] + np.array([0.0, 30.0 * i, 0, 0, 0]), np.eye(5)) for i in range(3)}
    assert pipe._join_frame([0, 1, 2], scattered, est, cov) is None
    # a frame the estimate rules out (heading 0.5 rad away, σ 0.1): the estimate
    assert pipe._join_frame([0, 1, 2], beliefs, truth + np.array([0, 0, 0.5, 0, 0]),
                            cov) is None


def test_a_restored_track_resumes_the_formation_flown_without_a_reference_jump() -> None:
    """A restarted station: the swarm flies the formation the optimiser had reached (α 0.40
    rad, the configured one 0.52). Started from the configured formation, its references
    left the UAVs' slots by up to 8.7 m for 2 s (to the configured formation, then back at
    the rate limit); resumed from the stored one (``restore_track(..., formation)``, the
    station's ``_restore``) they stay within 0.5 m."""
    from gcs.pipeline import TrackingPipeline
    from planner.models import target_step

    s = load_scenario("scenarios/paper.toml")
    alt = np.array([u.initial_position_m[2] for u in s.uavs])
    flown = np.array([0.40, 100.0, 0.0])
    cov = np.diag([1.0, 1.0, 1e-4, 0.1, 1e-6])
    worst = {}
    for resumed in (False, True):
        truth = np.array([400.0, 20.0, 0.3, 20.0, 0.0])
        pipe = TrackingPipeline(s)
        pipe.restore_track(truth.copy(), cov, 100.0, flown if resumed else None)
        errors = []
        for k in range(80):
            slots = reference_states(truth, *flown, alt)
            out = pipe.plan(100.0 + 0.1 * k, {i: (slots[i].copy(), np.eye(5)) for i in range(3)},
                            0.1)
            errors.append(max(float(np.hypot(*(out.references[i][:2] - slots[i][:2])))
                              for i in range(3)))
            # the estimate kept on the truth (no returns fused): what moves the references
            # is the formation alone
            truth = target_step(truth, 0.1)
            assert pipe.ukf is not None
            pipe.ukf.state[:] = truth
            pipe.filter_t_s = 100.0 + 0.1 * (k + 1)
        worst[resumed] = max(errors)
    assert worst[True] < 0.5
    assert worst[False] > 5.0  # the jump it fixes


def test_smooth_frame_passes_a_steady_turn_and_bounds_the_heading_catch_up() -> None:
    from planner.formation import smooth_frame
    from planner.models import target_step

    # an estimate on a steady turn passes through the filter without lag
    x = np.array([0.0, 0.0, 0.2, 20.0, 0.05])
    frame = x.copy()
    for _ in range(50):
        x = target_step(x, 0.1)
        frame = smooth_frame(frame, x, 0.1, 2.0, 0.02, 0.03, 0.03)
    np.testing.assert_allclose(frame, x, atol=1e-9)
    # a heading 0.1 rad ahead: the unbounded filter closes dt/τ of it per step, the bounded
    # one at most 0.03 rad/s beyond the turn rate (the frame's own prediction)
    ahead = x + np.array([0.0, 0.0, 0.1, 0.0, 0.0])
    pred = target_step(np.concatenate([frame[:3], ahead[3:]]), 0.1)
    free = smooth_frame(frame, ahead, 0.1, 2.0, 0.02, 0.03, 0.0)
    bounded = smooth_frame(frame, ahead, 0.1, 2.0, 0.02, 0.03, 0.03)
    assert free[2] - pred[2] == pytest.approx(0.05 * float(ahead[2] - pred[2]), rel=1e-9)
    assert bounded[2] - pred[2] == pytest.approx(0.003, rel=1e-9)
    np.testing.assert_allclose(bounded[:2], free[:2])
    # a small correction is left as the filter made it
    near = x + np.array([0.0, 0.0, 0.01, 0.0, 0.0])
    np.testing.assert_allclose(smooth_frame(frame, near, 0.1, 2.0, 0.02, 0.03, 0.03),
                               smooth_frame(frame, near, 0.1, 2.0, 0.02, 0.03, 0.0))


def test_slots_keep_a_margin_above_the_minimum_separation() -> None:
    """Issue 16: a formation whose slots were exactly 15.0 m apart (the minimum) flew 14.4 m
    apart. With the spread at its HFOV limit and the range capped at 45 m, neighbours can be
    at most 18 m apart: enough for the 15 m minimum, not for the minimum plus the 5 m margin,
    which the optimiser then reports as a separation violation; with room (60 m), the slots
    it picks are at least 20 m apart."""
    x = np.array([0, 0, 0, 20.0, 0])

    def solve(range_max_m: float, margin_m: float):  # type: ignore[no-untyped-def]
        s, cfg = _paper(range_max_m=range_max_m, range_min_m=30.0, separation_min_m=15.0,
                        separation_margin_m=margin_m)
        opt = FormationOptimizer(cfg, s.radar, 4, 0.1)
        for _ in range(60):  # the rate limits let the configuration move a little per step
            r = opt.solve(x, ALT)
        return r, 2 * r.range_m * math.sin(abs(r.alpha_rad) / 2)  # neighbours: c = −1, 0, +1

    r, gap = solve(45.0, 0.0)
    assert r.feasible and 15.0 <= gap < 20.0
    r, _ = solve(45.0, 5.0)
    assert not r.feasible and "separation" in r.violations
    r, gap = solve(60.0, 5.0)
    assert r.feasible and gap >= 20.0 - 1e-3


@pytest.mark.parametrize("turn", [0.0, 0.05, -0.05, -0.12, 0.12])
def test_slot_bearings_are_the_target_seen_from_slots_flown_through_a_turn(turn: float) -> None:
    """The bearing is checked against the geometry, not its formula: each slot's course from
    two positions of the slot 1 ms apart on the target's turning path, its boresight 90° left
    of that course, the target's direction from the slot against it. Straight, the bearing is
    the slot angle; turning towards the formation (ω < 0), both outer bearings grow."""
    x = np.array([10.0, -20.0, 0.4, 30.0, turn])
    alpha, rng, delta = 0.45, 90.0, 0.05
    offs = slot_offsets(3)
    b, _ = slot_bearings(alpha, rng, delta, offs, x[3], x[4])
    h = 1e-3
    now = reference_states(x, alpha, rng, delta, ALT)
    nxt = reference_states(target_step(x, h), alpha, rng, delta, ALT)
    course = np.arctan2(nxt[:, 1] - now[:, 1], nxt[:, 0] - now[:, 0])
    seen = np.arctan2(x[1] - now[:, 1], x[0] - now[:, 0])
    expected = (seen - course - math.pi / 2 + math.pi) % (2 * math.pi) - math.pi
    np.testing.assert_allclose(b, expected, atol=2e-4)
    a = delta + offs * alpha
    if turn == 0.0:
        np.testing.assert_allclose(b, a, atol=1e-12)
    if turn < 0.0:
        assert abs(b[0]) > abs(a[0]) and abs(b[1]) > abs(a[1])


def test_slot_bearing_jacobian_matches_finite_differences() -> None:
    offs = slot_offsets(3)
    p = np.array([0.4, 80.0, 0.07])
    _, jac = slot_bearings(*p, offs, 25.0, -0.1)
    for k, step in enumerate([1e-7, 1e-5, 1e-7]):
        e = np.zeros(3)
        e[k] = step
        fd = (slot_bearings(*(p + e), offs, 25.0, -0.1)[0]
              - slot_bearings(*(p - e), offs, 25.0, -0.1)[0]) / (2 * step)
        np.testing.assert_allclose(jac[:, k], fd, rtol=1e-6, atol=1e-8)


def test_a_turn_towards_the_formation_narrows_it_to_keep_the_target_in_view() -> None:
    """At 30 m/s in a 0.12 rad/s turn towards its side the formation's optimum keeps every
    slot's bearing inside the half field of view less its margin; straight, the same
    optimiser spreads wider."""
    s = load_scenario("scenarios/paper.toml")
    half = 0.5 * s.radar.hfov_rad - s.formation.hfov_margin_rad
    spreads = {}
    for turn in (0.0, -0.12):
        opt = FormationOptimizer(s.formation, s.radar, 4, 0.1)
        x = np.array([0.0, 0.0, 0.0, 30.0, turn])
        opt.solve(x, ALT)
        r = opt.goal_result(x, ALT)
        assert r.feasible, r.violations
        b, _ = slot_bearings(r.alpha_rad, r.range_m, r.rotation_rad, slot_offsets(3), 30.0, turn)
        assert np.all(np.abs(b) <= half + 1e-6), b
        spreads[turn] = r.alpha_rad
    assert spreads[-0.12] < spreads[0.0] - 0.05


@pytest.mark.parametrize("scenario", ["paper", "paper_obstacles", "stress/gap"])
def test_the_second_start_at_a_lower_rate_gives_the_same_formations(scenario: str) -> None:
    """The default configuration as a second start every 10th solve (and whenever the warm
    start ends infeasible) picks the same configuration, step by step, as running it at every
    solve, and finds no feasible one the other misses: over 40 s of a target turning both
    ways past the scenario's obstacles (the gap's from 600 m before it on its straight route,
    where no formation fits beside it)."""
    s = load_scenario(f"scenarios/{scenario}.toml")
    every, sparse = (FormationOptimizer(s.formation, s.radar, 4, 0.1,
                                        obstacles=list(s.obstacles), default_start_every=k)
                     for k in (1, 10))
    rng = np.random.default_rng(5)
    x = np.array([1400.0 if scenario == "stress/gap" else 0.0, 0.0, 0.0, 20.0, 0.0])
    infeasible = two_starts = 0
    for k in range(400):
        # left and right turns of 10 s; the gap's route is straight past its obstacle
        x[4] = 0.0 if scenario == "stress/gap" else 0.06 * math.sin(2 * math.pi * k / 200)
        x = target_step(x, 0.1)
        estimate = x + rng.normal(0.0, [0.5, 0.5, 0.01, 0.2, 0.002])
        a, b = every.solve(estimate, ALT), sparse.solve(estimate, ALT)
        two_starts += a.iterations > b.iterations
        assert a.feasible == b.feasible
        infeasible += not a.feasible
        if a.feasible:  # an infeasible solve's configuration is a report, not flown
            np.testing.assert_allclose([b.alpha_rad, b.range_m, b.rotation_rad],
                                       [a.alpha_rad, a.range_m, a.rotation_rad], atol=1e-8)
    assert two_starts > 100  # the second start was skipped (where it differs from the first)
    assert (infeasible > 0) == (scenario == "stress/gap")


def _count_slsqp_runs(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """A list whose last entry counts the formation's SLSQP runs (append 0 before a solve)."""
    import planner.formation as formation

    runs: list[int] = []
    real = formation.minimize

    def counted(*args, **kwargs):  # type: ignore[no-untyped-def]
        runs[-1] += 1
        return real(*args, **kwargs)

    monkeypatch.setattr(formation, "minimize", counted)
    return runs


def test_the_second_start_returns_when_the_swarm_or_its_setting_changes(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Between its every-10th solves the default start still runs after a new configuration
    (an operator's PATCH), a new swarm size, or a step planned without a solve (an orbit)."""
    runs = _count_slsqp_runs(monkeypatch)
    s, cfg = _paper()
    opt = FormationOptimizer(cfg, s.radar, 4, 0.1, default_start_every=1000)
    # turning towards the formation's side: the optimum narrows off the default (α_max, R_max, 0)
    x = np.array([0.0, 0.0, 0.0, 20.0, -0.08])

    def starts(alt: np.ndarray = ALT) -> int:
        runs.append(0)
        assert opt.solve(x, alt).feasible
        x[0] += 2.0
        return runs[-1]

    assert starts() == 1  # the first solve starts from the default alone
    assert starts() == 1 and starts() == 1  # then the warm start alone
    opt.cfg = cfg.model_copy(update={"range_max_m": 105.0})
    assert starts() == 2
    assert starts() == 1
    opt.unsolved()
    assert starts() == 2
    assert starts() == 1
    assert starts(ALT[:2]) == 2  # a UAV left


def test_an_infeasible_streak_searches_wide_at_its_start_and_at_the_second_starts_pace(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Where no formation fits (the gap's obstacles beside a straight route) the four spread
    starts and the horizon-only retry run at the first infeasible solve and then every
    ``default_start_every`` solves, the warm and default starts at every one; the first
    feasible solve after the streak ends it."""
    runs = _count_slsqp_runs(monkeypatch)
    s = load_scenario("scenarios/stress/gap.toml")
    opt = FormationOptimizer(s.formation, s.radar, 4, 0.1, obstacles=list(s.obstacles),
                             default_start_every=10)
    x = np.array([1400.0, 0.0, 0.0, 20.0, 0.0])
    seen: list[tuple[bool, int, int]] = []  # feasible, SLSQP runs, streak after
    for _ in range(400):
        x = target_step(x, 0.1)
        runs.append(0)
        r = opt.solve(x, ALT)
        seen.append((r.feasible, runs[-1], opt.infeasible_streak))
    streaks = [k for k, (ok, _, _) in enumerate(seen) if not ok]
    assert len(streaks) > 20
    first = streaks[0]
    assert seen[first][1] >= 6 and seen[first][2] == 1  # the wide search where it is new
    later = [k for k in streaks if k > first and not seen[k - 1][0]]
    narrow = [seen[k][1] for k in later if k % 10]
    assert narrow and max(narrow) <= 2  # the goal and the default start only
    wide = [seen[k][1] for k in later if k % 10 == 0]  # the solve count's pace
    assert wide and min(wide) >= 6
    after = [k for k in range(first, len(seen)) if seen[k][0]]
    if after:
        assert seen[after[0]][2] == 0
