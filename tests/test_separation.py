"""The separation guard (``planner/separation.py``; issue 16: two UAVs 4.9 m and 2.3 m apart,
minimum 15 m). Closed loops of the UAV model under fixed commands, with and without it."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from planner.config import load_scenario
from planner.models import clip_input, uav_step
from planner.separation import guard_separation

pytestmark = pytest.mark.unit

SC = load_scenario("scenarios/paper.toml")
AF = SC.airframe
D_MIN = 15.0


def _fly(states: list[list[float]], commands: list[list[float]], guard: bool,
         seconds: float = 12.0, dt: float = 0.1) -> tuple[float, int]:
    """The smallest pair distance over the flight, and how many steps the guard acted."""
    s = {i: np.array(x, dtype=float) for i, x in enumerate(states)}
    closest, acted = np.inf, 0
    for _ in range(int(round(seconds / dt))):
        c = {i: np.array(commands[i], dtype=float) for i in s}
        if guard:
            changed = guard_separation(s, c, D_MIN, AF)
            c.update(changed)
            acted += bool(changed)
        for i in s:
            s[i] = uav_step(s[i], clip_input(c[i], AF), dt)
        p = np.stack([s[i][:3] for i in sorted(s)])
        d = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(len(s)) * 1e9
        closest = min(closest, float(d.min()))
    return closest, acted


def test_a_head_on_pair_turns_apart_in_time() -> None:
    states = [[0.0, 0.0, 300.0, 0.0, 0.0], [300.0, 0.0, 300.0, 0.0, np.pi]]
    commands = [[25.0, 0.0, 0.0], [25.0, 0.0, 0.0]]
    assert _fly(states, commands, guard=False)[0] < 1.0  # they would meet
    closest, acted = _fly(states, commands, guard=True)
    assert closest >= D_MIN - 0.5 and acted > 0


def test_a_formation_flown_as_planned_is_left_alone() -> None:
    """Neighbours 40 m abeam on parallel tracks (the paper's slots), and a pair already inside
    the minimum that is opening: no command changes."""
    states = [[0.0, y, 300.0, 0.0, 0.3] for y in (-40.0, 0.0, 40.0)]
    commands = [[30.0, 0.0, 0.0]] * 3
    assert guard_separation({i: np.array(s) for i, s in enumerate(states)},
                            {i: np.array(c) for i, c in enumerate(commands)}, D_MIN, AF) == {}
    opening = {0: np.array([0.0, 0.0, 300.0, 0.0, np.pi / 2]),
               1: np.array([0.0, 10.0, 300.0, 0.0, np.pi / 2])}
    assert guard_separation(opening, {0: np.array([20.0, 0.0, 0.0]),
                                      1: np.array([30.0, 0.0, 0.0])}, D_MIN, AF) == {}


def test_random_encounters_keep_the_minimum_and_never_make_things_worse() -> None:
    """200 seeded three-UAV encounters (random places, headings, speeds and turns) that the
    guard can see coming: nobody inside 15 m within 2.5 s (a fixed wing turning at its
    0.4 rad/s limit cannot open a pair faster). Unguarded, many pairs pass inside 15 m;
    guarded, none does (a 0.5 m tolerance for the 0.1 s flight steps), and no case ends
    closer than unguarded."""
    rng = np.random.default_rng(16)
    cases = unguarded_conflicts = 0
    while cases < 200:
        states = [[*rng.uniform(-150, 150, 2), 300 + rng.uniform(-3, 3), 0.0,
                   rng.uniform(-np.pi, np.pi)] for _ in range(3)]
        p = np.array([s[:3] for s in states])
        if (np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(3) * 1e9).min() < 40.0:
            continue
        commands = [[rng.uniform(15, 40), 0.0, rng.uniform(-0.2, 0.2)] for _ in range(3)]
        if _fly(states, commands, guard=False, seconds=2.5)[0] < D_MIN:
            continue  # no time to turn
        free, _ = _fly(states, commands, guard=False)
        kept, _ = _fly(states, commands, guard=True)
        cases += 1
        unguarded_conflicts += free < D_MIN
        assert kept >= D_MIN - 0.5, (states, commands, kept)
        assert kept >= min(free, D_MIN) - 0.5, (states, commands, kept, free)
    assert unguarded_conflicts >= 10  # the cases do test something



def _fly_believed(states: list[list[float]], commands: list[list[float]],
                  errors: np.ndarray, cov: np.ndarray | None,
                  seconds: float = 12.0, dt: float = 0.1) -> float:
    """As :func:`_fly`, guarded, but the guard sees each UAV where its navigation says
    (truth plus a bias ``errors [I, 3]``, as a Gauss–Markov error over its 10 s correlation
    time), with covariance ``cov`` (none: it takes the beliefs as exact). The smallest true
    pair distance over the flight."""
    s = {i: np.array(x, dtype=float) for i, x in enumerate(states)}
    closest = np.inf
    for _ in range(int(round(seconds / dt))):
        c = {i: np.array(commands[i], dtype=float) for i in s}
        believed = {i: s[i] + np.r_[errors[i], 0.0, 0.0] for i in s}
        covs = None if cov is None else {i: cov for i in s}
        c.update(guard_separation(believed, c, D_MIN, AF, covariances=covs))
        for i in s:
            s[i] = uav_step(s[i], clip_input(c[i], AF), dt)
        p = np.stack([s[i][:3] for i in sorted(s)])
        d = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(len(s)) * 1e9
        closest = min(closest, float(d.min()))
    return closest


def test_navigation_error_is_kept_out_of_the_minimum() -> None:
    """The guard sees beliefs, not truth (stress stop-and-go, seed 1: a pair 16.0 m apart by
    its beliefs passed 12.5 m apart). 200 seeded head-on-to-crossing pairs, each belief off by
    a draw of the paper's navigation error (σ 1 m across, 1.5 m up): given the beliefs'
    covariance, no pair passes inside 15 m; taking the beliefs as exact, some do."""
    rng = np.random.default_rng(161)
    cov = np.diag([1.0, 1.0, 2.25])
    worst_exact, worst_cov = np.inf, np.inf
    for _ in range(200):
        a = rng.uniform(-np.pi, np.pi)
        gap = rng.uniform(150.0, 300.0)
        other = np.array([gap * np.cos(a), gap * np.sin(a)])
        # flying at each other, off by up to 0.3 rad: head-on to crossing
        b0 = a + rng.uniform(-0.3, 0.3)
        b1 = a + np.pi + rng.uniform(-0.3, 0.3)
        states = [[0.0, 0.0, 300.0, 0.0, b0], [*other, 300.0 + rng.uniform(-3, 3), 0.0, b1]]
        commands = [[rng.uniform(15, 45), 0.0, 0.0] for _ in range(2)]
        errors = rng.normal(0.0, np.sqrt(np.diag(cov)), (2, 3))
        worst_exact = min(worst_exact, _fly_believed(states, commands, errors, None))
        worst_cov = min(worst_cov, _fly_believed(states, commands, errors, cov))
    assert worst_cov >= D_MIN, worst_cov
    assert worst_exact < D_MIN - 1.0, worst_exact  # the cases do test the covariance


def test_neighbour_slots_are_the_nearest_paths_on_the_solvers_grid() -> None:
    """Straight level flight: each path is ``p + V t`` (closed form); each UAV's slots are
    the others nearest its path, nearest first; with fewer others the rest are unused."""
    from planner.separation import neighbour_slots
    from planner.tracking_problem import FAR_AWAY_M, N_NEIGHBOURS

    means = np.array([[0.0, 0.0, 300.0, 0.0, 0.0], [0.0, 30.0, 300.0, 0.0, 0.0],
                      [0.0, -50.0, 300.0, 0.0, 0.0], [0.0, 200.0, 300.0, 0.0, 0.0],
                      [0.0, 100.0, 300.0, 0.0, np.pi / 2]])
    inputs = np.tile([20.0, 0.0, 0.0], (5, 4, 1))
    slots = neighbour_slots(means, inputs, 0.1, 20.0)
    assert slots.shape == (5, 5, N_NEIGHBOURS, 4)
    t = 0.1 * np.arange(5)
    # UAV 0: UAV 1 (30 m), UAV 2 (50 m), then UAV 4 (100 m, flying north, away)
    np.testing.assert_allclose(slots[0, :, 0, :2], np.stack([20.0 * t, np.full(5, 30.0)], 1))
    np.testing.assert_allclose(slots[0, :, 1, :2], np.stack([20.0 * t, np.full(5, -50.0)], 1))
    np.testing.assert_allclose(slots[0, :, 2, :2], np.stack([np.zeros(5), 100.0 + 20.0 * t],
                                                            1), atol=1e-12)
    assert np.all(slots[..., 3] == 20.0)
    two = neighbour_slots(means[:2], inputs[:2], 0.1, 20.0)
    np.testing.assert_allclose(two[1, :, 0, 1], np.zeros(5))  # UAV 1's one neighbour: UAV 0
    assert np.all(two[:, :, 1:, :3] == FAR_AWAY_M) and np.all(two[:, :, 1:, 3] == 0.0)
    alone = neighbour_slots(means[:1], inputs[:1], 0.1, 20.0)
    assert np.all(alone[..., 3] == 0.0)


def _fly_noisy(states: list[list[float]], seconds: float = 12.0, dt: float = 0.1,
               seed: int = 0) -> float:
    """Every UAV commanded straight on at 20 m/s, guarded on beliefs off by a Gauss–Markov
    navigation error (σ 1 m across, 1.5 m up, 10 s) with that covariance, the guard keeping
    the escapes it holds (``held``), flown in 0.01 s steps: the smallest true pair distance."""
    rng = np.random.default_rng(seed)
    s = np.array(states, dtype=float)
    n = len(s)
    sd = np.array([1.0, 1.0, 1.5, 0.0, 0.0])
    err = rng.normal(size=(n, 5)) * sd
    decay = np.exp(-dt / 10.0)
    cov = {i: np.diag(sd**2) for i in range(n)}
    held: dict[int, np.ndarray] = {}
    closest = np.inf
    for _ in range(int(round(seconds / dt))):
        err = err * decay + np.sqrt(1.0 - decay**2) * rng.normal(size=(n, 5)) * sd
        c = {i: np.array([20.0, 0.0, 0.0]) for i in range(n)}
        changed = guard_separation({i: s[i] + err[i] for i in range(n)}, c, D_MIN, AF,
                                   covariances=cov, margin_cap_m=0.8 * D_MIN, held=held)
        held = {i: clip_input(u, AF) for i, u in changed.items()}
        c.update(held)
        u = np.stack([c[i] for i in range(n)])
        for _ in range(10):
            s = uav_step(s, u, dt / 10)
            d = np.linalg.norm(s[:, None, :3] - s[None, :, :3], axis=2) + np.eye(n) * 1e9
            closest = min(closest, float(d.min()))
    return closest


def test_close_meetings_of_many_uavs_keep_the_minimum() -> None:
    """Three to six UAVs 40–80 m from a common point, flying at it (the hostile sweep's
    head-on starts: 5.8–11.8 m apart when the guard resolved one pair at a time, from the
    commands afresh each step): guarded jointly (each conflicted UAV's best answer to the
    others' until none changes, from the escapes held and from all turning right at V_min),
    on navigation beliefs, no pair passes inside 15 m."""
    rng = np.random.default_rng(1616)
    starts = [
        [[-30.0, 0.0, 300.0, 0.0, 0.0], [30.0, 0.0, 301.0, 0.0, np.pi],
         [0.0, -50.0, 302.0, 0.0, np.pi / 2]],
        [[-30.0, 0.0, 300.0, 0.0, 0.0], [30.0, 0.0, 300.0, 0.0, np.pi],
         [0.0, -30.0, 300.0, 0.0, np.pi / 2], [0.0, 30.0, 300.0, 0.0, -np.pi / 2]],
    ]
    while len(starts) < 14:
        n, r = int(rng.integers(3, 7)), rng.uniform(40.0, 80.0)
        a = rng.uniform(0.0, 2 * np.pi, n)
        p = np.c_[r * np.cos(a), r * np.sin(a)]
        if (np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(n) * 1e9).min() < 25.0:
            continue
        starts.append([[*p[k], 300.0 + rng.uniform(-2, 2), 0.0,
                        a[k] + np.pi + rng.normal(0.0, 0.2)] for k in range(n)])
    worst = min(_fly_noisy(st, seed=k) for k, st in enumerate(starts))
    assert worst >= D_MIN, worst


BAND = (240.0, 360.0)


def _fly_in_band(states: list[list[float]], command: Callable[[int, int], list[float]],
                 band: tuple[float, float] | None, plan: bool = True,
                 seconds: float = 10.0, dt: float = 0.1) -> tuple[float, float, float]:
    """As :func:`_fly`, the guard keeping the escapes it holds, given the altitude band (none:
    no vertical escapes) and, with ``plan``, the way out its last check counted on; each
    UAV's nominal pitch rate holds 300 m, as CILQG and the envelope do. The smallest pair
    distance and the lowest and highest altitudes flown."""
    s = {i: np.array(x, dtype=float) for i, x in enumerate(states)}
    held: dict[int, np.ndarray] = {}
    planned: dict[int, np.ndarray] = {}
    closest, low, high = np.inf, np.inf, -np.inf
    for k in range(int(round(seconds / dt))):
        c = {i: np.array(command(i, k), dtype=float) for i in s}
        for i in s:
            c[i][1] = np.clip(-(s[i][3] + 0.02 * (s[i][2] - 300.0)) / 0.5, -0.2, 0.2)
        plan_out: dict[int, np.ndarray] | None = {} if plan else None
        changed = guard_separation(s, c, D_MIN, AF, held=held, altitude_band_m=band,
                                   planned=planned, plan_out=plan_out)
        held = {i: clip_input(u, AF) for i, u in changed.items()}
        planned = plan_out or {}
        c.update(held)
        for i in s:
            s[i] = uav_step(s[i], clip_input(c[i], AF), dt)
        p = np.stack([s[i][:3] for i in sorted(s)])
        d = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(len(s)) * 1e9
        closest = min(closest, float(d.min()))
        low, high = min(low, float(p[:, 2].min())), max(high, float(p[:, 2].max()))
    return closest, low, high


@pytest.mark.parametrize("speed_mps, dy_m", [(25.5, 0.79), (19.88, -0.95)])
def test_a_pair_too_close_to_turn_apart_opens_in_height_inside_the_band(
        speed_mps: float, dy_m: float) -> None:
    """Head-on 40 m apart: turning alone, the pair passes 14.0 / 14.2 m apart; with the band
    the guard may climb one and descend the other at the pitch-rate limit (a TCAS-style
    vertical escape), and they pass outside 15 m, inside the band."""
    states = [[0.0, 0.0, 300.0, 0.0, 0.0], [40.1, dy_m, 300.9, 0.0, np.pi]]

    def straight(i: int, k: int) -> list[float]:
        return [speed_mps, 0.0, 0.0]

    turned, _, _ = _fly_in_band(states, straight, None)
    assert turned < D_MIN
    closest, low, high = _fly_in_band(states, straight, BAND)
    assert closest >= D_MIN and BAND[0] <= low and high <= BAND[1]


def test_no_escape_climbs_out_of_the_band() -> None:
    """The same meeting 2 m under the band's top: the guard never climbs a UAV above it."""
    states = [[0.0, 0.0, 358.0, 0.0, 0.0], [40.1, 0.79, 358.9, 0.0, np.pi]]
    band = (240.0, 360.0)

    def level(i: int, k: int) -> list[float]:
        return [25.5, 0.0, 0.0]

    s = {i: np.array(x, dtype=float) for i, x in enumerate(states)}
    held: dict[int, np.ndarray] = {}
    for _ in range(60):
        c = {i: np.array(level(i, 0)) for i in s}
        held = {i: clip_input(u, AF) for i, u in
                guard_separation(s, c, D_MIN, AF, held=held, altitude_band_m=band).items()}
        c.update(held)
        for i in s:
            s[i] = uav_step(s[i], clip_input(c[i], AF), 0.1)
            assert s[i][2] <= band[1] + 1e-9


def test_no_escape_turns_into_a_wall_when_every_uav_is_in_conflict() -> None:
    """A head-on pair, a wall where the first UAV's right turn goes. With both UAVs in the
    conflict no clearance is left to the UAVs outside it, and a wall's penalty taken on that
    empty minimum was lost: the guard turned the first UAV right at V_min, into the wall."""
    from planner.separation import _enters, predict_positions

    means = {0: np.array([0.0, 0.0, 300.0, 0.0, 0.0]),
             1: np.array([50.0, 0.0, 300.0, 0.0, np.pi])}
    commands = {0: np.array([25.0, 0.0, 0.0]), 1: np.array([25.0, 0.0, 0.0])}
    wall = np.array([[20.0, -25.0, 15.0]])
    changed = guard_separation(means, commands, D_MIN, AF, obstacles=wall)
    assert changed
    for i, u in changed.items():
        path = predict_positions(means[i][None], u[None], AF.pitch_limit_rad)
        assert not _enters(path, wall)[0], (i, u)


def _ring(rng: np.random.Generator) -> list[list[float]] | None:
    n, r = int(rng.integers(3, 6)), rng.uniform(40, 80)
    a = np.sort(rng.uniform(0, 2 * np.pi, n))
    p = np.c_[r * np.cos(a), r * np.sin(a)]
    if (np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(n) * 1e9).min() < 25:
        return None
    return [[*p[j], 300 + rng.uniform(-2, 2), 0.0, a[j] + np.pi + rng.normal(0, 0.2)]
            for j in range(n)]


def test_the_way_out_counted_on_is_kept_when_the_commands_jump() -> None:
    """Three to five UAVs 40–80 m from a point, flying at it under commands that jump every
    step (speeds 10–45 m/s, turns ±0.4 rad/s: a chattering solver). The guard lets a command
    through while a way out remains after one more step of it; that way out is offered again
    the next step (a backup-set filter's recursive feasibility). Without it, the next step's
    search from the commands and from the roundabout missed a joint escape (14.97 m); with
    it, no pair passes inside 15 m."""
    rng = np.random.default_rng(1)
    worst_plan, worst_none = np.inf, np.inf
    cases = 0
    while cases < 12:
        states = _ring(rng)
        if states is None:
            continue
        table = rng.uniform([10, -0.05, -0.4], [45, 0.05, 0.4], (200, len(states), 3))

        def jumping(i: int, k: int, t: np.ndarray = table) -> list[float]:
            return list(t[k, i])

        cases += 1
        worst_plan = min(worst_plan, _fly_in_band(states, jumping, BAND)[0])
        worst_none = min(worst_none, _fly_in_band(states, jumping, BAND, plan=False)[0])
    assert worst_plan >= D_MIN, worst_plan
    assert worst_none < D_MIN, worst_none  # the cases do test the plan


def test_predicted_positions_are_the_stepwise_arcs() -> None:
    """The closed form over the steps (``predict_positions``) against ``arc_step`` flown step
    by step: pitches inside and outside the limit, pitch rates toward and away from it."""
    from planner.models import arc_step
    from planner.separation import predict_positions

    rng = np.random.default_rng(5)
    lim = AF.pitch_limit_rad
    s = rng.normal(size=(40, 5)) * [40.0, 40.0, 10.0, lim, 2.0]
    s[:4, 3] = [1.5 * lim, -1.5 * lim, lim, -lim]  # outside (a belief may be) and at the limit
    u = rng.normal(size=(40, 3)) * [8.0, AF.pitch_rate_limit_radps, AF.yaw_rate_limit_radps]
    u[:4, 1] = [-AF.pitch_rate_limit_radps, AF.pitch_rate_limit_radps, 0.01, -0.01]
    for horizon_s, step_s in ((3.0, 0.25), (2.75, 0.25), (8.0, 0.5)):
        ref, x = [s[:, :3]], s
        for _ in range(int(round(horizon_s / step_s))):
            x = arc_step(x, u, step_s, lim)
            ref.append(x[:, :3])
        np.testing.assert_allclose(predict_positions(s, u, lim, horizon_s, step_s),
                                   np.stack(ref), rtol=0.0, atol=1e-9)
    one = predict_positions(np.broadcast_to(s[0], (7, 5)), u[:7], lim)
    assert one.shape == (13, 7, 3) and np.all(one[0] == s[0, :3])
    assert predict_positions(s, u, lim, 0.0).shape == (1, 40, 3)


def test_clearance_is_the_closest_point_of_each_segment_less_the_margin() -> None:
    """``_clearance`` against the definition evaluated pair by pair and segment by segment:
    the closest point of the straight relative motion, ``σ² = eᵀ C e`` there, the margin
    capped and the requirement at most the distance now."""
    from planner.separation import MODEL_BUFFER_M, SLACK_M, _clearance

    rng = np.random.default_rng(8)
    k1, ca, cb = 9, 4, 3
    pa = rng.normal(size=(k1, ca, 1, 3)) * 25.0
    pb = rng.normal(size=(k1, 1, cb, 3)) * 25.0
    pb[:, 0, 0] = pa[:, 0, 0] + [3.0, 0.0, 0.0]  # a pair inside the minimum now
    root = rng.normal(size=(cb, 3, 3))
    cov = root @ root.transpose(0, 2, 1)
    d_min, conf, cap = 15.0, 3.0, 9.0
    got = _clearance(pa, pb, cov, d_min, conf, 0, cap)
    assert got.shape == (ca, cb)
    for i in range(ca):
        for j in range(cb):
            g = pb[:, 0, j] - pa[:, i, 0]
            d0 = float(np.linalg.norm(g[0])) - SLACK_M
            worst = np.inf
            for n in range(k1 - 1):
                dg = g[n + 1] - g[n]
                t = min(max(-float(g[n] @ dg) / max(float(dg @ dg), 1e-12), 0.0), 1.0)
                e = g[n] + t * dg
                d = float(np.linalg.norm(e))
                sigma = np.sqrt(max(float(e @ cov[j] @ e), 0.0)) / max(d, 1e-9)
                need = min(d_min + min(conf * sigma + MODEL_BUFFER_M, cap), d0)
                worst = min(worst, d - need)
            assert got[i, j] == pytest.approx(worst, abs=1e-9)
