"""Formation geometry (docs/design.md#formation-geometry) and the configuration optimiser
(docs/design.md#configuration-optimisation, paper eq. 13–18).

A configuration is ``(α, R, δ)``: UAV ``i`` sits at distance ``R`` from the target at angle
``a_i = δ + c_i α``, the offsets ``c_i`` evenly spread over [−1, 1] and ordered outer ones first,
negative before positive (``I = 3``: ``c = (−1, +1, 0)``, the paper's order). Its reference is

.. math::
    s̄_i = [x̃, ỹ, H_i, 0, θ̃]ᵀ + [D_iᵀ, 0, 0, 0]ᵀ,\\quad
    D_i = C(θ̃) [R \\sin a_i, −R \\cos a_i]ᵀ

The optimiser maximises ``log det`` of the position Fisher information over the horizon,

.. math:: J = \\log\\det \\sum_{j=0}^{N} \\sum_i H_{ij}ᵀ Σ_n^{-1} H_{ij},\\quad
          H_{ij} = ∂h(s̄_{ij}, x_j)/∂(x, y)  \\quad [3 × 2]

subject to: every ``|a_i| ≤ α⁺/2 − margin`` (target in every HFOV), ``R_min ≤ R ≤ R_max``, the
outer pair within the communication radius (``2R \\sin α ≤ R⁺ − margin``), neighbours at least
``d_sep`` plus a margin apart (``separation_min_m + separation_margin_m``: slots exactly at the
minimum are broken by any flying error), both in 3-D, chord and height difference (a swarm
stacked in height may stand closer along the arc, and its link spans the heights too), and
every reference clear of every obstacle.
Obstacles are checked over a preview of the predicted track longer than the horizon, with an
allowance ``v τ`` that shrinks to zero at the present (``τ`` = time ahead, ``v`` = how fast
the formation may move), so the formation starts to turn or shrink early instead of jumping.
The FIM and its gradient come from CasADi (one symbolic definition, compiled once per formation
size); the constraints' gradients are analytic. SciPy's SLSQP solves it, warm-started from the
previous step with the change per step bounded by the configured rates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np
from scipy.optimize import minimize

from planner.angles import FloatArray, wrap_angle
from planner.config import FormationConfig, ObstacleConfig, RadarConfig
from planner.fastcall import BufferedFunction
from planner.models import target_step
from planner.obstacle_guard import in_the_way

FEASIBILITY_TOL = 1e-6
PREVIEW_TURN_S = 5.0


def slot_offsets(count: int) -> FloatArray:
    """Offsets ``c_i`` in units of α: ``[count]``, outer first, negative before positive."""
    if count < 1:
        raise ValueError("a formation needs at least one UAV")
    return _slot_offsets(count).copy()


@lru_cache(maxsize=256)
def _slot_offsets(count: int) -> FloatArray:
    # cached: the formation's constraints ask for it at every SLSQP evaluation (44 µs a call)
    if count == 1:
        return np.zeros(1)
    c = np.linspace(-1.0, 1.0, count)
    order = sorted(range(count), key=lambda k: (-round(float(abs(c[k])), 12), float(c[k])))
    out: FloatArray = c[order]
    return out


def formation_angles(alpha_rad: float, rotation_rad: float, count: int) -> FloatArray:
    """``a_i = δ + c_i α``: ``[count]``."""
    return rotation_rad + slot_offsets(count) * alpha_rad


def slot_velocity(angles_rad: FloatArray, range_m: float, speed_mps: float,
                  turn_rate_radps: float) -> tuple[FloatArray, FloatArray]:
    """Body velocity ``(forward, left) [I]`` of slots at ``a_i`` in a formation moving with
    the target: ``[V + ωR cos a, ωR sin a]``."""
    wr = turn_rate_radps * range_m
    return speed_mps + wr * np.cos(angles_rad), wr * np.sin(angles_rad)


def slot_bearings(alpha_rad: float, range_m: float, rotation_rad: float, offsets: FloatArray,
                  speed_mps: float, turn_rate_radps: float) -> tuple[FloatArray, FloatArray]:
    r"""The target's bearing from each slot's boresight, ``b_i [I]``, and its derivatives
    ``∂b_i/∂(α, R, δ) [I, 3]``, for a formation turning with the target.

    A slot at ``a_i = δ + c_i α`` moves with body velocity ``[V + ωR cos a, ωR sin a]``
    (:func:`slot_velocity`), so a UAV holding it flies the course

    .. math:: ψ_i = \operatorname{atan2}(ωR \sin a_i,\ V + ωR \cos a_i)

    off the target's heading, and its side-looking radar sees the target at ``b_i = a_i − ψ_i``
    (``a_i`` when straight). In a turn towards the formation's side (``ω < 0``) both outer
    slots' bearings grow: at 30 m/s, 0.12 rad/s, R = 100 m and α = 0.5 by 0.29 rad, past the
    paper's 0.52 rad half field of view (stress tight turns).
    """
    a = rotation_rad + np.asarray(offsets, float) * alpha_rad
    wr = turn_rate_radps * range_m
    w, u = slot_velocity(a, range_m, speed_mps, turn_rate_radps)
    q = np.maximum(u * u + w * w, 1e-12)
    dpsi_da = wr * (speed_mps * np.cos(a) + wr) / q
    dpsi_dr = turn_rate_radps * speed_mps * np.sin(a) / q
    db_da = 1.0 - dpsi_da
    jac = np.stack([db_da * offsets, -dpsi_dr, db_da], axis=1)
    return a - np.arctan2(u, w), jac


def reference_states(target_mean: FloatArray, alpha_rad: float, range_m: float,
                     rotation_rad: float, altitudes_m: FloatArray) -> FloatArray:
    """Reference states ``s̄_i`` ``[I, 5]`` for a target belief mean ``[x, y, θ, V, ω]``."""
    alt = np.asarray(altitudes_m, float)
    a = formation_angles(alpha_rad, rotation_rad, len(alt))
    th = float(target_mean[2])
    c, s = np.cos(th), np.sin(th)
    dx_body, dy_body = range_m * np.sin(a), -range_m * np.cos(a)
    out = np.zeros((len(alt), 5))
    out[:, 0] = target_mean[0] + c * dx_body - s * dy_body
    out[:, 1] = target_mean[1] + s * dx_body + c * dy_body
    out[:, 2] = alt
    out[:, 4] = th
    return out


def fit_frame(positions_xy: FloatArray, offsets_xy: FloatArray,
              heading_rad: float | None = None) -> tuple[FloatArray, float]:
    r"""The frame ``(x, y, θ)`` that puts slot offsets ``o_i [I, 2]`` (target frame) nearest the
    positions ``p_i [I, 2]``, and the RMS distance left: 2-D Procrustes,

    .. math:: θ = \operatorname{atan2}\Big(\sum_i õ_i × p̃_i,\ \sum_i õ_i · p̃_i\Big),\quad
              c = p̄ − R(θ)\,ō

    with ``õ, p̃`` the centred offsets and positions. A given ``heading_rad`` is used as ``θ``
    (one UAV fixes no heading; without one it is 0).
    """
    p = np.asarray(positions_xy, float)
    o = np.asarray(offsets_xy, float)
    pc, oc = p - p.mean(axis=0), o - o.mean(axis=0)
    if heading_rad is not None:
        th = float(heading_rad)
    elif len(p) < 2:
        th = 0.0
    else:
        th = float(np.arctan2(np.sum(oc[:, 0] * pc[:, 1] - oc[:, 1] * pc[:, 0]),
                              np.sum(oc[:, 0] * pc[:, 0] + oc[:, 1] * pc[:, 1])))
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    centre = p.mean(axis=0) - rot @ o.mean(axis=0)
    resid = p - (centre + o @ rot.T)
    return np.array([centre[0], centre[1], th]), float(np.sqrt(np.mean(np.sum(resid**2, axis=1))))


def reference_inputs(target_mean: FloatArray, alpha_rad: float, range_m: float,
                     rotation_rad: float, count: int) -> FloatArray:
    """Feed-forward inputs ``ū_i = [V_i, 0, ω]`` ``[I, 3]`` that keep the formation.

    A point fixed at ``d = [R sin a, −R cos a]`` in the target's frame moves with body velocity
    ``[V + ωR cos a, ωR sin a]``; its speed is the reference speed, its turn rate ``ω``.
    """
    w = float(target_mean[4])
    a = formation_angles(alpha_rad, rotation_rad, count)
    speed = np.hypot(*slot_velocity(a, range_m, float(target_mean[3]), w))
    return np.stack([speed, np.zeros(count), np.full(count, w)], axis=1)


def predict_track(target_mean: FloatArray, dt_s: float, steps: int) -> FloatArray:
    """Predicted target means ``[steps + 1, 5]`` under the tracker's constant-rate model."""
    out = np.zeros((steps + 1, 5))
    out[0] = target_mean
    for k in range(steps):
        out[k + 1] = target_step(out[k], dt_s)
    return out


