"""The unscented transform and the target UKF: closed form, FilterPy oracle, consistency, traps."""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from scipy.stats import chi2

from planner.angles import wrap_angle
from planner.config import RadarConfig, TrackerConfig, load_scenario
from planner.formation import reference_states
from planner.models import (
    navigation_covariance,
    radar_measurement,
    target_process_noise,
    target_step,
)
from planner.target_ukf import RadarObservation, TargetUKF, TrackInitializer, pose_spread_var
from planner.uav_belief import belief_step, pack_belief, predict_belief, unpack_belief
from planner.unscented import SigmaWeights, repair_covariance, sigma_points, unscented_transform
from tests.oracles.filterpy_target import target_mean, target_residual
from vehicle_sim.truth import NavigationError, TargetTruth, sample_radar

pytestmark = pytest.mark.unit

UAVS = np.array([[-50.0, -86.6, 300.0, 0.0, 0.0], [50.0, -86.6, 301.0, 0.0, 0.0],
                 [0.0, -100.0, 302.0, 0.0, 0.0]])


def test_linear_gaussian_ukf_equals_kalman_filter() -> None:
    rng = np.random.default_rng(3)
    n, m, dt = 4, 2, 0.1
    f = np.eye(n) + np.diag([dt, dt], 2)
    h = rng.normal(size=(m, n))
    q, r = np.eye(n) * 0.01, np.eye(m) * 0.5
    x_kf, p_kf = np.zeros(n), np.eye(n)
    x_ukf, p_ukf = x_kf.copy(), p_kf.copy()
    w = SigmaWeights.merwe(n, alpha=0.7, beta=2.0, kappa=0.5)
    for _ in range(30):
        z = rng.normal(size=m)
        x_kf, p_kf = f @ x_kf, f @ p_kf @ f.T + q
        s = h @ p_kf @ h.T + r
        k = p_kf @ h.T @ np.linalg.inv(s)
        x_kf, p_kf = x_kf + k @ (z - h @ x_kf), p_kf - k @ s @ k.T
        chi = sigma_points(x_ukf, p_ukf, w)
        x_ukf, p_ukf, _ = unscented_transform(chi @ f.T, w, q)
        chi = sigma_points(x_ukf, p_ukf, w)
        z_hat, s_u, dz = unscented_transform(chi @ h.T, w, r)
        c = ((chi - x_ukf) * w.wc[:, None]).T @ dz
        k_u = c @ np.linalg.inv(s_u)
        x_ukf, p_ukf = x_ukf + k_u @ (z - z_hat), p_ukf - k_u @ s_u @ k_u.T
    np.testing.assert_allclose(x_ukf, x_kf, atol=1e-9)
    np.testing.assert_allclose(p_ukf, p_kf, atol=1e-9)


def _filterpy_ukf(tracker: TrackerConfig, radar: RadarConfig, x0, p0, uavs):  # type: ignore[no-untyped-def]
    pts = MerweScaledSigmaPoints(5, alpha=tracker.ukf_alpha, beta=tracker.ukf_beta,
                                 kappa=tracker.ukf_kappa)

    def fx(x, dt):  # type: ignore[no-untyped-def]
        return target_step(x, dt)

    def hx(x):  # type: ignore[no-untyped-def]
        return radar_measurement(uavs, x[:2]).ravel()

    ang = [1, 2, 4, 5, 7, 8]

    def z_mean(sigmas, wm):  # type: ignore[no-untyped-def]
        mean = wm @ sigmas
        for j in ang:
            mean[j] = wrap_angle(sigmas[0, j] + wm @ wrap_angle(sigmas[:, j] - sigmas[0, j]))
        return mean

    def z_res(a, b):  # type: ignore[no-untyped-def]
        d = a - b
        d[ang] = wrap_angle(d[ang])
        return d

    ukf = UnscentedKalmanFilter(5, 9, 0.1, hx, fx, pts, x_mean_fn=target_mean, z_mean_fn=z_mean,
                                residual_x=target_residual, residual_z=z_res)
    ukf.x, ukf.P = x0.copy(), p0.copy()
    ukf.R = np.diag(np.tile([radar.range_var_m2, radar.angle_var_rad2, radar.angle_var_rad2], 3))
    return ukf


