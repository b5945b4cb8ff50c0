"""The target UKF's UAV motion states: each UAV's true position flown by its model, the
believed position a measurement of truth plus navigation error (planner.target_ukf)."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from scipy.stats import chi2

from planner.config import Scenario, load_scenario
from planner.formation import reference_states
from planner.models import navigation_covariance, radar_measurement, uav_step
from planner.target_ukf import RadarObservation, TargetUKF
from vehicle_sim.truth import (
    NavigationError,
    TargetTruth,
    UavStreams,
    UavTruth,
    sample_radar,
    target_rng,
)

pytestmark = pytest.mark.unit

DT = 0.1


def _scenario(coupling: bool) -> Scenario:
    s = load_scenario("scenarios/paper.toml")
    return s.model_copy(update={"tracker": s.tracker.model_copy(
        update={"uav_motion_coupling": coupling})})


def _filter(s: Scenario, x0: np.ndarray) -> TargetUKF:
    return TargetUKF(s.tracker, s.radar, x0, np.diag([1.0, 1.0, 1e-3, 0.1, 1e-5]))


def test_block_layout_and_the_believed_position_fix() -> None:
    """A sensor adds ``[e (5), p (3), w (2)]``; the fix keeps ``p + e_xyz`` on the belief, and one
    prediction moves ``p`` by ``V [cos φ cos β, cos φ sin β, sin φ] ΔT`` (closed form)."""
    s = _scenario(True)
    x0 = np.array([0.0, 0.0, 0.0, 20.0, 0.0])
    ukf = _filter(s, x0)
    nav_cov = navigation_covariance(s.navigation)
    uav = np.array([0.0, -100.0, 300.0, 0.05, 0.3])
    z = radar_measurement(uav, x0[:2])
    ukf.update([RadarObservation(z, uav, nav_cov, 7)], {7: uav})
    assert ukf.state.shape == (15,) and ukf.sensors == [7]
    np.testing.assert_allclose(ukf.state[10:13] + ukf.state[5:8], uav[:3], atol=1e-3)
    before = ukf.state[10:13].copy()
    ukf.predict(DT, {7: 25.0})
    step = 25.0 * DT * np.array([math.cos(0.05) * math.cos(0.3),
                                 math.cos(0.05) * math.sin(0.3), math.sin(0.05)])
    # the attitude error's spread shrinks E[cos] by e^{-σ²/2} ≈ 1 − 4e-5: far below 1e-3 m
    np.testing.assert_allclose(ukf.state[10:13] - before, step, atol=1e-3)
    moved = uav + np.array([*step, 0.0, 0.0]) + np.array([0.2, -0.1, 0.3, 0.0, 0.0])
    ukf.update([], {7: moved})
    np.testing.assert_allclose(ukf.state[10:13] + ukf.state[5:8], moved[:3], atol=1e-3)


def test_without_coupling_a_sensor_adds_its_error_only() -> None:
    s = _scenario(False)
    x0 = np.array([0.0, 0.0, 0.0, 20.0, 0.0])
    ukf = _filter(s, x0)
    uav = np.array([0.0, -100.0, 300.0, 0.0, 0.0])
    obs = RadarObservation(radar_measurement(uav, x0[:2]), uav,
                           navigation_covariance(s.navigation), 0)
    ukf.update([obs], {0: uav})
    ukf.predict(DT, {0: 20.0})
    assert ukf.state.shape == (10,)


def test_dropping_a_sensor_keeps_the_others_blocks() -> None:
    s = _scenario(True)
    x0 = np.array([0.0, 0.0, 0.0, 20.0, 0.0])
    ukf = _filter(s, x0)
    nav_cov = navigation_covariance(s.navigation)
    uavs = {i: np.array([-50.0 + 50.0 * i, -90.0, 300.0 + i, 0.0, 0.0]) for i in range(3)}
    ukf.update([RadarObservation(radar_measurement(u, x0[:2]), u, nav_cov, i)
                for i, u in uavs.items()], uavs)
    ukf.drop_sensor(1)
    assert ukf.sensors == [0, 2] and ukf.state.shape == (5 + 2 * 10,)
    ukf.predict(DT, {0: 20.0, 2: 20.0})
    shifted = {i: u + np.array([2.0, 0.0, 0.0, 0.0, 0.0]) for i, u in uavs.items() if i != 1}
    ukf.update([], shifted)
    for k, i in enumerate(ukf.sensors):
        blk = 5 + 10 * k
        np.testing.assert_allclose(ukf.state[blk + 5:blk + 8] + ukf.state[blk:blk + 3],
                                   shifted[i][:3], atol=1e-3)


def _flown_formation(seed: int, coupling: bool, steps: int = 600, settle: int = 200,
                     wind_mps: tuple[float, float] = (0.0, 0.0)):
    """Three UAVs flown by the UAV model (process noise, navigation error, and a steady wind
    the model does not know) abreast of a target driving east; the filter starts at the truth.
    Returns, after ``settle`` steps, per-step position errors ``[T, 2]`` and covariances, the
    pitch-error estimate's errors of UAV 0, and its last wind estimate."""
    s = _scenario(coupling)
    nav_cov = navigation_covariance(s.navigation)
    target = TargetTruth(s.target, target_rng(seed))
    x0 = target.as_tracker_state()
    starts = reference_states(x0, 0.4, 100.0, 0.0, np.array([300.0, 301.0, 302.0]))
    streams = [UavStreams.of(seed, i) for i in range(3)]
    uavs = [UavTruth(st, s.airframe, m.process) for st, m in zip(starts, streams, strict=True)]
    navs = [NavigationError(s.navigation, m.navigation) for m in streams]
    ukf = _filter(s, x0)
    command = np.array([20.0, 0.0, 0.0])
    errors, covs, pitch_errors = [], [], []
    for k in range(steps):
        target.step(DT)
        for u, n in zip(uavs, navs, strict=True):
            u.step(command, DT)
            u.state[:2] += np.asarray(wind_mps) * DT
            n.step(DT)
        beliefs = {i: u.state + n.error for i, (u, n) in enumerate(zip(uavs, navs, strict=True))}
        obs = []
        for i, (u, m) in enumerate(zip(uavs, streams, strict=True)):
            z = sample_radar(u.state, target.xy_m, s.radar, m.radar)
            if z is not None:
                obs.append(RadarObservation(z, beliefs[i], nav_cov, i))
        ukf.predict(DT, {i: float(command[0]) for i in range(3)})
        ukf.update(obs, beliefs)
        if k >= settle:
            errors.append(ukf.mean[:2] - target.xy_m)
            covs.append(ukf.cov[:2, :2])
            blk = 5 + (10 if coupling else 5) * ukf.sensors.index(0)
            pitch_errors.append(ukf.state[blk + 3] - navs[0].error[3])
    wind = ukf.state[blk + 8:blk + 10] if coupling else np.full(2, np.nan)
    return np.array(errors), np.array(covs), np.array(pitch_errors), wind