def smooth_frame(frame: FloatArray | None, target_mean: FloatArray, dt_s: float,
                 time_constant_s: float, heading_sigma_rad: float = 0.0,
                 heading_sigma_ref_rad: float = 0.0,
                 heading_rate_max_radps: float = 0.0) -> FloatArray:
    """Complementary filter of the formation frame ``[x, y, θ, V, ω]`` (``[5]``).

    .. math:: f^- = g(f, ΔT),\\quad f = f^- + \\frac{ΔT}{τ}(x̃ − f^-)\\ \\text{(θ wrapped)}

    ``g`` is the target model driven by the estimate's own ``V`` and ``ω``, so a steady
    straight or turning motion passes without lag while the estimate's step-to-step noise
    (the radar's angle noise at 300 m slant range moves it by about a metre per step) is
    averaged over ``τ``. With ``τ = 0`` or no previous frame the estimate is returned.

    The heading's gain is further weighted by confidence, ``min(1, (σ_ref / σ_θ)²)`` with
    ``σ_θ`` the estimate's heading standard deviation: a new track's heading (σ ≈ 0.1 rad)
    swings by a tenth of a radian while it settles, which the range (100 m) turns into 10 m
    of reference motion; the frame follows those swings only as the estimate firms up.

    With ``heading_rate_max_radps > 0`` the heading's correction (beyond the estimate's own
    turn rate ``ω``) is at most that rate: when a lagging heading estimate catches up at the end
    of a turn (0.09 rad within a second), the outer UAVs' slots, 100 m out, would otherwise
    swing sideways faster than a UAV limited in yaw rate can follow.
    """
    x = np.asarray(target_mean, float)
    if frame is None or time_constant_s <= 0.0:
        return x.copy()
    pred = frame.copy()
    pred[3:] = x[3:]
    pred = target_step(pred, dt_s)
    gain = min(1.0, dt_s / time_constant_s)
    out: FloatArray = pred + gain * (x - pred)
    if heading_sigma_rad > heading_sigma_ref_rad > 0.0:
        gain *= (heading_sigma_ref_rad / heading_sigma_rad) ** 2
    correction = gain * float(wrap_angle(x[2] - pred[2]))
    if heading_rate_max_radps > 0.0:
        bound = heading_rate_max_radps * dt_s
        correction = min(max(correction, -bound), bound)
    out[2] = float(wrap_angle(pred[2] + correction))
    out[3:] = x[3:]
    return out


