"""Standoff orbits (``planner/standoff.py``; issue 16): the FIM against finite differences of
the radar model, the mode's hysteresis, the plan's bounds and the references' geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.config import AirframeConfig, load_scenario
from planner.models import radar_measurement
from planner.standoff import (
    ENTER_DWELL_S,
    ENTER_MARGIN_MPS,
    EXIT_DWELL_S,
    EXIT_MARGIN_MPS,
    TURN_FRACTION,
    OrbitPlan,
    arc_keeps_view,
    arc_spacing,
    exit_margin_mps,
    orbit_fim_logdet,
    orbit_fim_logdets,
    orbit_needs_arc,
    orbit_references,
    past_margin_for,
    plan_orbit,
    spread_phases,
    standoff_wanted,
)

pytestmark = pytest.mark.unit

SC = load_scenario("scenarios/stress/parked.toml")
ALT = np.array([300.0, 301.0, 302.0])


def test_the_orbit_fim_is_the_radar_models_by_finite_differences() -> None:
    """``Σ Hᵀ Σ_n⁻¹ H`` with ``H = ∂h/∂(x, y)`` of :func:`radar_measurement` by central
    differences, UAVs evenly spaced on the circle (level, any heading: the body frame's yaw
    shifts the azimuth, not its derivative), against the closed form, for several radii."""
    radar = SC.radar
    weights = np.diag([1 / radar.range_var_m2, 1 / radar.angle_var_rad2,
                       1 / radar.angle_var_rad2])
    radii = np.array([30.0, 55.0, 91.0])
    for radius, closed in zip(radii, orbit_fim_logdets(radii, ALT, radar), strict=True):
        fim = np.zeros((2, 2))
        for i, h in enumerate(ALT):
            psi = 2 * math.pi * i / len(ALT) + 0.3
            uav = np.array([radius * math.cos(psi), radius * math.sin(psi), h, 0.0, psi + 1.0])
            jac = np.zeros((3, 2))
            for k in range(2):
                dx = np.zeros(2)
                dx[k] = 1e-4
                diff = radar_measurement(uav, dx) - radar_measurement(uav, -dx)
                diff[1] = (diff[1] + math.pi) % (2 * math.pi) - math.pi
                jac[:, k] = diff / 2e-4
            fim += jac.T @ weights @ jac
        assert closed == pytest.approx(math.log(np.linalg.det(fim)), rel=1e-5)


def test_standoff_has_hysteresis_about_the_minimum_speed() -> None:
    a = SC.airframe  # V_min 10 m/s: enter below 11, leave above 13
    assert standoff_wanted(10.5, False, a) and not standoff_wanted(11.5, False, a)
    assert standoff_wanted(12.5, True, a) and not standoff_wanted(13.5, True, a)
    assert standoff_wanted(-3.0, False, a)  # a speed estimate of either sign


def _modes(speeds: list[float], active: bool, a: AirframeConfig, dt_s: float) -> list[bool]:
    """The mode after each step, as gcs/pipeline.py drives it."""
    past_s, modes = 0.0, []
    for v in speeds:
        past_s = past_margin_for(past_s, v, active, dt_s, a, dt_s)
        wanted = standoff_wanted(v, active, a, past_s)
        if wanted != active:
            active, past_s = wanted, 0.0
        modes.append(active)
    return modes


def test_an_orbit_is_left_only_after_the_dwell() -> None:
    """The estimate of a 12 m/s target crossed 13 m/s for a moment and the swarm left its
    orbit (tests/test_fence_hold.py, 5 s with the target in no field of view)."""
    a = load_scenario("scenarios/stress/slow_12.toml").airframe
    speeds = [12.0] * 5 + [13.5] * 23 + [12.5] + [13.5] * 24 + [14.0]
    orbiting = _modes(speeds, True, a, 0.125)
    # 23 fast steps (2.875 s), a slow one resets, 24 fast: left at the 24th, 3 s
    assert orbiting.index(False) == 5 + 23 + 1 + 23 and not any(orbiting[5 + 23 + 1 + 23:])
    assert past_margin_for(5.0, 14.0, False, 0.1, a, 0.1) == 0.0  # in abeam, fast is no change
    assert not standoff_wanted(13.5, True, a)  # no dwell given: the margin alone


def test_an_orbit_that_breaks_a_constraint_is_left_nearer_the_entry_margin() -> None:
    """An orbit about a 12 m/s target is wider than the link (no arc keeps the view there):
    it is left once the speed has stayed 0.5 m/s above the entry margin for the exit's
    dwell, 11.5 m/s with V_min 10, where a flyable orbit is kept to 13 m/s."""
    a = load_scenario("scenarios/stress/slow_12.toml").airframe
    assert exit_margin_mps(True) == EXIT_MARGIN_MPS
    assert ENTER_MARGIN_MPS < exit_margin_mps(False) < EXIT_MARGIN_MPS
    assert standoff_wanted(12.0, True, a, EXIT_DWELL_S, orbit_feasible=True)
    assert not standoff_wanted(12.0, True, a, EXIT_DWELL_S, orbit_feasible=False)
    assert standoff_wanted(12.0, True, a, EXIT_DWELL_S - 0.01, orbit_feasible=False)
    assert standoff_wanted(11.4, True, a, None, orbit_feasible=False)
    assert past_margin_for(1.0, 12.0, True, 0.1, a, 0.1, orbit_feasible=False) == (
        pytest.approx(1.1))
    assert past_margin_for(1.0, 12.0, True, 0.1, a, 0.1, orbit_feasible=True) == 0.0
    assert past_margin_for(1.0, 11.4, True, 0.1, a, 0.1, orbit_feasible=False) == 0.0


def test_an_orbit_is_entered_only_after_the_dwell() -> None:
    """slow_12 seed 2 (tracker speed walk 0.5 m/s² in the abeam formation): a 12 m/s target's
    estimate under 11 m/s for 0.3 s put the swarm on an orbit it then flew for 188 s (a
    moving target's orbit wider than the link); a target that slows for good is orbited
    0.5 s after it passes the entry margin."""
    a = load_scenario("scenarios/stress/slow_12.toml").airframe
    dip = [12.0] * 5 + [10.9] * 3 + [12.0] * 5 + [10.8] * 3 + [12.0] * 5
    assert not any(_modes(dip, False, a, 0.125))
    slowing = _modes([12.0] * 5 + [9.0] * 20, False, a, 0.125)
    assert slowing.index(True) == 5 + 3 and all(slowing[5 + 3:])
    assert standoff_wanted(10.5, False, a, ENTER_DWELL_S)
    assert not standoff_wanted(10.5, False, a, ENTER_DWELL_S - 0.01)
    # ten steps of 0.05 s are the 0.5 s (their float sum falls short of it by round-off)
    assert _modes([9.0] * 10, False, a, 0.05)[-1] and not _modes([9.0] * 9, False, a, 0.05)[-1]


def test_a_late_step_is_one_nominal_step_of_the_dwell() -> None:
    """Review: in real time a step's ``dt`` is the time since the last one, so a single
    estimate after a 0.6 s stall would have been a whole dwell and started an orbit."""
    a = load_scenario("scenarios/stress/slow_12.toml").airframe
    assert past_margin_for(0.0, 10.5, False, 0.6, a, 0.1) == pytest.approx(0.1)
    assert not standoff_wanted(10.5, False, a, past_margin_for(0.0, 10.5, False, 0.6, a, 0.1))
    assert past_margin_for(0.2, 10.5, False, 0.05, a, 0.1) == pytest.approx(0.25)


def test_a_plan_keeps_its_bounds_and_its_slots() -> None:
    f, a = SC.formation, SC.airframe
    centre = np.array([100.0, -50.0, 0.0, 0.0, 0.0])
    angles = np.array([0.1, 0.1 + 2.1, 0.1 - 2.1])  # near an even spread, out of id order
    positions = centre[:2] + 60.0 * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    plan = plan_orbit(centre, positions, ALT, 5.0, a, f, SC.radar, [])
    assert plan.feasible and plan.violations == ()
    r, w = plan.radius_m, plan.rate_radps * plan.radius_m
    chord = 2 * r * math.sin(math.pi / 3)
    assert chord <= f.comm_radius_m - f.comm_margin_m + 1e-6
    assert chord >= f.separation_min_m + f.separation_margin_m - 1e-6
    assert w >= a.speed_min_mps + 1.0 - 1e-9
    assert plan.rate_radps <= TURN_FRACTION * a.yaw_rate_limit_radps + 1e-9
    # slots follow the order the UAVs stand in counter-clockwise; each is nearest its own
    phases = plan.phases(5.0, 3)
    gap = np.abs((phases - angles + math.pi) % (2 * math.pi) - math.pi)
    assert np.all(gap < 0.1)
    assert sorted(plan.slots) == [0, 1, 2] and plan.slots[0] == 1  # angle 0.1: the middle
    # a target at 8 m/s needs a wider orbit than the link allows: flown, and said
    moving = plan_orbit(centre + np.array([0, 0, 0, 8.0, 0]), positions, ALT, 5.0, a, f,
                        SC.radar, [])
    assert not moving.feasible and "comm_radius" in moving.violations
    w = moving.rate_radps * moving.radius_m
    assert moving.rate_radps * w / (w - 8.0) <= TURN_FRACTION * a.yaw_rate_limit_radps + 1e-6


def test_references_circle_the_target_at_the_orbit_speed() -> None:
    a, f = SC.airframe, SC.formation
    centre = np.array([0.0, 0.0, 0.0, 0.0, 0.0])
    positions = 55.0 * np.array([[1.0, 0.0], [-0.5, 0.866], [-0.5, -0.866]])
    plan = plan_orbit(centre, positions, ALT, 0.0, a, f, SC.radar, [])
    track = np.tile(centre, (5, 1))
    states, inputs = orbit_references(track, 0.0, 0.1, plan, plan.radius_m, ALT, positions)
    dist = np.hypot(states[..., 0], states[..., 1])
    np.testing.assert_allclose(dist, plan.radius_m, rtol=1e-9)
    np.testing.assert_allclose(states[..., 2], np.broadcast_to(ALT, dist.shape))
    np.testing.assert_allclose(inputs[..., 0], plan.rate_radps * plan.radius_m, rtol=1e-9)
    np.testing.assert_allclose(inputs[..., 2], plan.rate_radps, rtol=1e-6)
    # counter-clockwise: the heading is the radial angle + π/2, the radar (left) looks inward
    radial = np.arctan2(states[..., 1], states[..., 0])
    off = (states[..., 4] - radial - math.pi / 2 + math.pi) % (2 * math.pi) - math.pi
    np.testing.assert_allclose(off, 0.0, atol=1e-9)


def test_spread_phases_opens_every_short_gap_and_moves_nothing_else() -> None:
    """A cluster of four within 0.1 rad and a fifth far off, 0.8 rad apart wanted: every
    cyclic gap ends ≥ 0.8 rad, the cluster's order kept, its centre where it was, the fifth
    not moved; angles already apart are returned as they came; six at one angle with the
    even spread's 2π/6 come out evenly spread (to 1 mrad: a relaxation, 0.04 m at 35 m)."""
    psi = np.array([0.0, 0.03, 0.07, 0.1, 3.5])
    out = spread_phases(psi, 0.8)
    ordered = np.sort(np.mod(out, 2 * math.pi))
    gaps = np.diff(np.append(ordered, ordered[0] + 2 * math.pi))
    assert np.all(gaps >= 0.8 - 1e-6)
    assert np.all(np.diff(out[:4]) > 0) and np.mean(out[:4]) == pytest.approx(np.mean(psi[:4]))
    assert out[4] == psi[4]
    apart = np.array([0.0, 1.0, 2.0, 4.0])
    np.testing.assert_array_equal(spread_phases(apart, 0.9), apart)
    even = np.sort(np.mod(spread_phases(np.zeros(6) + 1e-3 * np.arange(6), math.pi / 3),
                          2 * math.pi))
    np.testing.assert_allclose(np.diff(even), math.pi / 3, atol=1e-3)  # relaxed, not exact


def test_joining_references_keep_their_uavs_apart() -> None:
    """Two UAVs 0.7 rad apart about a parked target, 150 and 60 m out, whose slots lie the
    other way round (the far one's ahead: joining from outside, it fell behind): each is led
    0.35 rad from its own angle towards its slot, so both were led to one point of the
    circle (six parked UAVs, 30 m minimum: references 3.6 m apart). With ``apart_m`` their
    references stand that far apart along the whole horizon, on the circle, and the third
    UAV's stay where they were."""
    plan = OrbitPlan(40.0, 0.3, 0.0, 0.0, (1, 0, 2), True)  # slots at 2π/3, 0, 4π/3
    positions = np.array([[150.0, 0.0], [60.0 * math.cos(0.7), 60.0 * math.sin(0.7)],
                          [-40.0, -30.0]])
    track = np.tile(np.zeros(5), (5, 1))
    apart = SC.formation.separation_min_m + SC.formation.separation_margin_m
    near, _ = orbit_references(track, 0.0, 0.1, plan, 40.0, ALT, positions)
    assert np.linalg.norm(near[0, 0, :2] - near[0, 1, :2]) < 5.0  # the old failure
    states, _ = orbit_references(track, 0.0, 0.1, plan, 40.0, ALT, positions, apart)
    d01 = np.linalg.norm(states[:, 0, :2] - states[:, 1, :2], axis=1)
    assert np.all(d01 >= apart - 0.05)
    np.testing.assert_allclose(states[:, 2], near[:, 2])
    np.testing.assert_allclose(np.hypot(states[..., 0], states[..., 1]), 40.0)


def test_a_moving_target_is_orbited_on_a_compact_arc_within_the_link() -> None:
    """8 m/s needs a 91 m orbit, an even spread's chords 158 m against the 96 m link: with
    ``arc`` the UAVs close up into an arc of it, the outer pair at the link, neighbours
    apart, the turn bound kept; eight UAVs cannot both keep the link and stand apart on an
    arc, and fly the even spread, the link reported."""
    f, a = SC.formation, SC.airframe
    link = f.comm_radius_m - f.comm_margin_m
    target = np.array([0.0, 0.0, 0.0, 8.0, 0.0])
    positions = 95.0 * np.array([[np.cos(t), np.sin(t)] for t in (-2.0, -1.5, -1.0)])
    assert orbit_needs_arc(8.0, 3, a, f) and not orbit_needs_arc(2.0, 3, a, f)
    even = plan_orbit(target, positions, ALT, 0.0, a, f, SC.radar, [])
    assert not even.feasible and even.spacing_rad is None
    plan = plan_orbit(target, positions, ALT, 0.0, a, f, SC.radar, [], arc=True)
    assert plan.feasible and plan.violations == () and plan.spacing_rad is not None
    r, spacing = plan.radius_m, plan.spacing(3)
    assert spacing == pytest.approx(arc_spacing(r, 3, link))
    phases = plan.phases(0.0, 3)
    chords = [2 * r * abs(math.sin((phases[i] - phases[j]) / 2))
              for i in range(3) for j in range(i)]
    assert max(chords) == pytest.approx(link)
    assert min(chords) >= f.separation_min_m + f.separation_margin_m
    w = plan.rate_radps * r
    assert plan.rate_radps * w / (w - 8.0) <= TURN_FRACTION * a.yaw_rate_limit_radps + 1e-6
    # the most informative arc: against a fine grid of the same criterion
    radii = np.linspace(91.0, f.range_max_m, 400)
    fine = [orbit_fim_logdet(x, ALT, SC.radar, arc_spacing(x, 3, link)) for x in radii]
    assert orbit_fim_logdet(r, ALT, SC.radar, spacing) >= max(fine) - 0.02
    # the UAVs stand 0.5 rad apart: the arc starts at the first of them, each near its slot
    assert plan.slots == (0, 1, 2)
    gap = np.abs((phases - np.array([-2.0, -1.5, -1.0]) + math.pi) % (2 * math.pi) - math.pi)
    assert np.all(gap < 0.1)
    at8 = 90.0 * np.stack([np.cos(np.arange(8) * math.pi / 4),
                           np.sin(np.arange(8) * math.pi / 4)], axis=1)
    crowd = plan_orbit(target, at8, np.full(8, 300.0), 0.0, a, f, SC.radar, [], arc=True)
    assert crowd.spacing_rad is None and "comm_radius" in crowd.violations


def test_an_arc_is_only_flown_where_its_crab_keeps_the_target_in_view() -> None:
    """On an arc every UAV crabs alike, ``asin(V_t / W)``: 0.43 rad at 8 m/s (W = 19 m/s)
    keeps the target inside the 0.52 rad half-width; at 12 m/s (W = 24) the crab is the
    half-width itself."""
    a = SC.airframe
    assert math.asin(8.0 / 19.0) < SC.radar.hfov_rad / 2
    assert arc_keeps_view(8.0, a, SC.radar) and arc_keeps_view(10.0, a, SC.radar)
    assert not arc_keeps_view(12.0, a, SC.radar)


def test_the_station_takes_an_arc_on_entry_or_after_a_dwell_never_in_the_fences_hold() -> None:
    """``TrackingPipeline._arc_allowed``: entering the orbit of an 8 m/s target, an arc; from
    an even spread only after ARC_DWELL_S of speeds that ask for one (a parked target's
    estimate spiked to 7 m/s for 3 s); kept with hysteresis; never in the fence's hold, nor
    where the arc would crab out of view (12 m/s)."""
    from dataclasses import replace

    from gcs.pipeline import TrackingPipeline
    from planner.standoff import ARC_DWELL_S, ARC_HYSTERESIS_M, OrbitPlan

    pipeline = TrackingPipeline(load_scenario("scenarios/stress/stop_and_go.toml"))
    dt = pipeline.scenario.control.dt_s
    pipeline.target_speed_memory_mps = 8.0
    assert pipeline._arc_allowed(8.0, 3, dt, entering=True) == (True, 0.0)
    assert pipeline._arc_allowed(2.0, 3, dt, entering=True) == (False, 0.0)
    even = OrbitPlan(55.0, 0.2, 0.0, 0.0, (0, 1, 2), True)
    pipeline.orbit, pipeline.arc_need_s = even, 0.0
    steps = round(ARC_DWELL_S / dt)
    asked = [pipeline._arc_allowed(8.0, 3, dt, entering=False)[0] for _ in range(steps)]
    assert not any(asked[:-1]) and asked[-1]
    assert pipeline._arc_allowed(2.0, 3, dt, entering=False) == (False, 0.0)  # dwell reset
    assert pipeline.arc_need_s == 0.0
    pipeline.orbit = replace(even, spacing_rad=0.5)
    assert pipeline._arc_allowed(2.0, 3, dt, entering=False) == (True, ARC_HYSTERESIS_M)
    pipeline.fence_hold = True
    assert pipeline._arc_allowed(8.0, 3, dt, entering=True) == (False, 0.0)
    pipeline.fence_hold, pipeline.target_speed_memory_mps = False, 12.0
    assert pipeline._arc_allowed(12.0, 3, dt, entering=True) == (False, 0.0)