def test_flown_motion_lowers_the_error_and_stays_consistent() -> None:
    """Over 12 seeded 60 s runs (the first 20 s to settle), the UAVs' flown motion against
    the errors alone: target position RMS at most 0.8 × (measured 1.37 against 1.86 m), NEES
    within its 99 % χ² bounds (one sample per 10 s correlation time; measured 2.62 in
    [1.33, 2.82]), and the
    pitch error learnt (RMS below 0.6 σ; 0.0041 against 0.0064 rad without)."""
    rms, pitch, nees = {}, {}, []
    for coupling in (True, False):
        sq, pe = [], []
        for seed in range(12):
            err, cov, pitch_err, _ = _flown_formation(seed, coupling)
            sq.append(np.sum(err**2, axis=1))
            pe.append(pitch_err)
            if coupling:
                nees += [float(e @ np.linalg.solve(c, e)) for e, c in zip(err[50::100],
                                                                           cov[50::100],
                                                                           strict=True)]
        rms[coupling] = float(np.sqrt(np.mean(np.concatenate(sq))))
        pitch[coupling] = float(np.sqrt(np.mean(np.concatenate(pe) ** 2)))
    assert rms[True] <= 0.8 * rms[False], rms
    sigma_pitch = load_scenario("scenarios/paper.toml").navigation.sigma_pitch_rad
    assert pitch[True] < 0.6 * sigma_pitch < pitch[False], pitch
    n = len(nees)
    lo, hi = chi2.ppf(0.005, 2 * n) / n, chi2.ppf(0.995, 2 * n) / n
    assert lo <= float(np.mean(nees)) <= hi, (float(np.mean(nees)), lo, hi)


def test_a_steady_wind_is_learnt_not_read_as_navigation_error() -> None:
    """A 3.2 m/s wind the UAVs' model does not have (they drift with it: nothing steers them
    here): the wind states find it (within 0.3 m/s after 60 s; measured within 0.07) and the
    target error stays below the errors-alone filter's (5.6 against 14.7 m RMS)."""
    coupled, alone = [], []
    for seed in range(4):
        err, _, _, wind = _flown_formation(seed, True, wind_mps=(3.0, -1.0))
        np.testing.assert_allclose(wind, [3.0, -1.0], atol=0.3)
        coupled.append(np.sum(err**2, axis=1))
        err, *_ = _flown_formation(seed, False, wind_mps=(3.0, -1.0))
        alone.append(np.sum(err**2, axis=1))
    assert np.sqrt(np.mean(coupled)) < np.sqrt(np.mean(alone))