@lru_cache(maxsize=64)
def _fim_function(count: int, points: int, range_var: float, angle_var: float) -> ca.Function:
    """CasADi ``(p [3], track [points, 3], alt [count]) -> (logdet, ∇_p logdet [3])``."""
    p = ca.SX.sym("p", 3)
    track = ca.SX.sym("track", points, 3)
    alt = ca.SX.sym("alt", count)
    alpha, rng, delta = p[0], p[1], p[2]
    offsets = slot_offsets(count)
    fim = ca.SX.zeros(2, 2)
    for j in range(points):
        tx, ty, th = track[j, 0], track[j, 1], track[j, 2]
        for i in range(count):
            a = delta + float(offsets[i]) * alpha
            bx, by = rng * ca.sin(a), -rng * ca.cos(a)
            ux = tx + ca.cos(th) * bx - ca.sin(th) * by
            uy = ty + ca.sin(th) * bx + ca.cos(th) * by
            dx, dy, h = tx - ux, ty - uy, alt[i]
            rh2 = dx**2 + dy**2
            r2 = rh2 + h**2
            rh, r = ca.sqrt(rh2), ca.sqrt(r2)
            jac = ca.vertcat(
                ca.horzcat(dx / r, dy / r),
                ca.horzcat(-dy / rh2, dx / rh2),
                ca.horzcat(h * dx / (r2 * rh), h * dy / (r2 * rh)),
            )
            w = ca.diag(ca.vertcat(1.0 / range_var, 1.0 / angle_var, 1.0 / angle_var))
            fim = fim + jac.T @ w @ jac
    logdet = ca.log(fim[0, 0] * fim[1, 1] - fim[0, 1] * fim[1, 0])
    return ca.Function("fim_logdet", [p, track, alt], [logdet, ca.gradient(logdet, p), fim])


def fim_logdet(params: FloatArray, track: FloatArray, altitudes_m: FloatArray,
               radar: RadarConfig) -> tuple[float, FloatArray, FloatArray]:
    """``(log det FIM, gradient [3] w.r.t. (α, R, δ), FIM [2, 2])`` over the track ``[P, ≥3]``.

    Not thread-safe: one set of CasADi buffers per swarm size serves the process (the station
    plans on one thread)."""
    fn = _fim_buffered(len(altitudes_m), track.shape[0], radar.range_var_m2,
                       radar.angle_var_rad2)
    val, grad, fim = fn(params, np.asarray(track, float)[:, :3], altitudes_m)
    return float(val[0, 0]), grad.ravel().copy(), fim.copy()


@lru_cache(maxsize=64)
def _fim_buffered(count: int, points: int, range_var: float, angle_var: float) -> BufferedFunction:
    # through CasADi's buffers: a plain call's conversions were a third of its cost
    return BufferedFunction(_fim_function(count, points, range_var, angle_var))


@dataclass(frozen=True)
class Constraint:
    """Inequality constraints ``g(p) ≥ 0`` with Jacobian ``[m, 3]`` and a name per row."""

    values: FloatArray
    jacobian: FloatArray
    names: tuple[str, ...]


@lru_cache(maxsize=64)
def _height_gaps(altitudes_m: tuple[float, ...]) -> tuple[FloatArray, FloatArray]:
    """Per gap ``k`` (index ``k``, UAVs ``k`` places apart along the arc), the least and the
    largest height difference of such a pair: ``([I], [I])``, index 0 unused."""
    count = len(altitudes_m)
    offs = slot_offsets(count)
    arc = np.rint((offs + 1.0) * (count - 1) / 2).astype(int)  # each UAV's place along the arc
    alt = np.asarray(altitudes_m, float)
    least, most = np.full(count, np.inf), np.zeros(count)
    for i in range(count):
        for j in range(i + 1, count):
            k = abs(int(arc[i] - arc[j]))
            dz = abs(float(alt[i] - alt[j]))
            least[k], most[k] = min(least[k], dz), max(most[k], dz)
    return least, most


def separation_gaps(altitudes_m: tuple[float, ...], required_m: float,
                    chords_grow: bool = True) -> tuple[tuple[int, float], ...]:
    """The separation rows' pairs: ``(k, dz)`` for each gap ``k`` (UAVs ``k`` slots apart along
    the arc, ``1 ≤ k ≤ I − 1``) with ``dz`` the least height difference of such a pair, where it
    can bind: ``dz`` below ``required_m`` (a pair farther apart in height is always clear) and,
    while chords grow with ``k`` (``chords_grow``: ``α ≤ π/2``), below every nearer gap's ``dz``
    (that pair's chord is shorter, so its row is met first). One height for all: ``((1, 0),)``,
    the neighbours' row; a swarm stacked in layers ``required_m`` apart: the gaps between UAVs
    of one layer only."""
    least, _ = _height_gaps(altitudes_m)
    out: list[tuple[int, float]] = []
    bound = required_m
    for k in range(1, len(altitudes_m)):
        if least[k] < bound:
            out.append((k, float(least[k])))
            if chords_grow:
                bound = float(least[k])
    return tuple(out)


