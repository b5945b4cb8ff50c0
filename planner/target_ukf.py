"""Unscented Kalman filter for the ground target, fusing radar from several UAVs
(docs/design.md#models,
#beliefs).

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
are drawn jointly over target and navigation errors (docs/design.md#navigation-uncertainty):

.. math:: X = [x; e_1; …; e_m],\\quad e_{i,k+1} = φ e_{i,k} + w,\\ φ = e^{−ΔT/τ},\\
          w ∼ N(0, (1 − φ²) P_i),\\quad z_i = h(s̄_i − e_i, x) + n_i

UAV motion (``tracker.uav_motion_coupling``): the errors alone leave the filter blind to what the
belief's own path says. The UAV's true position ``p_i [3]`` and the wind ``w_i [2]`` it flies
in are appended too; ``p_i`` is flown by the UAV model with its flown speed ``V_i`` (the
navigation unit's, else the commanded one) and the believed attitude less its error, and
each step the believed position is a measurement of truth plus error:

.. math:: p_{i,k+1} = p_{i,k} + (V_i [\\cos φ \\cos β, \\cos φ \\sin β, \\sin φ]ᵀ + [w_i; 0]) ΔT
          + n_p,\\quad (φ, β) = (φ̄_i, β̄_i)_k − (e_{i,φ}, e_{i,β}),\\quad
          w_{i,k+1} = w_{i,k} + n_w,\\qquad \\bar p_i = p_i + e_{i,xyz}

with ``n_p ∼ N(0, ΔT²(σ_V² u uᵀ + σ_s² I))`` (``u`` the flight direction, ``σ_V`` the error of
that speed, ``σ_s`` a slack for motion the model does not have) and
``n_w ∼ N(0, σ_w² ΔT I)``. The believed path then separates the error's fast part from the
smooth true motion; the radar's elevation, which fixes the true altitude above the ground
target, ties the error's slow part and (through the climb ``V sin φ``) the pitch error. The
wind states keep a steady wind from being read as navigation error (without them a 3 m/s
wind took the estimation error RMS of the paper's scenario to 37 m). Block of UAV ``i``:
``[e_i (5), p_i (3), w_i (2)]``.

Sigma points go only where the model is nonlinear. The prediction draws them over the target
(5 states) and carries its cross-covariances by the transform's statistical linearisation;
the UAV blocks are linear but for the small attitude error in the flight direction and take
their Jacobian. The update draws them over the target and the observing UAVs' errors (what
the radar sees), carries the other states by linear regression, ``C_r = P_{r,s} P_{s,s}^{-1}
C_s``, and adds the believed positions, which are linear, exactly. With 24 UAVs (245
states) a step then takes about 6 ms, against 13 ms with sigma points over every state.

A UAV whose navigation covariance is zero adds no states (its error is known to be zero), so
with perfect navigation this is exactly the plain 5-state UKF.

Traps handled: wrapped angle residuals and circular means; covariance repair after each step;
azimuth dropped when the UAV is nearly above the target (``a`` undefined there).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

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
# variance (m²) of a believed position as a measurement of true position plus navigation error:
# the belief is known exactly, this only keeps the joint covariance positive definite
BELIEF_FIX_VAR_M2 = 1e-4
# beliefs extrapolated further than this (s) are no fix at all: on a link losing a fifth of
# its packets the extrapolated fixes made the estimate worse than none (3.0–4.8 m RMS against
# 2.3 m, tests/test_faults_loss.py)
FIX_MAX_AGE_S = 1e-3
NAV_DIM, POS_DIM, WIND_DIM = 5, 3, 2
# a new track's prior is widened by its fix count up to this many (3 UAVs over the 1 s window);
# wider, the prior of a large swarm (24 UAVs: 240 fixes, heading σ 0.6 rad) spreads the
# update's sigma points over 115 states so far that the track diverged at its start
INIT_WIDEN_MAX = 30
# the heading's σ is held below this: a target at rest has no heading, its variance grows
# without bound, and once the sigma points (√5 σ either side, α = 1) reach round the circle
# the wrapped residuals are no Gaussian's: six UAVs orbiting a parked target saw its
# heading σ pass 1.4 rad and the track diverge to 4 km within 1.5 s (issue 16's hostile
# sweep, u6_parked seed 31). 1.2 rad: the points stay within ±2.7 rad of the mean
HEADING_STD_MAX_RAD = 1.2


@dataclass(frozen=True)
class RadarObservation:
    """One radar measurement with the belief of the UAV that made it.

    ``z: [3]`` = range (m), azimuth, elevation (rad, body frame); ``uav_mean: [5]``,
    ``uav_cov: [5, 5]`` the navigation belief at the measurement time; ``pose_spread_s``: 0
    when ``uav_mean`` is the navigation unit's report of that time, else how far the report
    would lie from it, as seconds of the navigation error's random walk (the station's
    interpolation between reports; see :func:`pose_spread_var`).
    """

    z: FloatArray
    uav_mean: FloatArray
    uav_cov: FloatArray
    sensor_id: int = 0
    pose_spread_s: float = 0.0


@dataclass(frozen=True)
class _Rows:
    """The measurement rows an update keeps: their noise ``[r, r]`` and angle positions."""

    r_cov: FloatArray
    angle_idx: tuple[int, ...]


@dataclass
class _Layout:
    """Where an update's observations sit in the state: ``sub`` the indices the radar sees,
    ``with_error [m]`` which observers have a navigation block, ``error_cols [m', 5]`` its
    columns among the sigma points (see :meth:`TargetUKF.update`)."""

    sub: NDArray[np.intp]
    with_error: NDArray[np.bool_]
    error_cols: NDArray[np.intp]
    _rows: dict[bytes, _Rows] = field(default_factory=dict)

    def rows(self, used: NDArray[np.bool_], meas_var: FloatArray) -> _Rows:
        key = used.tobytes()
        if key not in self._rows:
            var = np.broadcast_to(meas_var, used.shape)[used]
            angles = np.broadcast_to(np.arange(3) > 0, used.shape)[used]
            self._rows[key] = _Rows(np.diag(var), tuple(int(i) for i in np.flatnonzero(angles)))
        return self._rows[key]


@dataclass
class UpdateReport:
    used: int = 0
    azimuth_dropped: int = 0
    nis: float = float("nan")
    dof: int = 0


class TargetUKF:
    """Target belief with appended navigation errors; see the module docstring.

    ``mean [5]`` / ``cov [5, 5]`` are the target marginal; ``state`` / ``state_cov`` the full
    augmented belief ``[5 + b m]`` (``b`` = 10 with UAV motion, else 5); ``sensors`` lists the
    UAV ids of the appended blocks.
    """

    def __init__(self, tracker: TrackerConfig, radar: RadarConfig, mean: FloatArray,
                 cov: FloatArray) -> None:
        self.tracker, self.radar = tracker, radar
        self.state = np.asarray(mean, dtype=float).copy()
        self.state_cov = repair_covariance(np.asarray(cov, dtype=float))
        self.sensors: list[int] = []
        self._nav_prior: list[FloatArray] = []
        self._motion = tracker.uav_motion_coupling
        self._bs = NAV_DIM + (POS_DIM + WIND_DIM if self._motion else 0)
        # per sensor, the believed state and commanded speed the next prediction starts from
        self._last_belief: dict[int, FloatArray] = {}
        self._last_speed: dict[int, float] = {}
        # every UAV's speed at the last interval's end (real time), sensors or not yet: one
        # appended by the next update starts its first interval from it
        self.reported_speeds: dict[int, float] = {}
        self._weights: dict[int, SigmaWeights] = {}
        self._layouts: dict[tuple[int, tuple[int | None, ...]], _Layout] = {}
        self._constants: tuple[float, FloatArray, FloatArray] | None = None
        self._constants_key: tuple[int, float] | None = None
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

    def _layout(self, blocks: tuple[int | None, ...]) -> _Layout:
        """Index arrays of an update whose observations come from ``blocks`` (cached)."""
        key = (len(self.sensors), blocks)
        lay = self._layouts.get(key)
        if lay is None:
            observers = sorted({b for b in blocks if b is not None})
            starts = 5 + self._bs * np.asarray(observers, int)
            sub = np.concatenate([np.arange(5), (starts[:, None] + np.arange(NAV_DIM)).ravel()])
            pos = {k: 5 + NAV_DIM * j for j, k in enumerate(observers)}
            with_error = np.array([b is not None for b in blocks], dtype=bool)
            cols = np.array([pos[b] + np.arange(NAV_DIM) for b in blocks if b is not None],
                            int).reshape(-1, NAV_DIM)
            lay = _Layout(sub, with_error, cols)
            if len(self._layouts) > 256:
                self._layouts.clear()
            self._layouts[key] = lay
        return lay

    def _err(self, k: int) -> slice:
        """Sensor ``k``'s navigation error ``e [5]`` in the state."""
        return slice(5 + self._bs * k, 10 + self._bs * k)

    def _pos(self, k: int) -> slice:
        """Sensor ``k``'s true position ``p [3]`` (ENU, m) in the state (with UAV motion)."""
        return slice(10 + self._bs * k, 13 + self._bs * k)

    def _wind(self, k: int) -> slice:
        """Sensor ``k``'s wind ``w [2]`` (east, north; m/s) in the state (with UAV motion)."""
        return slice(13 + self._bs * k, 15 + self._bs * k)

    def predict(self, dt_s: float, speeds: Mapping[int, float] | None = None,
                beliefs: Mapping[int, FloatArray] | None = None,
                speeds_at_ends: bool = False) -> None:
        """Propagate by ``dt_s``: the target through its random-walk model, each navigation
        error through its Gauss–Markov decay and (with UAV motion) each UAV's true position
        through its model at ``speeds[id]``, the speed it flew over this interval (a sensor
        without one keeps its last), along the believed attitude midway through the interval
        when ``beliefs`` (UAV id → believed state ``[5]`` at its end) say where it ended: the
        start's attitude alone cuts every turn short (at the 0.4 rad/s of an orbit, 4 cm a
        step, which the wind and error states took up as a 20 m bias of the target).

        ``speeds_at_ends``: ``speeds`` are what the navigation units reported at the
        interval's end, not the speed flown over it — in real time a setpoint takes effect at
        an unknown moment inside the interval. The interval then flies the mean of the speeds
        reported at its two ends, with the variance ``(ΔV ΔT)²/12`` along the flight direction
        of a change at a uniformly unknown moment: the real-time station's speed commands
        change by 1.2–3.6 m/s a step (RMS; 11 m/s at the 99th percentile under loss and
        jitter), 0.06–0.18 m a step against the model's 0.011 m, and the believed-position
        fixes' NIS rose to 1.7 per degree of freedom. In lockstep and offline a command holds
        over the whole interval and the reported speed is the flown one.

        The target (5 states) takes the unscented transform; its cross-covariances follow
        the transform's statistical linearisation ``A = C_{x'x} P_{xx}^{-1}``. The UAV blocks
        are linear but for the attitude error in the flight direction (10⁻² rad), so they
        take their Jacobian ``F_k`` at the mean: ``P' = F P Fᵀ + Q`` block by block, which
        costs ``O(n²)`` instead of the ``O(n³)`` of sigma points over all ``n`` states.
        """
        w = self._w(5)
        mean_t, cov_t = self.state[:5], self.state_cov[:5, :5]
        chi = sigma_points(mean_t, cov_t, w)
        q_t = target_process_noise(mean_t, dt_s, self.tracker.accel_std_mps2,
                                   self.tracker.turn_accel_std_radps2)
        new_t, new_cov_t, dev = unscented_transform(target_step(chi, dt_s), w, q_t,
                                                    TARGET_ANGLE_IDX)
        m = len(self.sensors)
        if m == 0:
            self.state, self.state_cov = new_t, _bounded_heading(new_cov_t)
            return
        dx = residuals(chi, mean_t, TARGET_ANGLE_IDX)
        a_t = np.linalg.solve(cov_t.T, ((dev * w.wc[:, None]).T @ dx).T).T
        blocks, f, q = self._block_step(dt_s, speeds or {}, beliefs or {}, speeds_at_ends)
        # F P Fᵀ with F = blockdiag(f): F applied to the rows twice, as m small products
        # (einsum over the [m, b, m, b] blocks took 4 ms of 5.6 at 48 UAVs)
        fp_ut = _rows_by_blocks(f, self.state_cov[5:, :5])
        fp_uu = _rows_by_blocks(f, self.state_cov[5:, 5:])
        uu4 = _rows_by_blocks(f, fp_uu.T).reshape(m, self._bs, m, self._bs)
        uu4[np.arange(m), :, np.arange(m), :] += q
        new_uu = uu4.reshape(m * self._bs, m * self._bs)
        cov = np.empty_like(self.state_cov)
        cov[:5, :5] = new_cov_t
        cov[:5, 5:] = a_t @ fp_ut.T
        cov[5:, :5] = cov[:5, 5:].T
        cov[5:, 5:] = 0.5 * (new_uu + new_uu.T)
        self.state = np.concatenate([new_t, blocks.ravel()])
        self.state_cov = _bounded_heading(cov)

    def predicted(self, dt_s: float) -> tuple[FloatArray, FloatArray]:
        """The target's mean ``[5]`` and covariance ``[5, 5]`` ``dt_s`` ahead, the filter
        unchanged: the target marginal of :meth:`predict` (its model reads no UAV state),
        for a control step ahead of the fusion horizon."""
        if dt_s <= 0.0:
            return self.mean, self.cov
        w = self._w(5)
        mean_t, cov_t = self.state[:5], self.state_cov[:5, :5]
        chi = sigma_points(mean_t, cov_t, w)
        q_t = target_process_noise(mean_t, dt_s, self.tracker.accel_std_mps2,
                                   self.tracker.turn_accel_std_radps2)
        mean, cov, _ = unscented_transform(target_step(chi, dt_s), w, q_t, TARGET_ANGLE_IDX)
        return mean, cov

    def _block_constants(self, dt_s: float) -> tuple[float, FloatArray, FloatArray]:
        """``φ`` and fresh copies of the UAV blocks' Jacobian and process noise ``[m, b, b]``
        with their constant parts filled in (cached per ``dt_s`` until a block comes or
        goes)."""
        m, bs, t = len(self.sensors), self._bs, self.tracker
        key = (m, dt_s)
        if self._constants_key != key or self._constants is None:
            phi = float(np.exp(-dt_s / t.nav_correlation_time_s))
            f = np.zeros((m, bs, bs))
            f[:, :NAV_DIM, :NAV_DIM] = phi * np.eye(NAV_DIM)
            q = np.zeros((m, bs, bs))
            if self._motion:
                pos, wind = slice(NAV_DIM, NAV_DIM + POS_DIM), slice(NAV_DIM + POS_DIM, bs)
                f[:, pos, pos] = np.eye(POS_DIM)
                f[:, NAV_DIM:NAV_DIM + WIND_DIM, wind] = dt_s * np.eye(WIND_DIM)
                f[:, wind, wind] = np.eye(WIND_DIM)
                q[:, wind, wind] = t.uav_wind_walk_mps**2 * dt_s * np.eye(WIND_DIM)
            q[:, :NAV_DIM, :NAV_DIM] = (1.0 - phi**2) * np.stack(self._nav_prior)
            self._constants, self._constants_key = (phi, f, q), key
        phi, f, q = self._constants
        return phi, f.copy(), q.copy()

    def _block_step(self, dt_s: float, speeds: Mapping[int, float],
                    ends: Mapping[int, FloatArray], speeds_at_ends: bool = False,
                    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Every UAV block's mean moved by ``dt_s`` ``[m, b]``, its Jacobian ``[m, b, b]`` and
        process noise ``[m, b, b]`` (see :meth:`predict`)."""
        m, bs = len(self.sensors), self._bs
        t = self.tracker
        blocks = self.state[5:].reshape(m, bs).copy()
        phi, f, q = self._block_constants(dt_s)
        if self._motion:
            change = np.zeros(m)
            if speeds_at_ends:
                # the last interval's end is this one's start; a sensor without a speed now
                # holds the one it ended the last interval with
                prev = self.reported_speeds
                end = np.array([speeds.get(sid, prev.get(sid, self._last_speed[sid]))
                                for sid in self.sensors])
                start = np.array([prev.get(sid, float(e))
                                  for sid, e in zip(self.sensors, end, strict=True)])
                change = end - start
                v = 0.5 * (end + start)
                self.reported_speeds = {**prev, **{k: float(x) for k, x in speeds.items()}}
            else:
                v = np.array([speeds.get(sid, self._last_speed[sid]) for sid in self.sensors])
            for sid, speed in zip(self.sensors, v, strict=True):
                self._last_speed[sid] = float(speed)
            believed = np.stack([_midway(self._last_belief[sid][3:5], ends.get(sid))
                                 for sid in self.sensors])
            attitude = believed - blocks[:, 3:5]  # true (φ, β)
            pitch, yaw = attitude[:, 0], attitude[:, 1]
            pos = slice(NAV_DIM, NAV_DIM + POS_DIM)
            blocks[:, pos] += (v * dt_s)[:, None] * _direction(attitude)
            blocks[:, NAV_DIM:NAV_DIM + WIND_DIM] += dt_s * blocks[:, NAV_DIM + POS_DIM:]
            # ∂p'/∂(e_φ, e_β) = −V ΔT ∂u/∂(φ, β)
            vdt = (v * dt_s)[:, None]
            sp, cp, sy, cy = np.sin(pitch), np.cos(pitch), np.sin(yaw), np.cos(yaw)
            f[:, pos, 3] = -vdt * np.stack([-sp * cy, -sp * sy, cp], axis=1)
            f[:, pos, 4] = -vdt * np.stack([-cp * sy, cp * cy, np.zeros(m)], axis=1)
            u = _direction(believed)
            along = t.uav_speed_std_mps**2 + change**2 / 12.0
            q[:, pos, pos] = dt_s**2 * (along[:, None, None] * u[:, :, None] * u[:, None, :]
                                        + t.uav_motion_slack_mps**2 * np.eye(POS_DIM))
        blocks[:, :NAV_DIM] *= phi
        return blocks, f, q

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
        big[n:n + NAV_DIM, n:n + NAV_DIM] = cov
        if self._motion:
            # p = s̄_xyz − e_xyz exactly; the fix variance keeps the block positive definite
            p = slice(n + NAV_DIM, n + NAV_DIM + POS_DIM)
            block[p.start - n:p.stop - n] = obs.uav_mean[:3]
            big[n + NAV_DIM + POS_DIM:, n + NAV_DIM + POS_DIM:] = (
                self.tracker.uav_wind_std_mps**2 * np.eye(WIND_DIM))
            big[p, p] = cov[:3, :3] + BELIEF_FIX_VAR_M2 * np.eye(POS_DIM)
            big[p, n:n + NAV_DIM] = -cov[:3, :]
            big[n:n + NAV_DIM, p] = -cov[:, :3]
            self._last_belief[obs.sensor_id] = np.asarray(obs.uav_mean, float).copy()
            self._last_speed.setdefault(obs.sensor_id, 0.0)
        self.state = np.concatenate([self.state, block])
        self.state_cov = big
        self.sensors.append(obs.sensor_id)
        self._nav_prior.append(cov.copy())
        self._constants_key = None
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
        self._constants_key = None
        self._last_belief.pop(sensor_id, None)
        self._last_speed.pop(sensor_id, None)

    def update(self, observations: Sequence[RadarObservation],
               beliefs: Mapping[int, FloatArray] | None = None,
               belief_ages_s: Mapping[int, float] | None = None) -> UpdateReport:
        """Fuse all measurements of one step; with none, the belief is left as predicted.

        ``beliefs`` (UAV id → believed state ``[5]`` now) are, with UAV motion, the
        measurements ``s̄_xyz = p + e_xyz`` of the sensors already in the state. A belief
        extrapolated from a report more than ``FIX_MAX_AGE_S`` old (``belief_ages_s[id]``: a
        station on a lossy or asynchronous link) is no fix."""
        report = UpdateReport()
        blocks = [self._ensure_sensor(o) for o in observations]
        ages = belief_ages_s or {}
        fixes = [(k, np.asarray(beliefs[sid], float)) for k, sid in enumerate(self.sensors)
                 if self._motion and beliefs is not None and sid in beliefs
                 and ages.get(sid, 0.0) <= FIX_MAX_AGE_S]
        for sid, b in (beliefs or {}).items() if self._motion else ():
            if sid in self._last_belief:
                self._last_belief[sid] = np.asarray(b, float).copy()
        if not observations and not fixes:
            return report
        # sigma points over the states the radar sees: the target and the observers' errors
        lay = self._layout(tuple(blocks))
        w = self._w(len(lay.sub))
        p_ss = self.state_cov[np.ix_(lay.sub, lay.sub)]
        chi = sigma_points(self.state[lay.sub], p_ss, w)
        n = len(self.state)
        if observations:
            # every observation at once: the UAVs' true states [S, m, 5] at the sigma points
            means = np.stack([np.asarray(o.uav_mean, float) for o in observations])
            uav = np.broadcast_to(means, (chi.shape[0], *means.shape)).copy()
            uav[:, lay.with_error] -= chi[:, lay.error_cols]
            zs = radar_measurement(uav, chi[:, None, :2])
            used = np.ones((len(observations), 3), dtype=bool)
            # the azimuth is undefined with the UAV above the target: ρ cos e small
            used[:, 1] = zs[0, :, 0] * np.cos(zs[0, :, 2]) >= OVERHEAD_HORIZONTAL_M
            report.azimuth_dropped = int(np.sum(~used[:, 1]))
            rows = lay.rows(used, self._meas_var)
            r_cov = rows.r_cov
            if any(o.pose_spread_s > 0.0 for o in observations):
                spread = pose_spread_var(observations, self.tracker.nav_correlation_time_s)
                r_cov = r_cov + np.diag(spread[used])
            z_hat, s_cov, dz = unscented_transform(zs[:, used], w, r_cov, rows.angle_idx)
            dx = residuals(chi, self.state[lay.sub], TARGET_ANGLE_IDX)
            c_sub = (dx * w.wc[:, None]).T @ dz
            if len(lay.sub) == n:
                c = c_sub
            else:
                # the other states' cross-covariance by linear regression on the seen ones
                c = self.state_cov[:, lay.sub] @ np.linalg.solve(p_ss, c_sub)
                c[lay.sub] = c_sub
            innov = np.stack([np.asarray(o.z, float) for o in observations])[used] - z_hat
            ang = np.asarray(rows.angle_idx, int)
            innov[ang] = wrap_angle(innov[ang])
        else:
            c, s_cov, innov = np.zeros((n, 0)), np.zeros((0, 0)), np.zeros(0)
        if fixes:
            # the believed positions: linear, p + e_xyz, so exact without sigma points
            ks = np.array([k for k, _ in fixes])
            e_idx = ((5 + self._bs * ks)[:, None] + np.arange(POS_DIM)).ravel()
            p_idx = e_idx + NAV_DIM
            ph = self.state_cov[:, e_idx] + self.state_cov[:, p_idx]
            s_rf = c[e_idx] + c[p_idx]
            s_ff = ph[e_idx] + ph[p_idx] + BELIEF_FIX_VAR_M2 * np.eye(len(e_idx))
            m_r = len(innov)
            full = np.empty((m_r + len(e_idx), m_r + len(e_idx)))
            full[:m_r, :m_r], full[:m_r, m_r:], full[m_r:, :m_r] = s_cov, s_rf.T, s_rf
            full[m_r:, m_r:] = s_ff
            s_cov = full
            c = np.concatenate([c, ph], axis=1)
            fix_innov = (np.concatenate([b[:3] for _, b in fixes])
                         - self.state[e_idx] - self.state[p_idx])
            innov = np.concatenate([innov, fix_innov])
        # S⁻¹ [Cᵀ | ν] in one solve: the gain and the NIS
        sol = np.linalg.solve(s_cov, np.concatenate([c.T, innov[:, None]], axis=1))
        gain = sol[:, :-1].T
        self.state = self.state + gain @ innov
        self.state[2] = wrap_angle(self.state[2])
        self.state_cov = _bounded_heading(repair_covariance(self.state_cov - gain @ c.T))
        report.nis = float(innov @ sol[:, -1])
        report.used = len(observations)
        report.dof = len(innov)
        return report


def pose_spread_var(observations: Sequence[RadarObservation], tau_s: float) -> FloatArray:
    """``[m, 3]``: the variance each measurement gains because its UAV's pose is not a report
    of its time but lies ``b`` = ``pose_spread_s`` from one.

    The navigation error is Gauss–Markov with stationary variances ``r`` (``uav_cov``'s
    diagonal) and correlation time ``τ``: over short gaps a random walk of intensity
    ``q = 2 r / τ`` per second, so the report differs from the interpolated pose by variance
    ``q b`` per component. Seen along the line of sight (elevation ``ε``, slant range ``ρ``):

        σ²_ρ = b (q_h cos²ε + q_z sin²ε),   σ²_az = b (q_h / (ρ cos ε)² + q_β),
        σ²_el = b ((q_h sin²ε + q_z cos²ε) / ρ² + q_φ)

    The range is what it matters for: at the paper's 0.1 m of range noise, a pose halfway
    through a lost report (b = 0.05 s) adds about 0.02 m² to its 0.01 m² variance. The
    effect on the estimate is small at the paper's figures (a synthetic 30 % of lost reports
    moved neither RMS nor NEES; the real-time station's returns between reports have NIS 1.02
    per degree of freedom with it): what made that filter overconfident was the speed
    changing inside an interval (:meth:`TargetUKF.predict`, ``speeds_at_ends``).
    """
    b = np.array([o.pose_spread_s for o in observations])[:, None]
    q = 2.0 * np.stack([np.diag(np.asarray(o.uav_cov, float)) for o in observations]) / tau_s
    z = np.stack([np.asarray(o.z, float) for o in observations])
    q_h, q_z = 0.5 * (q[:, 0] + q[:, 1]), q[:, 2]
    rho2 = np.maximum(z[:, 0], 1.0) ** 2
    ce2, se2 = np.cos(z[:, 2]) ** 2, np.sin(z[:, 2]) ** 2
    out: FloatArray = np.maximum(b, 0.0) * np.stack([
        q_h * ce2 + q_z * se2,
        q_h / np.maximum(rho2 * ce2, OVERHEAD_HORIZONTAL_M**2) + q[:, 4],
        (q_h * se2 + q_z * ce2) / rho2 + q[:, 3]], axis=1)
    return out


def _bounded_heading(cov: FloatArray) -> FloatArray:
    """``cov [n, n]`` with the heading's σ scaled down to ``HEADING_STD_MAX_RAD`` if above
    (``D P D``, ``D`` the identity but the heading's factor: still positive definite, every
    correlation kept)."""
    var = float(cov[2, 2])
    if var <= HEADING_STD_MAX_RAD**2:
        return cov
    f = HEADING_STD_MAX_RAD / np.sqrt(var)
    out = cov.copy()
    out[2, :] *= f
    out[:, 2] *= f
    return out


def _rows_by_blocks(f: FloatArray, x: FloatArray) -> FloatArray:
    """``F X`` for ``F = blockdiag(f_1, …, f_m)``, ``f [m, b, b]``, ``x [m b, k]``: ``[m b, k]``."""
    m, b, _ = f.shape
    out: FloatArray = np.matmul(f, x.reshape(m, b, -1)).reshape(m * b, -1)
    return out


def _direction(attitude: FloatArray) -> FloatArray:
    """Flight direction ``[cos φ cos β, cos φ sin β, sin φ]`` of ``attitude [..., 2]`` =
    ``(φ, β)``: ``[..., 3]``."""
    a = np.asarray(attitude, float)
    pitch, yaw = a[..., 0], a[..., 1]
    return np.stack([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)],
                    axis=-1)


@dataclass
class InitStep:
    """One step of a track's init window (the arguments of :meth:`TrackInitializer.add`)."""

    t_s: float
    observations: list[RadarObservation]
    beliefs: dict[int, FloatArray]
    speeds: dict[int, float]
    belief_ages_s: dict[int, float] = field(default_factory=dict)


#: the fitted speed, in standard deviations, above which a track starts before
#: ``init_window_max_s`` (its heading then within about 0.1 rad), and below which one
#: started at ``init_window_max_s`` starts at rest, without a heading
HEADING_OBSERVABLE_SIGMAS = 10.0
AT_REST_SIGMAS = 3.0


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
    steps: list[InitStep] = field(default_factory=list)

    def add(self, t_s: float, observations: Sequence[RadarObservation],
            beliefs: Mapping[int, FloatArray] | None = None,
            speeds: Mapping[int, float] | None = None,
            belief_ages_s: Mapping[int, float] | None = None) -> None:
        """One step's measurements, with the UAVs' beliefs then (and their ages) and the
        speeds flown up to it (see :meth:`TargetUKF.predict` and :meth:`TargetUKF.update`)."""
        if observations or self.steps:
            self.steps.append(InitStep(t_s, list(observations), dict(beliefs or {}),
                                       dict(speeds or {}), dict(belief_ages_s or {})))

    @property
    def ready(self) -> bool:
        """Fixes span ``init_window_s`` and the fit's heading is observable (its speed at
        least ``HEADING_OBSERVABLE_SIGMAS`` standard deviations), or they span
        ``init_window_max_s`` (a slow or stopped target; below ``AT_REST_SIGMAS`` it starts
        at rest, without a heading)."""
        seen = [st.t_s for st in self.steps if st.observations]
        if sum(len(st.observations) for st in self.steps) < 3:
            return False
        span = seen[-1] - seen[0]
        if span < self.tracker.init_window_s - 1e-9:
            return False
        return (span >= self.tracker.init_window_max_s - 1e-9
                or self._speed_sigmas() >= HEADING_OBSERVABLE_SIGMAS)

    def _speed_sigmas(self) -> float:
        """The fitted speed in standard deviations of its fit."""
        _, mean, cov = self._fit(max(st.t_s for st in self.steps if st.observations))
        return float(mean[3] / max(np.sqrt(cov[3, 3]), 1e-9))

    def start(self) -> tuple[float, FloatArray, FloatArray]:
        """``(t_s, mean [5], cov [5, 5])`` of the fit at the time of the last fix."""
        return self._fit(max(st.t_s for st in self.steps if st.observations))

    def _fit(self, t_ref_s: float) -> tuple[float, FloatArray, FloatArray]:
        t = np.array([st.t_s for st in self.steps for _ in st.observations]) - t_ref_s
        p = np.array([world_from_measurement(o.uav_mean, o.z)[:2]
                      for st in self.steps for o in st.observations])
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

    def start_filter(self, radar: RadarConfig, speeds_at_ends: bool = False) -> TargetUKF:
        """The filter at the last fix's time, run over the window's measurements.

        A start whose heading is not yet observable (at ``init_window_max_s``: a slow or
        stopped target) is the fit at the last fix, without the replay. Otherwise it starts
        at the window's first step from the fit, its covariance widened by the number of
        fixes up to ``INIT_WIDEN_MAX`` (the prior then holds about one fix's worth of the
        same data, so the replay counts it nearly once), and fuses each step's measurements
        in turn. The fixes invert each measurement through its elevation, 0.017 rad of noise
        or about 6 m on the ground at 300 m; the filter uses the 0.1 m range and models the
        navigation errors, so the track starts metres closer than the fit alone would put it.
        """
        sigmas = self._speed_sigmas()
        if sigmas < HEADING_OBSERVABLE_SIGMAS:
            # a slow target's heading is too uncertain for the replay: its widened prior's
            # sigma points span negative speeds, and 3 m/s starts diverged within the window
            # (-50 m/s, 106 m off after 5 s). The fit at the last fix, taken once instead
            _, mean, cov = self.start()
            if sigmas < AT_REST_SIGMAS:
                # no heading in the data: a target at rest, its speed only bounded by the fit
                cov[3, 3] += mean[3] ** 2
                mean[2], mean[3], cov[2, 2] = 0.0, 0.0, np.pi**2
            return TargetUKF(self.tracker, radar, mean, cov)
        t0 = self.steps[0].t_s
        _, mean, cov = self._fit(t0)
        fixes = sum(len(st.observations) for st in self.steps)
        widen = np.array([min(fixes, INIT_WIDEN_MAX)] * 4 + [1.0])  # ω's is not from the fit
        cov = cov * np.sqrt(np.outer(widen, widen))
        cov[2, 2] = min(cov[2, 2], (np.pi / 2) ** 2)
        ukf = TargetUKF(self.tracker, radar, mean, cov)
        t_prev = t0
        for st in self.steps:
            if st.t_s > t_prev:
                ukf.predict(st.t_s - t_prev, st.speeds, st.beliefs, speeds_at_ends)
                t_prev = st.t_s
            ukf.update(st.observations, st.beliefs, st.belief_ages_s)
        return ukf


def _midway(start: FloatArray, end: FloatArray | None) -> FloatArray:
    """The attitude ``(φ, β)`` midway from ``start`` to the belief ``end`` (``[5]``; yaw on the
    shorter arc), or ``start`` without an end."""
    if end is None:
        return start
    e = np.asarray(end, float)[3:5]
    out: FloatArray = start + 0.5 * np.array([e[0] - start[0], float(wrap_angle(e[1] - start[1]))])
    return out
