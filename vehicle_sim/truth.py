"""Ground truth of a scenario: the target's route, noisy UAV motion, navigation error, radar.

These are the simulator's numerics (used by ``vehicle_sim`` and by the offline closed loop);
the estimator never reads them. Every random draw comes from a ``numpy.random.Generator``
passed in, so a seeded run is reproducible.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.angles import FloatArray
from planner.config import AirframeConfig, NavigationConfig, RadarConfig, Scenario, TargetConfig
from planner.models import (
    clip_input,
    in_field_of_view,
    navigation_sigma,
    radar_measurement,
    target_truth_step,
    uav_step,
)


@dataclass(frozen=True)
class RouteCommand:
    accel_mps2: float
    turn_rate_radps: float


def route_command(target: TargetConfig, t_s: float) -> RouteCommand:
    """The route's commanded acceleration and turn rate at time ``t_s`` (zero after its end)."""
    start = 0.0
    for seg in target.route:
        if start <= t_s < start + seg.duration_s:
            return RouteCommand(seg.accel_mps2, seg.turn_rate_radps)
        start += seg.duration_s
    return RouteCommand(0.0, 0.0)


class TargetTruth:
    """The ground vehicle: ``sᵗ = [x, y, θ]`` and its speed, driven along the route.

    Each step applies the paper's model with white input noise ``mᵗ`` (eq. 8):
    ``sᵗ_{k+1} = sᵗ_k + f(sᵗ_k)(uᵗ_k + mᵗ_k)ΔT``.
    """

    def __init__(self, cfg: TargetConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.state = np.array([cfg.initial_xy_m[0], cfg.initial_xy_m[1], cfg.initial_heading_rad])
        self.speed_mps = float(cfg.initial_speed_mps)
        self.turn_rate_radps = 0.0
        self.t_s = 0.0

    def step(self, dt_s: float) -> None:
        cmd = route_command(self.cfg, self.t_s)
        tau = self.cfg.steering_time_constant_s
        if tau > 0.0:
            self.turn_rate_radps += (cmd.turn_rate_radps - self.turn_rate_radps) * (
                1.0 - math.exp(-dt_s / tau))
        else:
            self.turn_rate_radps = cmd.turn_rate_radps
        noise = self.rng.normal(0.0, [self.cfg.speed_noise_mps, self.cfg.turn_noise_radps])
        u = np.array([self.speed_mps, self.turn_rate_radps]) + noise
        self.state = target_truth_step(self.state, u, dt_s)
        self.speed_mps = float(np.clip(self.speed_mps + cmd.accel_mps2 * dt_s,
                                       self.cfg.speed_min_mps, self.cfg.speed_max_mps))
        self.t_s += dt_s

    @property
    def xy_m(self) -> FloatArray:
        return self.state[:2].copy()

    def as_tracker_state(self) -> FloatArray:
        """``[x, y, θ, V, ω]``, the tracker's state layout, for evaluation only."""
        return np.array([*self.state, self.speed_mps, self.turn_rate_radps])


class NavigationError:
    """First-order Gauss–Markov error on ``[x, y, z, φ, β]``.

    .. math:: e_{k+1} = e^{-ΔT/τ} e_k + σ \\sqrt{1 - e^{-2ΔT/τ}}\\, w_k,\\quad w_k \\sim N(0, I)

    Stationary standard deviation σ per component, started from the stationary law.
    """

    def __init__(self, cfg: NavigationConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.sigma = navigation_sigma(cfg)
        self.error = rng.normal(0.0, 1.0, 5) * self.sigma

    def step(self, dt_s: float) -> None:
        phi = math.exp(-dt_s / self.cfg.correlation_time_s)
        self.error = phi * self.error + self.sigma * math.sqrt(1 - phi**2) * self.rng.normal(
            0.0, 1.0, 5
        )


class UavTruth:
    """One UAV's true state, moved by the paper's model with input noise ``m`` (eq. 3)."""

    def __init__(self, initial_state: FloatArray, airframe: AirframeConfig,
                 rng: np.random.Generator) -> None:
        self.state = np.asarray(initial_state, dtype=float).copy()
        self.airframe = airframe
        self.rng = rng
        # the speed flown in the last step (input noise included), as a navigation unit's
        # velocity reports it (the emulators' ODOMETRY does the same)
        self.speed_mps = 0.0

    def step(self, u: FloatArray, dt_s: float) -> None:
        a = self.airframe
        u_applied = clip_input(u, a)
        noise = self.rng.normal(
            0.0, [a.speed_noise_mps, a.pitch_rate_noise_radps, a.yaw_rate_noise_radps]
        )
        self.state = uav_step(self.state, u_applied + noise, dt_s)
        self.speed_mps = float(u_applied[0] + noise[0])
        self.state[3] = float(np.clip(self.state[3], -a.pitch_limit_rad, a.pitch_limit_rad))


def rng_for(seed: int, *key: int) -> np.random.Generator:
    """An independent random stream for one entity of a simulation, ``SeedSequence(seed,
    spawn_key=key)``; the entities' keys are those of :func:`target_rng` and
    :class:`UavStreams`. The offline loop and the emulators draw the same target and
    navigation errors for a seed, and one entity's draws never shift another's."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def target_rng(seed: int) -> np.random.Generator:
    """The target's stream (key ``(0,)``)."""
    return rng_for(seed, 0)


@dataclass
class UavStreams:
    """UAV ``i``'s streams: process noise ``(1, i, 0)``, navigation error ``(1, i, 1)``, radar
    ``(1, i, 2)``, radar latency ``(1, i, 3)`` (its own stream: a latency changes no draw of
    the others)."""

    process: np.random.Generator
    navigation: np.random.Generator
    radar: np.random.Generator
    latency: np.random.Generator

    @classmethod
    def of(cls, seed: int, index: int) -> UavStreams:
        return cls(*(rng_for(seed, 1, index, k) for k in range(4)))


def sample_radar(uav_true: FloatArray, target_xy: FloatArray, radar: RadarConfig,
                 rng: np.random.Generator) -> FloatArray | None:
    """A noisy body-frame radar measurement ``[3]``, or ``None`` outside the HFOV or range.

    The noise is drawn either way, so the stream's later draws do not depend on what the
    radar happened to see."""
    z = radar_measurement(uav_true, target_xy)
    noise = rng.normal(0.0, 1.0, 3)
    if not bool(in_field_of_view(z, radar.mount_yaw_rad, radar.hfov_rad, radar.max_range_m)):
        return None
    std = np.sqrt([radar.range_var_m2, radar.angle_var_rad2, radar.angle_var_rad2])
    return z + noise * std


def initial_uav_states(scenario: Scenario) -> list[FloatArray]:
    """True initial states ``[x, y, z, φ, β]`` of the scenario's UAVs."""
    return [
        np.array([*u.initial_position_m, u.initial_pitch_rad, u.initial_yaw_rad])
        for u in scenario.uavs
    ]