def link_gaps(altitudes_m: tuple[float, ...], limit_m: float,
              chord_max_m: FloatArray) -> tuple[tuple[int, float], ...]:
    """The link rows' pairs: ``(k, dz)`` with ``dz`` the largest height difference of a pair
    ``k`` apart along the arc: always the outer pair's gap ``I − 1`` (the paper's row), and
    every other gap whose pair could be farther apart than ``limit_m`` within the bounds
    (``chord_max_m [I]``: each gap's longest chord there)."""
    _, most = _height_gaps(altitudes_m)
    count = len(altitudes_m)
    return tuple((k, float(most[k])) for k in range(1, count)
                 if k == count - 1 or chord_max_m[k] ** 2 + most[k] ** 2 > limit_m**2)


def formation_constraints(params: FloatArray, count: int, cfg: FormationConfig,
                          radar: RadarConfig, preview: FloatArray, preview_tau_s: FloatArray,
                          obstacles: list[ObstacleConfig], slew_mps: float,
                          altitudes_m: FloatArray | None = None) -> Constraint:
    """All constraints of docs/design.md#configuration-optimisation at ``params = (α, R, δ)`` (``g
    ≥ 0`` is feasible). Separation and the link are in 3-D: UAVs at their own heights
    ``altitudes_m`` (``[I]``, default one height) are apart by the chord between their slots
    and their height difference (:func:`separation_gaps`, :func:`link_gaps`)."""
    return formation_constraints_near(params, count, cfg, radar, preview, preview_tau_s,
                                      obstacles, slew_mps, altitudes_m, len(preview))[0]


def formation_constraints_near(params: FloatArray, count: int, cfg: FormationConfig,
                               radar: RadarConfig, preview: FloatArray,
                               preview_tau_s: FloatArray, obstacles: list[ObstacleConfig],
                               slew_mps: float, altitudes_m: FloatArray | None,
                               near_points: int) -> tuple[Constraint, Constraint]:
    """:func:`formation_constraints` over the whole ``preview [P, 5]`` and over its first
    ``near_points`` only, from one evaluation: the rows differ only in the obstacles', each
    the worst of its points, so the two equal two calls to the last bit."""
    alpha, rng, delta = (float(v) for v in params)
    names: list[str] = []
    half = 0.5 * radar.hfov_rad - cfg.hfov_margin_rad
    offs = slot_offsets(count)
    # |b_i| ≤ half in the estimate's turn and straight on: a target that turns may straighten
    # at any moment (in a turn away from the formation's side the bearings shrink, and a
    # formation spread or rotated into that room jumped back when the turn ended)
    rows: list[FloatArray] = []
    row_jacs: list[FloatArray] = []
    for turn in dict.fromkeys((float(preview[0, 4]), 0.0)):
        bearing, d_bearing = slot_bearings(alpha, rng, delta, offs, float(preview[0, 3]), turn)
        # per slot, the rows half − b_i and half + b_i
        row, jac = np.empty(2 * count), np.empty((2 * count, 3))
        row[0::2], row[1::2] = half - bearing, half + bearing
        jac[0::2], jac[1::2] = -d_bearing, d_bearing
        rows.append(row)
        row_jacs.append(jac)
    names += ["hfov"] * sum(len(r) for r in rows)
    if count >= 2:
        heights = tuple((np.zeros(count) if altitudes_m is None
                         else np.asarray(altitudes_m, float)).tolist())
        lim = cfg.comm_radius_m - cfg.comm_margin_m
        required = cfg.planned_separation_m

        def chord(gap: int) -> tuple[float, FloatArray]:
            # c = 2R sin(gap α / (I − 1)) of the pair gap places apart, and ∂c/∂(α, R, δ)
            ang = gap * alpha / (count - 1)
            return 2 * rng * np.sin(ang), np.array(
                [2 * rng * np.cos(ang) * gap / (count - 1), 2 * np.sin(ang), 0.0])

        spread_max = max(0.5 * radar.hfov_rad - cfg.hfov_margin_rad, 0.0)
        chord_max = 2 * cfg.range_max_m * np.sin(np.minimum(
            np.arange(count) * spread_max / (count - 1), 0.5 * np.pi))
        # in 3-D, with dz the pair's height difference: √(c² + dz²) ≤ lim as
        # √(lim² − dz²) − c ≥ 0, and √(c² + dz²) ≥ d_req as c − √(d_req² − dz²) ≥ 0 (both
        # the paper's rows at dz = 0, with a gradient at c = 0 too)
        for gap, dz in link_gaps(heights, lim, chord_max):
            span, dc = chord(gap)
            room = float(np.sqrt(lim**2 - dz**2)) if dz < lim else lim - dz
            rows.append(np.array([room - span]))
            row_jacs.append(-dc[None])
            names.append("comm_radius")
        for gap, dz in separation_gaps(heights, required, spread_max <= 0.5 * np.pi):
            span, dc = chord(gap)
            rows.append(np.array([span - float(np.sqrt(required**2 - dz**2))]))
            row_jacs.append(dc[None])
            names.append("separation")
    near_rows, near_jacs = list(rows), list(row_jacs)
    if obstacles:
        a = delta + offs * alpha  # [I]
        th = preview[:, 2][:, None]  # [P, 1]
        c, s = np.cos(th), np.sin(th)
        bx, by = rng * np.sin(a), -rng * np.cos(a)
        ux = preview[:, 0][:, None] + c * bx - s * by  # [P, I]
        uy = preview[:, 1][:, None] + s * bx + c * by
        # derivatives of the reference position w.r.t. R and the slot angle a
        dux_dr, duy_dr = c * np.sin(a) + s * np.cos(a), s * np.sin(a) - c * np.cos(a)
        dux_da = c * rng * np.cos(a) - s * rng * np.sin(a)
        duy_da = s * rng * np.cos(a) + c * rng * np.sin(a)
        for k, ob in enumerate(obstacles):
            ex, ey = ux - ob.center_xy_m[0], uy - ob.center_xy_m[1]
            dist = np.maximum(np.hypot(ex, ey), 1e-9)
            g = dist - (ob.radius_m + cfg.obstacle_margin_m) + slew_mps * preview_tau_s[:, None]
            nx, ny = ex / dist, ey / dist
            d_da = nx * dux_da + ny * duy_da
            d_r = nx * dux_dr + ny * duy_dr
            # one row per UAV slot: its worst preview point (keeps the problem small)
            i = np.arange(count)
            for points, out, out_jacs in ((len(g), rows, row_jacs),
                                          (near_points, near_rows, near_jacs)):
                j = np.argmin(g[:points], axis=0)
                out.append(g[j, i])
                out_jacs.append(np.stack([d_da[j, i] * offs, d_r[j, i], d_da[j, i]], axis=1))
            names += [f"obstacle_{k}"] * count
    full = Constraint(np.concatenate(rows), np.concatenate(row_jacs), tuple(names))
    if near_points >= len(preview) or not obstacles:
        return full, full
    return full, Constraint(np.concatenate(near_rows), np.concatenate(near_jacs), tuple(names))


