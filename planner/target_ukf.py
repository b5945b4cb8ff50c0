"""Unscented Kalman filter for the ground target, fusing radar from several UAVs (SPEC §2–3).

State ``x = [x, y, θ, V, ω]`` (``θ`` an angle); measurement of UAV ``i``:
``z_i = [ρ, a, e]`` in UAV ``i``'s body frame (``a``, ``e`` angles).

Predict (additive-noise UKF):

.. math:: χ⁻ = f(χ),\\quad x⁻ = Σ W^m χ⁻,\\quad P⁻ = Σ W^c (χ⁻ − x⁻)(χ⁻ − x⁻)ᵀ + Q

Update with every measurement of the step stacked, ``z = [z_1; …; z_m]``, sigma points
redrawn from ``(x⁻, P⁻)``:

.. math::
    S = Σ W^c (Z − ẑ)(Z − ẑ)ᵀ + R,\\quad C = Σ W^c (χ − x⁻)(Z − ẑ)ᵀ,\\quad
    K = C S^{-1},\\quad x = x⁻ + K(z − ẑ),\\quad P = P⁻ − K S Kᵀ

Bilateral uncertainty (the paper's point): each UAV's own state is only known through its
navigation belief, ``s_i = s̄_i − e_i`` with the navigation error ``e_i ∼ N(0, P_i)``, and that
error is correlated in time (first-order Gauss–Markov, correlation time ``τ``). Treating it as
white measurement noise makes the filter several times overconfident, so each UAV with a
non-zero navigation covariance gets its error ``e_i [5]`` appended to the state, and sigma points
are drawn jointly over target and navigation errors (SPEC §2):

.. math:: X = [x; e_1; …; e_m],\\quad e_{i,k+1} = φ e_{i,k} + w,\\ φ = e^{−ΔT/τ},\\
          w ∼ N(0, (1 − φ²) P_i),\\quad z_i = h(s̄_i − e_i, x) + n_i

A UAV whose navigation covariance is zero adds no states (its error is known to be zero), so
with perfect navigation this is exactly the plain 5-state UKF.

Traps handled: wrapped angle residuals and circular means; covariance repair after each step;
azimuth dropped when the UAV is nearly above the target (``a`` undefined there).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from planner.angles import FloatArray, wrap_angle
from planner.config import RadarConfig, TrackerConfig
from planner.models import (
    radar_measurement,
    target_process_noise,
    target_step,
    world_from_measurement,
)
from planner.unscented import (
    SigmaWeights,
    repair_covariance,
    residuals,
    sigma_points,
    unscented_transform,
)

TARGET_ANGLE_IDX = (2,)
MEAS_ANGLE_IDX = (1, 2)
# below this horizontal distance (m) in the body frame the azimuth is not used
OVERHEAD_HORIZONTAL_M = 5.0
# variance (m²) of a believed altitude as a measurement of true altitude plus navigation error
ALTITUDE_FIX_VAR_M2 = 1e-4


@dataclass(frozen=True)
class RadarObservation:
    """One radar measurement with the belief of the UAV that made it.

    ``z: [3]`` = range (m), azimuth, elevation (rad, body frame); ``uav_mean: [5]``,
    ``uav_cov: [5, 5]`` the navigation belief at the measurement time.
    """

    z: FloatArray
    uav_mean: FloatArray
    uav_cov: FloatArray
    sensor_id: int = 0


@dataclass
class UpdateReport:
    used: int = 0
    azimuth_dropped: int = 0
    nis: float = float("nan")
    dof: int = 0


class TargetUKF:
    """Target belief with appended navigation errors; see the module docstring.

    ``mean [5]`` / ``cov [5, 5]`` are the target marginal; ``state`` / ``state_cov`` the full
    augmented belief ``[5 + 5m]``; ``sensors`` lists the UAV ids of the appended blocks.
    """

    def __init__(self, tracker: TrackerConfig, radar: RadarConfig, mean: FloatArray,
                 cov: FloatArray) -> None:
        self.tracker, self.radar = tracker, radar
        self.state = np.asarray(mean, dtype=float).copy()
        self.state_cov = repair_covariance(np.asarray(cov, dtype=float))
        self.sensors: list[int] = []
        self._nav_prior: list[FloatArray] = []
        # block per sensor: navigation error e [5], then (coupled) the true altitude ζ
        self._bs = 6 if tracker.altitude_coupling else 5
        self._last_belief: dict[int, FloatArray] = {}
        self._last_speed: dict[int, float] = {}
        self._weights: dict[int, SigmaWeights] = {}
        r = radar
        self._meas_var = np.array([r.range_var_m2, r.angle_var_rad2, r.angle_var_rad2])

    @property
    def mean(self) -> FloatArray:
        return self.state[:5].copy()

    @property
    def cov(self) -> FloatArray:
        return self.state_cov[:5, :5].copy()

    def _w(self, n: int) -> SigmaWeights:
        if n not in self._weights:
            t = self.tracker
            self._weights[n] = SigmaWeights.merwe(n, t.ukf_alpha, t.ukf_beta, t.ukf_kappa)
        return self._weights[n]

    def _angle_idx(self) -> tuple[int, ...]:
        bs = self._bs
        return (2,) + tuple(5 + bs * k + j for k in range(len(self.sensors)) for j in (3, 4))

    def _err(self, k: int) -> slice:
        return slice(5 + self._bs * k, 10 + self._bs * k)

    def predict(self, dt_s: float, speeds: Mapping[int, float] | None = None) -> None:
        """Propagate by ``dt_s``: the target through its random-walk model, each navigation
        error through its Gauss–Markov decay."""
        n = len(self.state)
        w = self._w(n)
        chi = sigma_points(self.state, self.state_cov, w)
        out = chi.copy()
        out[:, :5] = target_step(chi[:, :5], dt_s)
        q = np.zeros((n, n))
        q[:5, :5] = target_process_noise(self.state, dt_s, self.tracker.accel_std_mps2,
                                         self.tracker.turn_accel_std_radps2)
        if self.sensors:
            phi = float(np.exp(-dt_s / self.tracker.nav_correlation_time_s))
            for k, sid in enumerate(self.sensors):
                sl = self._err(k)
                if self._bs == 6:
                    # ζ flies the UAV model with the believed pitch less its error
                    z = 10 + 6 * k
                    speed = (speeds or {}).get(sid, self._last_speed.get(sid, 0.0))
                    self._last_speed[sid] = speed
                    pitch = self._last_belief[sid][3] - chi[:, 5 + 6 * k + 3]
                    out[:, z] += speed * np.sin(pitch) * dt_s
                    q[z, z] = (self.tracker.climb_noise_mps * dt_s) ** 2
                out[:, sl] *= phi
                q[sl, sl] = (1.0 - phi**2) * self._nav_prior[k]
        self.state, self.state_cov, _ = unscented_transform(out, w, q, self._angle_idx())

    def _ensure_sensor(self, obs: RadarObservation) -> int | None:
        """Index of the sensor's navigation block (appended on first sight), or None."""
        cov = np.asarray(obs.uav_cov, float)
        if not np.any(cov):
            return None
        if obs.sensor_id in self.sensors:
            return self.sensors.index(obs.sensor_id)
        n, bs = len(self.state), self._bs
        block = np.zeros(bs)
        big = np.zeros((n + bs, n + bs))
        big[:n, :n] = self.state_cov
        big[n:n + 5, n:n + 5] = cov
        if bs == 6:
            # ζ = z̄ − e_z exactly; a little slack keeps the block positive definite
            block[5] = obs.uav_mean[2]
            big[n + 5, n + 5] = cov[2, 2] + ALTITUDE_FIX_VAR_M2
            big[n + 5, n + 2] = big[n + 2, n + 5] = -cov[2, 2]
            self._last_belief[obs.sensor_id] = np.asarray(obs.uav_mean, float).copy()
        self.state = np.concatenate([self.state, block])
        self.state_cov = big
        self.sensors.append(obs.sensor_id)
        self._nav_prior.append(cov.copy())
        return len(self.sensors) - 1

    def drop_sensor(self, sensor_id: int) -> None:
        """Marginalise a UAV's navigation error out (it left the formation)."""
        if sensor_id not in self.sensors:
            return
        k, bs = self.sensors.index(sensor_id), self._bs
        keep = np.r_[0:5 + bs * k, 5 + bs * (k + 1):len(self.state)]
        self.state = self.state[keep]
        self.state_cov = self.state_cov[np.ix_(keep, keep)]
        del self.sensors[k]
        del self._nav_prior[k]

    def update(self, observations: Sequence[RadarObservation],
               beliefs: Mapping[int, FloatArray] | None = None) -> UpdateReport:
        """Fuse all measurements of one step; with none, the belief is left as predicted."""
        report = UpdateReport()
        blocks = [self._ensure_sensor(o) for o in observations]
        fixes = [(k, np.asarray(beliefs[sid], float)) for k, sid in enumerate(self.sensors)
                 if self._bs == 6 and beliefs is not None and sid in beliefs]
        for k, b in fixes:
            self._last_belief[self.sensors[k]] = b.copy()
        if not observations and not fixes:
            return report
        n = len(self.state)
        w = self._w(n)
        chi = sigma_points(self.state, self.state_cov, w)
        z_pred_blocks, z_blocks, r_blocks, angle_idx = [], [], [], []
        offset = 0
        for obs, blk in zip(observations, blocks, strict=True):
            uav = np.broadcast_to(np.asarray(obs.uav_mean, float), (chi.shape[0], 5))
            if blk is not None:
                uav = uav - chi[:, self._err(blk)]
            zs = radar_measurement(uav, chi[:, :2])
            rows = [0, 1, 2]
            horiz = float(np.hypot(*_body_horizontal(obs.uav_mean, self.state[:2])))
            if horiz < OVERHEAD_HORIZONTAL_M:
                rows = [0, 2]
                report.azimuth_dropped += 1
            z_pred_blocks.append(zs[:, rows])
            z_blocks.append(np.asarray(obs.z, float)[rows])
            r_blocks.append(np.diag(self._meas_var[rows]))
            angle_idx += [offset + k for k, row in enumerate(rows) if row in MEAS_ANGLE_IDX]
            offset += len(rows)
        for k, b in fixes:
            # the believed altitude is the true one plus the navigation error
            ek = 5 + 6 * k
            z_pred_blocks.append((chi[:, ek + 5] + chi[:, ek + 2])[:, None])
            z_blocks.append(b[2:3])
            r_blocks.append(np.array([[ALTITUDE_FIX_VAR_M2]]))
            offset += 1
        z_sig = np.concatenate(z_pred_blocks, axis=1)
        z_obs = np.concatenate(z_blocks)
        z_hat, s_cov, dz = unscented_transform(z_sig, w, _block_diag(r_blocks), angle_idx)
        ang = self._angle_idx()
        dx = residuals(chi, self.state, ang)
        c = (dx * w.wc[:, None]).T @ dz
        innov = z_obs - z_hat
        innov[angle_idx] = wrap_angle(innov[angle_idx])
        gain = np.linalg.solve(s_cov.T, c.T).T
        self.state = self.state + gain @ innov
        idx = np.asarray(ang)
        self.state[idx] = wrap_angle(self.state[idx])
        self.state_cov = repair_covariance(self.state_cov - gain @ s_cov @ gain.T)
        report.used = len(observations)
        report.dof = len(innov)
        report.nis = float(innov @ np.linalg.solve(s_cov, innov))
        return report