def test_a_large_swarm_starts_its_track(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """24 UAVs (bench e2e's swarm): 240 fixes in the init window. Widening the start's prior
    by all of them (heading σ 0.6 rad) made the track diverge (7.1 m RMS, 25 m max over 8 s);
    capped at ``INIT_WIDEN_MAX`` it starts like the 3-UAV swarm (measured 1.06 / 1.73 m).
    Stacked in height, the swarm keeps the paper's 15 m with no guard intervention (on one
    height, its separation shrunk to 2.4 m, pairs came within 0.7 m)."""
    from swarmtrack.bench_e2e import swarm_scenario_text
    from swarmtrack.offline import simulate

    path = tmp_path / "swarm24.toml"
    path.write_text(swarm_scenario_text(24), encoding="utf-8")
    scenario = load_scenario(path)
    metrics, _ = simulate(scenario, duration_s=8.0)
    assert metrics["estimation_error_rms_m"] <= 2.0
    assert metrics["estimation_error_max_m"] <= 4.0
    assert scenario.formation.separation_min_m == 15.0
    assert metrics["min_pair_distance_m"] >= 15.0 and metrics["collisions"] == 0, metrics
    assert metrics["separation_interventions"] == 0, metrics


def test_an_extrapolated_belief_counts_for_less() -> None:
    """A belief extrapolated 0.5 s from its last report (a lossy link) is no fix: the same
    offset moves ``p + e_xyz`` less than a fresh report does (not at all past
    ``FIX_MAX_AGE_S``)."""
    s = _scenario(True)
    x0 = np.array([0.0, 0.0, 0.0, 20.0, 0.0])
    nav_cov = navigation_covariance(s.navigation)
    uav = np.array([0.0, -100.0, 300.0, 0.0, 0.0])
    moved = {}
    for age in (0.0, 0.5):
        ukf = _filter(s, x0)
        ukf.update([RadarObservation(radar_measurement(uav, x0[:2]), uav, nav_cov, 0)], {0: uav})
        ukf.predict(DT, {0: 20.0})
        before = ukf.state[10:13] + ukf.state[5:8]
        shifted = uav + np.array([2.0 + 1.0, 0.0, 0.0, 0.0, 0.0])
        ukf.update([], {0: shifted}, {0: age})
        moved[age] = float(np.linalg.norm(ukf.state[10:13] + ukf.state[5:8] - before))
    assert moved[0.5] < 0.9 * moved[0.0], moved


@pytest.mark.parametrize("coupling", [True, False])
def test_the_prediction_equals_the_dense_transform(coupling: bool) -> None:
    """:meth:`TargetUKF.predict` applies ``F = blockdiag(A, F_1, …, F_m)`` block by block; the
    dense ``F P Fᵀ + Q`` over every state (``A`` the target's statistical linearisation,
    ``F_k`` and ``Q_k`` the UAV blocks' Jacobian and noise) gives the same mean and covariance
    to round-off, on a covariance with every block coupled."""
    from planner.models import target_process_noise, target_step
    from planner.unscented import SigmaWeights, residuals, sigma_points, unscented_transform

    s = _scenario(coupling)
    x0 = np.array([10.0, -5.0, 0.4, 18.0, 0.05])
    ukf = _filter(s, x0)
    nav_cov = navigation_covariance(s.navigation)
    uavs = {i: np.array([-60.0 + 40.0 * i, -90.0 + 5 * i, 300.0 + i, 0.02 * i, 0.3 - 0.1 * i])
            for i in range(4)}
    ukf.update([RadarObservation(radar_measurement(u, x0[:2]), u, nav_cov, i)
                for i, u in uavs.items()], uavs)
    rng = np.random.default_rng(3)
    n = len(ukf.state)
    mix = 0.02 * rng.standard_normal((n, n))
    ukf.state_cov = ukf.state_cov + mix @ mix.T  # every block coupled to every other
    before = copy.deepcopy(ukf)
    speeds = {i: 20.0 + i for i in uavs}
    ends = {i: u + np.array([1.0, 2.0, 0.0, 0.01, 0.04]) for i, u in uavs.items()}
    ukf.predict(DT, speeds, ends)

    w = SigmaWeights.merwe(5, s.tracker.ukf_alpha, s.tracker.ukf_beta, s.tracker.ukf_kappa)
    p0 = before.state_cov
    chi = sigma_points(before.state[:5], p0[:5, :5], w)
    q_t = target_process_noise(before.state[:5], DT, s.tracker.accel_std_mps2,
                               s.tracker.turn_accel_std_radps2)
    mean_t, cov_t, dev = unscented_transform(target_step(chi, DT), w, q_t, (2,))
    dx = residuals(chi, before.state[:5], (2,))
    a_t = ((dev * w.wc[:, None]).T @ dx) @ np.linalg.inv(p0[:5, :5])
    blocks, f, q = before._block_step(DT, speeds, ends)
    big_f = np.zeros((n, n))
    big_q = np.zeros((n, n))
    big_f[:5, :5] = a_t
    b = f.shape[1]
    for k in range(len(uavs)):
        sl = slice(5 + b * k, 5 + b * (k + 1))
        big_f[sl, sl], big_q[sl, sl] = f[k], q[k]
    dense = big_f @ p0 @ big_f.T + big_q
    dense[:5, :5] = cov_t  # the target's own block is the transform's, noise included
    np.testing.assert_allclose(ukf.state, np.concatenate([mean_t, blocks.ravel()]),
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ukf.state_cov, dense, rtol=1e-9, atol=1e-9 * np.abs(dense).max())


def _speeds_changing_inside_steps(seed: int, at_ends: bool, steps: int = 500,
                                  settle: int = 150, sub: int = 10) -> tuple[float, float]:
    """Three UAVs abreast of the target whose speed command changes by ~3 m/s a step (the
    real-time station's, RMS) and takes effect at a random tenth of the step, as a setpoint
    arriving between a vehicle's reports does; each report's speed is its end's. Returns the
    updates' mean NIS per degree of freedom and the target's position RMS (m)."""
    s = _scenario(True)
    nav_cov = navigation_covariance(s.navigation)
    target = TargetTruth(s.target, target_rng(seed))
    x0 = target.as_tracker_state()
    states = list(reference_states(x0, 0.4, 100.0, 0.0, np.array([300.0, 301.0, 302.0])))
    streams = [UavStreams.of(seed, i) for i in range(3)]
    navs = [NavigationError(s.navigation, m.navigation) for m in streams]
    rng = np.random.default_rng(500 + seed)
    ukf = _filter(s, x0)
    speed = np.full(3, 20.0)
    nis, sq = [], []
    for k in range(steps):
        target.step(DT)
        new = 20.0 + rng.normal(0.0, 3.0, 3)
        at = rng.integers(0, sub, 3)
        for i in range(3):
            for j in range(sub):
                v = new[i] if j >= at[i] else speed[i]
                states[i] = uav_step(states[i], np.array([v, 0.0, 0.0]), DT / sub)
            navs[i].step(DT)
        speed = new
        beliefs = {i: states[i] + navs[i].error for i in range(3)}
        obs = [RadarObservation(z, beliefs[i], nav_cov, i) for i in range(3)
               if (z := sample_radar(states[i], target.xy_m, s.radar, streams[i].radar))
               is not None]
        if k:
            ukf.predict(DT, {i: float(speed[i]) for i in range(3)}, beliefs, at_ends)
        report = ukf.update(obs, beliefs)
        if k >= settle:
            nis.append(report.nis / report.dof)
            sq.append(float(np.sum((ukf.mean[:2] - target.xy_m) ** 2)))
    return float(np.mean(nis)), float(np.sqrt(np.mean(sq)))


def test_speeds_reported_at_the_ends_of_an_interval_keep_the_filter_consistent() -> None:
    """A speed that changes inside a report interval, at an unknown moment: taken as flown
    over the whole interval (the lockstep reading), the believed-position fixes are 0.1 m
    off at 0.011 m of modelled noise and the filter is overconfident (measured NIS 1.42 per
    degree of freedom, 1.93 m RMS over 6 seeds); read as the ends' speeds
    (``speeds_at_ends``: their mean, with the variance of the unknown moment) it is
    consistent (0.99, 1.50 m). The real-time station under 20 % loss and 50 ± 50 ms went from
    NIS 1.65 to 1.08 and 2.2–2.5 to 1.2–1.4 m RMS with it."""
    strict, ends = zip(*(_speeds_changing_inside_steps(seed, False) for seed in range(4)),
                       strict=True), zip(*(_speeds_changing_inside_steps(seed, True)
                                           for seed in range(4)), strict=True)
    (nis_strict, rms_strict), (nis_ends, rms_ends) = ([float(np.mean(x)) for x in v]
                                                      for v in (strict, ends))
    assert 0.9 <= nis_ends <= 1.1, nis_ends
    assert nis_strict > 1.25, nis_strict
    assert rms_ends < 0.9 * rms_strict, (rms_ends, rms_strict)