@dataclass(frozen=True)
class FormationResult:
    """The chosen configuration; ``feasible`` is False (with the violated constraints named)
    when no configuration satisfies every constraint."""

    alpha_rad: float
    range_m: float
    rotation_rad: float
    angles_rad: FloatArray
    fim_logdet: float
    feasible: bool
    violations: tuple[str, ...] = ()
    iterations: int = 0
    mode: str = "optimise"

    def as_dict(self) -> dict[str, Any]:
        count = len(self.angles_rad)
        return {
            "alpha_rad": [round(float(a), 4) for a in self.angles_rad],
            "range_m": [round(float(self.range_m), 3)] * count,
            "rotation_rad": round(float(self.rotation_rad), 4),
            "spread_rad": round(float(self.alpha_rad), 4),
            "fim_logdet": round(float(self.fim_logdet), 4),
            "feasible": self.feasible,
            "violations": list(self.violations),
            "mode": self.mode,
        }


#: solves between second starts from the default configuration (:meth:`FormationOptimizer.solve`)
DEFAULT_START_EVERY = 10


@dataclass
class FormationOptimizer:
    """Chooses ``(α, R, δ)`` each step; remembers the last solution for warm start and rates."""

    cfg: FormationConfig
    radar: RadarConfig
    horizon: int
    dt_s: float
    obstacles: list[ObstacleConfig] = field(default_factory=list)
    previous: FloatArray | None = None
    goal: FloatArray | None = None
    preview_step_s: float = 1.0
    #: the default configuration is a second start every this many solves (and whenever the
    #: warm start finds nothing feasible); see :meth:`solve`
    default_start_every: int = DEFAULT_START_EVERY
    solves: int = 0
    # the last solve's swarm size and configuration (None after a step without a solve): a
    # change brings the second start back at once
    _setup: tuple[Any, ...] | None = None
    #: solves in a row that found nothing feasible (the wide search's pace, :meth:`solve`)
    infeasible_streak: int = 0

    def reset(self) -> None:
        self.previous = None
        self.goal = None
        self.solves = 0
        self._setup = None
        self.infeasible_streak = 0

    def unsolved(self) -> None:
        """A step planned without a solve (an orbit, a search): the next solve takes the
        second start too, its warm start being older than a step."""
        self._setup = None

    def prepare(self, count: int) -> None:
        """Build the ``log det`` FIM function of a ``count``-UAV swarm now rather than in the
        first step that needs it (0.1–0.2 s of CasADi construction at 24 UAVs)."""
        if count > 0:
            points = predict_track(np.zeros(5), self.dt_s, self.horizon).shape[0]
            _fim_buffered(count, points, self.radar.range_var_m2, self.radar.angle_var_rad2)

    def _relevant_obstacles(self, target_mean: FloatArray,
                            altitudes_m: FloatArray) -> list[ObstacleConfig]:
        reach = (abs(float(target_mean[3])) * self.cfg.preview_s + self.cfg.range_max_m
                 + self.cfg.obstacle_margin_m)
        out = []
        # the others the UAVs fly over, with the obstacle margin to spare
        for ob in in_the_way(self.obstacles, float(np.min(altitudes_m)),
                             self.cfg.obstacle_margin_m):
            d = np.hypot(ob.center_xy_m[0] - target_mean[0], ob.center_xy_m[1] - target_mean[1])
            if d - ob.radius_m <= reach:
                out.append(ob)
        return out

    def _preview(self, target_mean: FloatArray, horizon: FloatArray | None = None,
                 ) -> tuple[FloatArray, FloatArray]:
        """Track points ``[P, 5]`` and their times ahead ``[P]``: the horizon (``horizon``, the
        :func:`predict_track` of ``target_mean`` when given), then one point a second to
        ``preview_s``, with the turn rate fading (time constant ``PREVIEW_TURN_S``) because a
        constant turn extrapolated for 30 s would curl into obstacles."""
        if horizon is None:
            horizon = predict_track(target_mean, self.dt_s, self.horizon)
        taus = np.array([k * self.dt_s for k in range(self.horizon + 1)])
        steps = int(round(self.cfg.preview_s / self.preview_step_s))
        far = np.zeros((steps, 5))
        x = np.asarray(target_mean, float).copy()
        fade = float(np.exp(-self.preview_step_s / PREVIEW_TURN_S))
        for k in range(steps):
            x = target_step(x, self.preview_step_s)
            x[4] *= fade
            far[k] = x
        far_tau = self.preview_step_s * (np.arange(steps) + 1)
        keep = far_tau > taus[-1]
        return np.concatenate([horizon, far[keep]]), np.concatenate([taus, far_tau[keep]])

    def evaluate(self, params: FloatArray, target_mean: FloatArray,
                 altitudes_m: FloatArray) -> tuple[float, Constraint]:
        """``(log det FIM, constraints)`` of a given configuration."""
        track = predict_track(target_mean, self.dt_s, self.horizon)
        val, _, _ = fim_logdet(params, track, altitudes_m, self.radar)
        preview, taus = self._preview(target_mean, horizon=track)
        cons = formation_constraints(params, len(altitudes_m), self.cfg, self.radar, preview, taus,
                                     self._relevant_obstacles(target_mean, altitudes_m),
                                     self._slew_mps(), altitudes_m)
        return val, cons

    def goal_result(self, target_mean: FloatArray, altitudes_m: FloatArray) -> FormationResult:
        """The optimiser's goal (the constrained optimum) after :meth:`solve`, which the applied
        formation approaches at the configured rates."""
        if self.goal is None:
            return self.solve(target_mean, altitudes_m)
        g = self.goal
        val, cons = self.evaluate(g, target_mean, altitudes_m)
        bad = tuple(sorted({n for n, v in zip(cons.names, cons.values, strict=True)
                            if v < -FEASIBILITY_TOL}))
        return FormationResult(g[0], g[1], g[2], formation_angles(g[0], g[2], len(altitudes_m)),
                               val, not bad, bad, 0)

    def _slew_mps(self) -> float:
        cfg = self.cfg
        return min(cfg.range_rate_max_mps, cfg.range_max_m * cfg.angle_rate_max_radps)

    def fixed(self, target_mean: FloatArray, altitudes_m: FloatArray) -> FormationResult:
        """The scenario's fixed configuration (Table 2), with its constraints reported."""
        p = np.array([self.cfg.alpha_rad, self.cfg.range_m, self.cfg.rotation_rad])
        val, cons = self.evaluate(p, target_mean, altitudes_m)
        bad = tuple(sorted({n for n, v in zip(cons.names, cons.values, strict=True)
                            if v < -FEASIBILITY_TOL}))
        return FormationResult(p[0], p[1], p[2], formation_angles(p[0], p[2], len(altitudes_m)),
                               val, not bad, bad, 0, "fixed")

    def solve(self, target_mean: FloatArray, altitudes_m: FloatArray) -> FormationResult:
        """Best configuration for the current target belief, or a clear infeasibility report.

        Two stages: the goal is the constrained optimum (SLSQP, warm-started from the previous
        goal, plus the default configuration as a second start because ``log det`` is not
        concave in ``R``); the applied configuration then moves towards the goal at the
        configured rates, unless that rate-limited step would itself be infeasible, in which
        case the goal is applied at once.

        The second start runs every ``default_start_every`` solves, at once when the warm
        start ends infeasible, and at the first solve after the swarm's size or the
        configuration changed or a step went unsolved (an orbit, a search): from one solve to the
        next the optimum moves by what the target moved, and the warm start follows it. Run
        every step on the shipped scenarios, the two starts met to 2e-11 in every solve but 38
        of the gap's 820 (whose metrics, seeds 1 and 2, are the same either way), and the
        second start was 40 % of the formation's time.

        When neither start is feasible, four more starts spread over the bounds and then the
        horizon's constraints without the far preview's are tried — at the first solve of an
        infeasible streak and with the second start's pace after it (every
        ``default_start_every`` solves, or after a change), not at every solve: the station
        keeps flying its last valid formation meanwhile, and in ring starts the eleven more
        SLSQP runs made an infeasible solve 36–47 ms median, 213 ms at most, and the
        station's real-time step p99 146–159 ms (now 7.4 ms and 123–125 ms). The spreads do
        find what the two starts miss: on stress obstacles_near, seed 3, about 130 s in,
        the warm start (at the default) ended infeasible and they found a goal beside the
        last one; taken one a solve, the first of them (``R_min``) jumped the formation
        43 m and the closest pair came 24.1 m against 35.5.
        """
        if self.cfg.mode == "fixed":
            return self.fixed(target_mean, altitudes_m)
        count = len(altitudes_m)
        alt = np.asarray(altitudes_m, float)
        track = predict_track(target_mean, self.dt_s, self.horizon)
        preview, taus = self._preview(target_mean, horizon=track)
        near_points = len(track)  # the horizon's, the first of the preview's
        obstacles = self._relevant_obstacles(target_mean, altitudes_m)
        slew = self._slew_mps()
        cfg = self.cfg
        half = 0.5 * self.radar.hfov_rad - cfg.hfov_margin_rad
        alpha_hi = max(half, 0.0) if count > 1 else 0.0
        bounds = [(0.0, alpha_hi), (cfg.range_min_m, cfg.range_max_m), (-half, half)]
        lo, hi = np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds])

        last: dict[bytes, tuple[Constraint, Constraint]] = {}

        def both(p: FloatArray) -> tuple[Constraint, Constraint]:
            # SLSQP asks for the values and the Jacobian at the same point one after the
            # other, and the rate-limited step for the preview's and the horizon's at the
            # same point: one evaluation gives all, so it is kept for the next call
            key = np.asarray(p, float).tobytes()
            if key not in last:
                last.clear()
                last[key] = formation_constraints_near(p, count, cfg, self.radar, preview, taus,
                                                       obstacles, slew, alt, near_points)
            return last[key]

        def constraints(p: FloatArray) -> Constraint:
            return both(p)[0]

        def near_constraints(p: FloatArray) -> Constraint:
            return both(p)[1]

        def objective(p: FloatArray) -> tuple[float, FloatArray]:
            val, grad, _ = fim_logdet(p, track, alt, self.radar)
            return -val, -grad

        def run(x0: FloatArray) -> tuple[FloatArray, float, float, int]:
            res = minimize(objective, np.clip(x0, lo, hi), jac=True, method="SLSQP",
                           bounds=bounds,
                           constraints=[{"type": "ineq", "fun": lambda p: constraints(p).values,
                                         "jac": lambda p: constraints(p).jacobian}],
                           options={"maxiter": 40, "ftol": 1e-10})
            x = np.clip(np.asarray(res.x, float), lo, hi)
            worst = float(np.min(constraints(x).values, initial=0.0))
            return x, worst, -float(res.fun), int(res.nit)

        default = np.array([alpha_hi, cfg.range_max_m, 0.0])
        starts = [self.goal] if self.goal is not None else []
        wide = (self.goal is None or (count, self.cfg) != self._setup
                or self.solves % max(1, self.default_start_every) == 0)
        self.solves += 1
        self._setup = (count, self.cfg)
        distinct = self.goal is None or np.max(np.abs(self.goal - default)) > 1e-6
        if wide and distinct:
            starts.append(default)
        candidates = [run(x0) for x0 in starts]
        iters = sum(c[3] for c in candidates)
        feasible = [c for c in candidates if c[1] >= -FEASIBILITY_TOL]
        if not feasible and not wide and distinct:
            candidates.append(run(default))
            iters += candidates[-1][3]
            feasible = [c for c in candidates if c[1] >= -FEASIBILITY_TOL]
        # the wider search where the infeasibility is new, else at the second start's pace
        search = wide or self.infeasible_streak == 0
        if not feasible and search:
            for r in (cfg.range_min_m, 0.5 * (cfg.range_min_m + cfg.range_max_m)):
                for d in (0.5 * half, -0.5 * half):
                    candidates.append(run(np.array([0.5 * alpha_hi, r, d])))
                    iters += candidates[-1][3]
            feasible = [c for c in candidates if c[1] >= -FEASIBILITY_TOL]
        if not feasible and search and len(taus) > self.horizon + 1:
            # the far preview is a forecast; if it cannot be met, keep the present clear
            preview, taus = track, taus[:near_points]
            last.clear()  # the constraints changed with the preview
            candidates += [run(c[0]) for c in list(candidates)] + [run(default)]
            feasible = [c for c in candidates if c[1] >= -FEASIBILITY_TOL]
        self.infeasible_streak = 0 if feasible else self.infeasible_streak + 1
        if not feasible:
            x = max(candidates, key=lambda c: c[1])[0]
            cons = constraints(x)
            bad = tuple(sorted({n for n, v in zip(cons.names, cons.values, strict=True)
                                if v < -FEASIBILITY_TOL}))
            val = fim_logdet(x, track, alt, self.radar)[0]
            return FormationResult(x[0], x[1], x[2], formation_angles(x[0], x[2], count), val,
                                   False, bad, iters)
        goal = max(feasible, key=lambda c: c[2])[0]
        self.goal = goal.copy()
        if self.previous is None:
            # start from the scenario's configured formation (the UAVs' initial positions)
            self.previous = np.array([max(0.0, cfg.alpha_rad),
                                      min(max(cfg.range_m, cfg.range_min_m), cfg.range_max_m),
                                      cfg.rotation_rad])
        applied = goal
        if self.previous is not None:
            rate = np.array([cfg.angle_rate_max_radps, cfg.range_rate_max_mps,
                             cfg.angle_rate_max_radps]) * self.dt_s
            delta = goal - self.previous
            with np.errstate(divide="ignore", invalid="ignore"):
                limits = np.where(np.abs(delta) > 0, rate / np.abs(delta), np.inf)
            lo_s = float(min(1.0, np.min(limits)))

            # no constraint worse than it is now (so a formation that starts outside a margin
            # converges at the configured rates) and, over the horizon, never into an
            # obstacle's margin; the far preview is a forecast that moves with the turn-rate
            # estimate, so a step that leaves it no worse is taken at the configured rate
            # rather than jumping the formation (and every reference) to meet it at once
            prev = constraints(self.previous)
            floor = np.minimum(-FEASIBILITY_TOL, prev.values)
            prev_near = near_constraints(self.previous)
            floor_near = np.where([n.startswith("obstacle") for n in prev_near.names],
                                  -FEASIBILITY_TOL,
                                  np.minimum(-FEASIBILITY_TOL, prev_near.values))
            # the field of view moves with the turn-rate estimate, step by step: it is met at
            # the configured rates, never by a jump (paper_obstacles, seed 1: a formation at
            # the bound jumped 5 m on the estimate's noise, the tracking maximum 3.1 → 5.4 m)
            floor = np.where([n == "hfov" for n in prev.names], -np.inf, floor)
            floor_near = np.where([n == "hfov" for n in prev_near.names], -np.inf, floor_near)

            start = self.previous

            def ok(frac: float) -> bool:
                cand = start + frac * delta
                return bool(np.all(constraints(cand).values >= floor - 1e-9)
                            and np.all(near_constraints(cand).values >= floor_near - 1e-9))

            if not ok(lo_s):
                # the smallest move towards the goal that satisfies every constraint (the goal
                # itself does): a bisection, so the formation jumps no further than it must
                hi_s = 1.0
                for _ in range(8):
                    mid = 0.5 * (lo_s + hi_s)
                    if ok(mid):
                        hi_s = mid
                    else:
                        lo_s = mid
                lo_s = hi_s
            applied = self.previous + lo_s * delta
        self.previous = applied.copy()
        val = fim_logdet(applied, track, alt, self.radar)[0]
        return FormationResult(applied[0], applied[1], applied[2],
                               formation_angles(applied[0], applied[2], count), val, True, (),
                               iters)