def test_target_ukf_matches_filterpy_without_navigation_error() -> None:
    s = load_scenario("scenarios/paper.toml")
    rng = np.random.default_rng(7)
    truth = TargetTruth(s.target, rng)
    x0 = np.array([1.0, -1.0, 0.05, 19.0, 0.0])
    p0 = np.diag([4.0, 4.0, 0.05, 4.0, 0.01])
    ours = TargetUKF(s.tracker, s.radar, x0, p0)
    ref = _filterpy_ukf(s.tracker, s.radar, x0, p0, UAVS)
    zero = np.zeros((5, 5))
    for _ in range(100):
        truth.step(0.1)
        uavs = UAVS.copy()
        uavs[:, :2] += truth.xy_m
        ref.hx = lambda x, u=uavs: radar_measurement(u, x[:2]).ravel()
        z = [radar_measurement(u, truth.xy_m) + rng.normal(0, 1, 3) * [0.1, 0.0173, 0.0173]
             for u in uavs]
        ours.predict(0.1)
        ref.Q = target_process_noise(ref.x, 0.1, s.tracker.accel_std_mps2,
                                     s.tracker.turn_accel_std_radps2)
        ref.predict()
        # the standard additive-noise UKF redraws sigma points from the predicted belief
        ref.sigmas_f = ref.points_fn.sigma_points(ref.x, ref.P)
        ours.update([RadarObservation(zi, u, zero) for zi, u in zip(z, uavs, strict=True)])
        ref.update(np.concatenate(z))
        np.testing.assert_allclose(ours.mean, ref.x, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(ours.cov, ref.P, rtol=1e-7, atol=1e-10)


def _case1_steps(s, rng, nav_cov, nav_error: bool = True):  # type: ignore[no-untyped-def]
    """Truth with UAVs flying the ideal Case-1 formation, one 0.1 s step per item:
    ``(truth, observations)``, each UAV's belief its true state plus its navigation error
    (``nav_error``), reported with ``nav_cov``."""
    truth = TargetTruth(s.target, rng)
    navs = [NavigationError(s.navigation, rng) for _ in range(3)]
    while True:
        truth.step(0.1)
        uav_true = reference_states(truth.as_tracker_state(), math.pi / 6, 100.0, 0.0,
                                    np.array([300.0, 301.0, 302.0]))
        obs = []
        for i in range(3):
            navs[i].step(0.1)
            z = sample_radar(uav_true[i], truth.xy_m, s.radar, rng)
            est = uav_true[i] + (navs[i].error if nav_error else 0.0)
            if z is not None:
                obs.append(RadarObservation(z, est, nav_cov, i))
        yield truth, obs


def _run_fixed_formation(seed: int, steps: int, nav: bool):  # type: ignore[no-untyped-def]
    """The filter over the ideal Case-1 formation, beliefs with navigation error."""
    s = load_scenario("scenarios/paper.toml")
    nav_cov = navigation_covariance(s.navigation) if nav else np.zeros((5, 5))
    init = TrackInitializer(s.tracker)
    ukf = None
    errors, nees = [], []
    for k, (truth, obs) in zip(range(steps), _case1_steps(s, np.random.default_rng(seed),
                                                         nav_cov, nav), strict=False):
        ts = truth.as_tracker_state()
        if ukf is None:
            init.add(k * 0.1, obs)
            if init.ready:
                _, m0, p0 = init.start()
                ukf = TargetUKF(s.tracker, s.radar, m0, p0)
            continue
        ukf.predict(0.1)
        ukf.update(obs)
        e = ukf.mean[:2] - ts[:2]
        errors.append(float(np.hypot(*e)))
        nees.append(float(e @ np.linalg.solve(ukf.cov[:2, :2], e)))
    return np.asarray(errors), np.asarray(nees)


def test_track_starts_from_measurements_and_converges() -> None:
    errors, _ = _run_fixed_formation(seed=2, steps=600, nav=True)
    assert errors[0] < 15.0
    assert np.sqrt(np.mean(errors[100:] ** 2)) < 3.0


def test_covariance_consistent_with_navigation_error() -> None:
    """Time-averaged position NEES within its two-sided 99 % χ² bounds (seeded).

    The navigation error is correlated over 10 s, so only every 100th step (10 s apart) is
    treated as an independent sample.
    """
    _, nees = _run_fixed_formation(seed=4, steps=5000, nav=True)
    sample = nees[50::100]
    n = len(sample)
    lo, hi = chi2.ppf(0.005, 2 * n) / n, chi2.ppf(0.995, 2 * n) / n
    assert lo <= float(np.mean(sample)) <= hi, (float(np.mean(sample)), lo, hi)


def test_ignoring_navigation_error_is_overconfident() -> None:
    """Same truth, but the filter is told the UAV positions are exact: NEES far above 2."""
    s = load_scenario("scenarios/paper.toml")
    ukf = TargetUKF(s.tracker, s.radar, np.array([0.0, 0.0, 0.0, 20.0, 0.0]),
                    np.diag([1.0, 1.0, 0.01, 1.0, 0.001]))
    nees = []
    steps = _case1_steps(s, np.random.default_rng(4), np.zeros((5, 5)))
    for k, (truth, obs) in zip(range(3000), steps, strict=False):
        ukf.predict(0.1)
        ukf.update(obs)
        if k > 200:
            e = ukf.mean[:2] - truth.xy_m
            nees.append(float(e @ np.linalg.solve(ukf.cov[:2, :2], e)))
    assert np.mean(nees) > 6.0


def test_negative_centre_weight_keeps_covariance_positive_definite() -> None:
    s = load_scenario("scenarios/paper.toml")
    tracker = s.tracker.model_copy(update={"ukf_alpha": 1e-3})
    w = SigmaWeights.merwe(5, 1e-3, 2.0, 0.0)
    assert w.wc[0] < -1e5  # the trap is real with these parameters
    ukf = TargetUKF(tracker, s.radar, np.array([0.0, 0.0, 3.1, 20.0, 0.05]),
                    np.diag([25.0, 25.0, 0.5, 9.0, 0.01]))
    uav = UAVS[2]
    for _ in range(50):
        ukf.predict(0.1)
        ukf.update([RadarObservation(radar_measurement(uav, [0.0, 0.0]), uav,
                                     navigation_covariance(s.navigation))])
        assert np.all(np.isfinite(ukf.mean))
        assert np.all(np.linalg.eigvalsh(ukf.cov) > 0)


def test_indefinite_covariance_is_repaired() -> None:
    p = np.array([[1.0, 2.0], [2.0, 1.0]])  # eigenvalues 3 and -1
    fixed = repair_covariance(p)
    assert np.all(np.linalg.eigvalsh(fixed) > 0)
    np.testing.assert_allclose(fixed, fixed.T)
    good = np.array([[2.0, 0.5], [0.5, 1.0]])
    np.testing.assert_allclose(repair_covariance(good), good)


def test_heading_wraps_across_pi() -> None:
    """A target driving west (θ ≈ π) with heading spread across ±π stays on track."""
    s = load_scenario("scenarios/paper.toml")
    rng = np.random.default_rng(11)
    x_true = np.array([0.0, 0.0, math.pi - 0.01, 15.0, 0.002])
    ukf = TargetUKF(s.tracker, s.radar, np.array([0.5, 0.5, -math.pi + 0.02, 15.0, 0.0]),
                    np.diag([1.0, 1.0, 0.05, 1.0, 0.001]))
    for _ in range(300):
        x_true = target_step(x_true, 0.1)
        uavs = reference_states(x_true, math.pi / 6, 100.0, 0.0, np.array([300.0, 301.0, 302.0]))
        ukf.predict(0.1)
        ukf.update([RadarObservation(radar_measurement(u, x_true[:2]) + rng.normal(0, 1, 3)
                                     * [0.1, 0.0173, 0.0173], u, np.zeros((5, 5))) for u in uavs])
        assert -math.pi < ukf.mean[2] <= math.pi
    assert abs(float(wrap_angle(ukf.mean[2] - x_true[2]))) < 0.05
    assert np.hypot(*(ukf.mean[:2] - x_true[:2])) < 2.0


def test_uav_directly_overhead() -> None:
    s = load_scenario("scenarios/paper.toml")
    ukf = TargetUKF(s.tracker, s.radar, np.array([0.3, -0.2, 0.0, 0.0, 0.0]),
                    np.diag([4.0, 4.0, 1.0, 1.0, 0.01]))
    uav = np.array([0.0, 0.0, 300.0, 0.0, 0.0])
    for _ in range(20):
        ukf.predict(0.1)
        rep = ukf.update([RadarObservation(radar_measurement(uav, [0.0, 0.0]), uav,
                                           navigation_covariance(s.navigation))])
        assert rep.azimuth_dropped == 1
        assert np.all(np.isfinite(ukf.mean)) and np.all(np.linalg.eigvalsh(ukf.cov) > 0)


def test_out_of_view_steps_only_predict() -> None:
    s = load_scenario("scenarios/paper.toml")
    ukf = TargetUKF(s.tracker, s.radar, np.array([0.0, 0.0, 0.0, 20.0, 0.0]),
                    np.diag([0.1, 0.1, 1e-6, 1e-4, 1e-8]))
    before = np.trace(ukf.cov[:2, :2])
    for _ in range(10):
        ukf.predict(0.1)
        ukf.update([])
    assert ukf.mean[0] == pytest.approx(20.0, rel=1e-3)
    assert np.trace(ukf.cov[:2, :2]) > before


def test_uav_belief_propagation_and_vector() -> None:
    s = load_scenario("scenarios/paper.toml")
    w = SigmaWeights.merwe(5)
    mean = np.array([0.0, 0.0, 300.0, 0.0, 0.3])
    cov = navigation_covariance(s.navigation)
    b = pack_belief(mean, cov)
    assert b.shape == (20,)
    m2, c2 = unpack_belief(b)
    np.testing.assert_allclose(m2, mean)
    np.testing.assert_allclose(c2, cov)
    u = np.array([20.0, 0.0, 0.1])
    m3, c3 = predict_belief(mean, cov, u, 0.1, np.diag([0.25, 1e-4, 1e-4]), w)
    assert m3[0] == pytest.approx(2.0 * math.cos(0.3), rel=1e-2)
    assert m3[4] == pytest.approx(0.31)
    assert np.trace(c3) > np.trace(cov)
    b2 = belief_step(b, u, 0.1, np.diag([0.25, 1e-4, 1e-4]), cov, w)
    _, c4 = unpack_belief(b2)
    assert np.trace(c4) < np.trace(c3)  # the navigation update shrinks it again


def _first_window(seed: int):  # type: ignore[no-untyped-def]
    """One init window of measurements from the ideal Case-1 formation, with navigation error;
    returns the initializer and the true target state at the window's last step."""
    s = load_scenario("scenarios/paper.toml")
    init = TrackInitializer(s.tracker)
    steps = _case1_steps(s, np.random.default_rng(seed), navigation_covariance(s.navigation))
    for k, (truth, obs) in enumerate(steps):  # noqa: B007 (the last truth is returned)
        init.add(k * 0.1, obs)
        if init.ready:
            break
    return s, init, truth.as_tracker_state()


def test_replayed_start_is_closer_than_the_fit_and_consistent() -> None:
    """The track started by running the filter over the window (precise range, modelled
    navigation error) against the straight-line fit of the elevation-based fixes: closer on
    average over 40 seeded windows (measured: 1.78 m against 2.18 m), and its position NEES
    within the χ² bounds of its 2 degrees of freedom."""
    fit_err, ukf_err, nees = [], [], []
    for seed in range(40):
        s, init, x = _first_window(seed)
        _, fit_mean, _ = init.start()
        ukf = init.start_filter(s.radar)
        e = ukf.mean[:2] - x[:2]
        fit_err.append(float(np.hypot(*(fit_mean[:2] - x[:2]))))
        ukf_err.append(float(np.hypot(*e)))
        nees.append(float(e @ np.linalg.solve(ukf.cov[:2, :2], e)))
    assert np.mean(ukf_err) < 0.9 * np.mean(fit_err), (np.mean(ukf_err), np.mean(fit_err))
    n = len(nees)
    assert chi2.ppf(0.005, 2 * n) / n <= np.mean(nees) <= chi2.ppf(0.995, 2 * n) / n, np.mean(nees)


def test_steps_before_the_first_fix_do_not_stretch_the_window() -> None:
    """A station steps the initializer before the target is first seen; those empty steps are
    not part of the window (else the fit and the replay would reach back to them)."""
    s, init, _ = _first_window(7)
    late = TrackInitializer(s.tracker)
    for k in range(50):
        late.add(-5.0 + 0.1 * k, [])
    for st in init.steps:
        late.add(st.t_s, st.observations, st.beliefs, st.speeds)
    assert late.steps == init.steps
    np.testing.assert_array_equal(late.start_filter(s.radar).state,
                                  init.start_filter(s.radar).state)


def test_a_pose_between_reports_adds_the_navigation_errors_bridge_variance() -> None:
    """The emulators' Gauss–Markov navigation error, a report lost between two kept ones
    0.2 s apart: the lost report's position about the interpolated one has, along a line of
    sight at −60° elevation, the variance :func:`pose_spread_var` adds to the range
    (Monte Carlo over 20,000 draws against the closed form, within 5 %), and its pitch the
    one added to the elevation."""
    nav = load_scenario("scenarios/paper.toml").navigation
    err = NavigationError(nav, np.random.default_rng(11))
    residual = []
    for _ in range(20_000):
        a = err.error.copy()
        err.step(0.1)
        mid = err.error.copy()
        err.step(0.1)
        residual.append(mid - 0.5 * (a + err.error))
    r = np.array(residual)
    elev = -math.pi / 3
    los = np.array([math.cos(elev), 0.0, math.sin(elev)])
    cov = navigation_covariance(nav)
    obs = RadarObservation(np.array([350.0, math.pi / 2, elev]), np.zeros(5), cov, 0,
                           pose_spread_s=0.1 * 0.1 / 0.2)
    added = pose_spread_var([obs], nav.correlation_time_s)[0]
    assert float(np.var(r[:, :3] @ los)) == pytest.approx(added[0], rel=0.05)
    position_part = (cov[0, 0] * math.sin(elev) ** 2 + cov[2, 2] * math.cos(elev) ** 2) / 350.0**2
    pitch_part = added[2] - 2.0 / nav.correlation_time_s * 0.05 * position_part
    assert float(np.var(r[:, 3])) == pytest.approx(pitch_part, rel=0.05)
    exact = RadarObservation(obs.z, obs.uav_mean, cov, 0)
    assert not np.any(pose_spread_var([exact], nav.correlation_time_s))


def test_a_target_at_rest_keeps_its_heading_spread_inside_the_circle() -> None:
    """A parked target has no heading: its variance grows every step, and once the sigma
    points reach round the circle the wrapped residuals are no Gaussian's (six UAVs orbiting
    a parked target saw the heading σ pass 1.4 rad and the track jump 4 km in 1.5 s).
    Predicted for 10 minutes the heading σ stays at ``HEADING_STD_MAX_RAD``, the covariance
    positive definite, the mean where the target stands."""
    from planner.target_ukf import HEADING_STD_MAX_RAD

    s = load_scenario("scenarios/stress/parked.toml")
    p0 = np.diag([1.0, 1.0, 1.0, 0.01, 0.01])
    ukf = TargetUKF(s.tracker, s.radar, np.zeros(5), p0)
    for _ in range(6000):
        ukf.predict(0.1)
        assert ukf.cov[2, 2] <= HEADING_STD_MAX_RAD**2 + 1e-12
    np.linalg.cholesky(ukf.cov)
    assert math.sqrt(ukf.cov[2, 2]) == pytest.approx(HEADING_STD_MAX_RAD)
    assert np.all(np.isfinite(ukf.mean)) and np.linalg.norm(ukf.mean[:2]) < 1e-6