def _body_horizontal(uav_mean: FloatArray, target_xy: FloatArray) -> tuple[float, float]:
    from planner.models import line_of_sight_body

    d = line_of_sight_body(np.asarray(uav_mean, float), np.asarray(target_xy, float))
    return float(d[0]), float(d[1])


def _block_diag(blocks: Sequence[FloatArray]) -> FloatArray:
    size = sum(b.shape[0] for b in blocks)
    out = np.zeros((size, size))
    k = 0
    for b in blocks:
        m = b.shape[0]
        out[k:k + m, k:k + m] = b
        k += m
    return out


@dataclass
class TrackInitializer:
    """Starts a track from the first measurements only (never from the true state).

    Each measurement is inverted to a ground position fix; once fixes span ``init_window_s``
    a straight-line least-squares fit ``p(t) = p_0 + v t`` gives position, speed and heading,
    with the fit's covariance as the initial uncertainty (``ω`` starts at 0).
    :meth:`start_filter` then runs the filter over the window's measurements from that fit.
    """

    tracker: TrackerConfig
    # the window's steps from the first fix on (empty steps before it are not kept)
    steps: list[tuple[float, list[RadarObservation]]] = field(default_factory=list)

    def add(self, t_s: float, observations: Sequence[RadarObservation]) -> None:
        if observations or self.steps:
            self.steps.append((t_s, list(observations)))

    @property
    def ready(self) -> bool:
        seen = [t for t, obs in self.steps if obs]
        return (sum(len(obs) for _, obs in self.steps) >= 3
                and seen[-1] - seen[0] >= self.tracker.init_window_s - 1e-9)

    def start(self) -> tuple[float, FloatArray, FloatArray]:
        """``(t_s, mean [5], cov [5, 5])`` of the fit at the time of the last fix."""
        return self._fit(max(t for t, obs in self.steps if obs))

    def _fit(self, t_ref_s: float) -> tuple[float, FloatArray, FloatArray]:
        t = np.array([t_s for t_s, obs in self.steps for _ in obs]) - t_ref_s
        p = np.array([world_from_measurement(o.uav_mean, o.z)[:2]
                      for _, obs in self.steps for o in obs])
        a = np.stack([np.ones_like(t), t], axis=1)
        coef, *_ = np.linalg.lstsq(a, p, rcond=None)
        res = p - a @ coef
        dof = max(len(t) - 2, 1)
        var = max(float(np.sum(res**2)) / (2 * dof), 1.0)
        cov_coef = var * np.linalg.inv(a.T @ a)
        pos, vel = coef[0], coef[1]
        speed = float(np.hypot(*vel))
        heading = float(np.arctan2(vel[1], vel[0]))
        var_v = float(cov_coef[1, 1])
        var_heading = min(var_v / max(speed, 1.0) ** 2, np.pi**2)
        mean = np.array([pos[0], pos[1], heading, speed, 0.0])
        cov = np.diag([cov_coef[0, 0], cov_coef[0, 0], var_heading, var_v, 0.05**2])
        return t_ref_s, mean, cov

    def start_filter(self, radar: RadarConfig) -> TargetUKF:
        """The filter at the last fix's time, run over the window's measurements.

        It starts at the window's first step from the fit, its covariance widened by the
        number of fixes (the prior then holds about one fix's worth of the same data, so the
        replay counts it nearly once), and fuses each step's measurements in turn. The fixes
        invert each measurement through its elevation, 0.017 rad of noise or about 6 m on the
        ground at 300 m; the filter uses the 0.1 m range and models the navigation errors, so
        the track starts metres closer than the fit alone would put it.
        """
        t0 = self.steps[0][0]
        _, mean, cov = self._fit(t0)
        fixes = sum(len(obs) for _, obs in self.steps)
        widen = np.array([fixes] * 4 + [1.0])  # ω's prior is not from the fit
        cov = cov * np.sqrt(np.outer(widen, widen))
        cov[2, 2] = min(cov[2, 2], (np.pi / 2) ** 2)
        ukf = TargetUKF(self.tracker, radar, mean, cov)
        t_prev = t0
        for t_s, observations in self.steps:
            if t_s > t_prev:
                ukf.predict(t_s - t_prev)
                t_prev = t_s
            ukf.update(observations)
        return ukf