#: a stacked swarm's layers, and one layer's neighbours, stand this many ``d_req`` apart (at
#: exactly ``d_req``, UAVs nearly above each other came to 15.05 m of the 15 m minimum: 24
#: UAVs of swarmtrack/bench_e2e.py, 20 s offline, altitudes ±2.7 m)
LAYER_SPACING = 1.25


def widest_spread_rad(cfg: FormationConfig, radar: RadarConfig) -> float:
    """The widest spread ``α`` the bounds allow: the outer slots at the HFOV margin, or their
    chord at the link (less its margin) on ``R = range_max``."""
    half = 0.5 * radar.hfov_rad - cfg.hfov_margin_rad
    link = cfg.comm_radius_m - cfg.comm_margin_m
    return max(min(half, math.asin(min(1.0, 0.5 * link / cfg.range_max_m))), 0.0)


def _widest_chord_m(places: int, count: int, cfg: FormationConfig, alpha_rad: float) -> float:
    """``2R sin(k α / (I − 1))``: slots ``k`` places apart on the arc of spread ``α``,
    ``R = range_max``."""
    return 2.0 * cfg.range_max_m * math.sin(min(places * alpha_rad / (count - 1), 0.5 * math.pi))


def layer_count(count: int, cfg: FormationConfig, radar: RadarConfig) -> int:
    """Height layers for ``count`` UAVs: the fewest ``L`` that put one layer's neighbours
    (``L`` places apart along the widest arc, ``2R sin(L α / (I − 1))``) ``LAYER_SPACING ·
    d_req`` apart, ``d_req = separation_min_m + separation_margin_m``; ``count`` where none."""
    alpha = widest_spread_rad(cfg, radar)
    step = LAYER_SPACING * cfg.planned_separation_m
    for layers in range(1, count):
        if _widest_chord_m(layers, count, cfg, alpha) >= step:
            return layers
    return max(count, 1)


def stacked_altitudes(altitudes_m: FloatArray, cfg: FormationConfig, radar: RadarConfig,
                      band_m: tuple[float, float]) -> FloatArray | None:
    """Heights ``[I]`` (slot order) for a swarm at ``altitudes_m [I]`` whose slots cannot keep
    ``d_req = separation_min_m + separation_margin_m`` on the widest arc the bounds allow
    (:func:`widest_spread_rad`, ``R = range_max``; slots ``k`` places apart along it ``2R
    sin(k α / (I − 1))`` apart); None where they can, or where the stack does not fit
    ``band_m``. :func:`layer_count` layers ``1.25 d_req`` apart, the UAV at arc place ``p`` in
    layer ``p mod L``, centred on the swarm's mean height and moved into the band. Six UAVs at
    one height and the paper's bounds: slots 16.1 m apart (the optimiser's least violation,
    reported infeasible for the whole mission) and pairs 12.4 m close; two layers 25 m apart
    instead."""
    alt = np.asarray(altitudes_m, dtype=float)
    count = len(alt)
    if count < 2:
        return None
    d_req = cfg.planned_separation_m
    alpha = widest_spread_rad(cfg, radar)
    offs = slot_offsets(count)
    place = np.rint((offs + 1.0) * (count - 1) / 2).astype(int)
    apart = [math.hypot(_widest_chord_m(abs(int(place[i] - place[j])), count, cfg, alpha),
                        float(alt[i] - alt[j]))
             for i in range(count) for j in range(i + 1, count)]
    if min(apart) >= d_req:
        return None
    # ≥ 2: one layer would have neighbours 1.25 d_req apart, and they are not d_req apart
    layers = max(layer_count(count, cfg, radar), 2)
    step = LAYER_SPACING * d_req
    heights = float(np.mean(alt)) - 0.5 * step * (layers - 1) + step * (place % layers)
    lo, hi = band_m
    if float(np.ptp(heights)) > hi - lo:
        return None
    heights += max(lo - float(np.min(heights)), 0.0) - max(float(np.max(heights)) - hi, 0.0)
    out: FloatArray = heights
    return out
