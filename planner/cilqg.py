"""Constrained iterative LQG in belief space (paper §5, Algorithm 1; SPEC §6).

Notation: ``b_j [20]`` beliefs for ``j = 0..N``, ``u_j [3]`` inputs for ``j = 0..N−1``,
``A_j = ∂F/∂b [20, 20]``, ``B_j = ∂F/∂u [20, 3]``, gains ``k_j [3]`` (``K_C``) and
``K_j [3, 20]`` (``K_A``). Costs and constraints come from :class:`TrackingProblem`; the
constraints enter as exponential barriers with the Gauss–Newton Hessian.

Backward pass (from ``V_x = ℓ^N_b``, ``V_{xx} = ℓ^N_{bb}``):

.. math::
    Q_x = ℓ_b + A^T V_x,\\ Q_u = ℓ_u + B^T V_x,\\ Q_{xx} = ℓ_{bb} + A^T V_{xx} A,\\
    Q_{uu} = ℓ_{uu} + B^T V_{xx} B + μI,\\ Q_{ux} = ℓ_{ub} + B^T V_{xx} A

    k = −Q_{uu}^{-1} Q_u,\\ K = −Q_{uu}^{-1} Q_{ux},\\
    V_x = Q_x + K^T Q_{uu} k + K^T Q_u + Q_{ux}^T k,\\
    V_{xx} = Q_{xx} + K^T Q_{uu} K + K^T Q_{ux} + Q_{ux}^T K

Box-kept step (after control-limited DDP, Tassa, Mansard & Todorov 2014, with one
active-set pass instead of their projected Newton): where ``ū + k`` would pass an input bound
by more than ``box_trigger`` barrier scales (``F > 10``: the barrier there is ``e^{10 q_2}``
times its value at the bound, and the quadratic model is blind to it), those passing inputs
are clamped to their bounds (one already past its bound stays where it is: a step never
moves an input against its Newton direction), the others re-solved with them fixed
(``k_F = −Q_{uu,FF}^{-1}(Q_{u,F} + Q_{uu,FC} k_C)``, kept within the trigger box the same
way), and the clamped rows of ``K`` are zero. Should that step not lower the stage's model
``k^T Q_u + ½ k^T Q_{uu} k``, the Newton step scaled uniformly into the trigger box is taken
instead, so the expected reduction stays positive. A UAV far off its reference otherwise asks
for ten times its turn-rate bound, the cost of that step is 10⁹ times too high, and the line
search halves it six times, iteration after iteration (20 iterations without converging,
against 2–7). The price: an input whose Newton target stays that far past its bound ends at
the bound, not at the soft optimum slightly beyond it, which is where the flown command is
clipped anyway (the flown inputs' cost is compared in the tests). Smaller overshoots are left
to the line search. The value update above holds for any ``k``, ``K``.

Forward pass: ``u_j = ū_j + λ k_j + K_j (b_j − b̄_j)`` with backtracking ``λ ∈ {1, ½, …}``
accepted when the cost falls by at least 10 % of the expected reduction
``ΔV(λ) = −(λ Σ k^T Q_u + ½ λ² Σ k^T Q_{uu} k)``. It stops when the expected reduction is
below ``tolerance × max(1, J)`` (relative). ``μ`` (the ``Q_uu`` regularisation) grows when ``Q_uu`` is not positive
definite or no step is accepted, and shrinks after a success.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.angles import FloatArray, wrap_angle
from planner.fastcall import BufferedFunction
from planner.tracking_problem import NB, NU, TrackingProblem


@dataclass(frozen=True)
class ControlResult:
    """A solve's outcome. ``inputs [N, 3]`` are always finite; ``fallback`` says whether the
    solver failed and the (clipped) reference inputs were returned instead."""

    inputs: FloatArray
    beliefs: FloatArray
    cost: float
    tracking_cost: float
    iterations: int
    converged: bool
    fallback: bool = False
    message: str = ""


#: how far (in barrier scales, ``F``) a step may ask an input past its bound before it is
#: box-kept; ``math.inf``: never
BOX_TRIGGER = 10.0


def keep_in_box(k: FloatArray, gain: FloatArray, quu: FloatArray, qu: FloatArray,
                qux: FloatArray, u_nom: FloatArray, lo: FloatArray, hi: FloatArray,
                slack: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The step ``k [M, 3]``, ``K [M, 3, 20]`` of each UAV whose ``u_nom + k`` passes
    ``[lo − slack, hi + slack]``, replaced by the box-kept one (module docstring); the others
    are returned as they came. ``quu [M, 3, 3]``, ``qu [M, 3]``, ``qux [M, 3, 20]``,
    ``u_nom [M, 3]``."""
    box_lo, box_hi = lo - slack, hi + slack
    target = u_nom + k
    passing = (target > box_hi) | (target < box_lo)
    if not passing.any():
        return k, gain
    rows = np.flatnonzero(passing.any(axis=1))
    k, gain = k.copy(), gain.copy()
    newton, pas, un, h, q = k[rows], passing[rows], u_nom[rows], quu[rows], qu[rows]
    free = ~pas
    k_c = np.where(pas, _towards(un, newton, lo, hi), 0.0)
    both = free[:, :, None] & free[:, None, :]
    h_inv = np.linalg.inv(np.where(both, h, 0.0) + np.eye(NU) * pas[:, None, :])
    r = np.where(free, q + np.einsum("mij,mj->mi", h, k_c), 0.0)
    step = k_c - np.einsum("mij,mj->mi", h_inv, r)
    kept = np.where(free, _towards(un, step, box_lo, box_hi), k_c)
    model = np.einsum("mi,mi->m", kept, q) + 0.5 * np.einsum(
        "mi,mij,mj->m", kept, h, kept)
    rise = model > 0.0
    if rise.any():  # the Newton step, scaled into the trigger box: a descent of the model
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(newton > 0, (box_hi - un) / newton,
                            np.where(newton < 0, (box_lo - un) / newton, np.inf))
        scale = np.clip(np.min(room, axis=1), 0.0, 1.0)[:, None]
        kept = np.where(rise[:, None], scale * newton, kept)
    k[rows] = kept
    gain[rows] = np.where(rise[:, None, None], gain[rows],
                          -h_inv @ np.where(free[:, :, None], qux[rows], 0.0))
    return k, gain


def _towards(u: FloatArray, step: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """``step`` cut so that ``u + step`` stays in ``[lo, hi]``, and never reversed: an input
    already outside stays where it is rather than move against ``step``."""
    cut = np.clip(u + step, lo, hi) - u
    return np.where(cut * step < 0.0, 0.0, cut)


def align_reference_yaw(b0: FloatArray, b_ref: FloatArray) -> FloatArray:
    """Copy of ``b_ref [N+1, 20]`` whose yaw is unwrapped next to the current yaw ``b0[4]``."""
    out = b_ref.copy()
    prev = float(b0[4])
    for j in range(len(out)):
        out[j, 4] = prev + float(wrap_angle(out[j, 4] - prev))
        prev = out[j, 4]
    return out


class CILQG:
    """Belief-space iLQG for one UAV's tracking problem."""

    def __init__(self, problem: TrackingProblem, max_iterations: int | None = None,
                 tolerance: float = 1e-3, box_trigger: float = BOX_TRIGGER) -> None:
        self.problem = problem
        self.max_iterations = max_iterations or problem.control.max_iterations
        self.tolerance = tolerance
        self.box_slack = box_trigger * problem.input_scale
        hf = problem.horizon_functions
        self._dyn = BufferedFunction(hf["dynamics"])
        self._lin = BufferedFunction(hf["linearise"])
        self._stage = BufferedFunction(hf["stage"])
        self._term = BufferedFunction(problem.functions["terminal"])

    def _rollout_cost(self, b0: FloatArray, u_nom: FloatArray, b_nom: FloatArray,
                      k: FloatArray, gain: FloatArray, step: float, b_ref: FloatArray,
                      u_ref: FloatArray, obs: FloatArray, obs_n: FloatArray,
                      ) -> tuple[FloatArray, FloatArray, float]:
        n = len(u_nom)
        beliefs = np.zeros((n + 1, NB))
        inputs = np.zeros((n, NU))
        beliefs[0] = b0
        for j in range(n):
            inputs[j] = u_nom[j] + step * k[j] + gain[j] @ (beliefs[j] - b_nom[j])
            beliefs[j + 1] = self._dyn(beliefs[j], inputs[j])[0].ravel()
        total = float(np.sum(self._stage(beliefs[:n].T, inputs.T, b_ref[:n].T, u_ref.T, obs_n)[0]))
        return beliefs, inputs, total + float(self._term(beliefs[n], b_ref[n], u_ref[-1], obs)[0][0, 0])

    def solve(self, b0: FloatArray, b_ref: FloatArray, u_ref: FloatArray,
              obstacles: FloatArray, warm_start: FloatArray | None = None) -> ControlResult:
        """Minimise the horizon cost from belief ``b0 [20]``.

        ``b_ref [N+1, 20]`` reference beliefs, ``u_ref [N, 3]`` reference inputs,
        ``obstacles [P_MAX, 3]``, ``warm_start [N, 3]`` (e.g. the shifted previous solution).
        """
        p = self.problem
        n = p.horizon
        lo, hi = p.input_bounds
        b_ref = align_reference_yaw(b0, np.asarray(b_ref, float))
        u_ref = np.asarray(u_ref, float)
        obs = np.asarray(obstacles, float)
        obs_n = np.tile(obs, (1, n))
        u = np.clip(warm_start if warm_start is not None else u_ref, lo, hi).astype(float)
        zero_k, zero_gain = np.zeros((n, NU)), np.zeros((n, NU, NB))
        beliefs, u, cost = self._rollout_cost(b0, u, np.zeros((n + 1, NB)), zero_k, zero_gain,
                                              0.0, b_ref, u_ref, obs, obs_n)
        mu, converged, it = 1e-6, False, 0
        if not np.isfinite(cost):
            return self._fallback(b0, u_ref, "initial rollout is not finite")
        for iteration in range(1, self.max_iterations + 1):
            it = iteration
            _, a_all, b_all = (x.copy() for x in self._lin(beliefs[:n].T, u.T))
            _, grads, hess, _ = (x.copy() for x in self._stage(beliefs[:n].T, u.T, b_ref[:n].T,
                                                               u_ref.T, obs_n))
            _, vx, vxx, _ = (x.copy() for x in self._term(beliefs[n], b_ref[n], u_ref[-1], obs))
            vx = vx.ravel()
            k = np.zeros((n, NU))
            gain = np.zeros((n, NU, NB))
            d1 = d2 = 0.0
            ok = True
            for j in range(n - 1, -1, -1):
                # Q_x, Q_u and the blocks Q_xx, Q_ux, Q_uu of one [23, 23] product
                ab = np.hstack([a_all[:, j * NB:(j + 1) * NB], b_all[:, j * NU:(j + 1) * NU]])
                q = grads[:, j] + ab.T @ vx
                qq = hess[:, j * (NB + NU):(j + 1) * (NB + NU)] + ab.T @ (vxx @ ab)
                qx, qu = q[:NB], q[NB:]
                qxx, qux = qq[:NB, :NB], qq[NB:, :NB]
                quu = qq[NB:, NB:] + mu * np.eye(NU)
                try:
                    np.linalg.cholesky(quu)  # positive definite, or regularise more
                except np.linalg.LinAlgError:
                    ok = False
                    break
                quu_inv = np.linalg.inv(quu)
                kk, kg = (x[0] for x in keep_in_box(
                    (-quu_inv @ qu)[None], (-quu_inv @ qux)[None], quu[None], qu[None],
                    qux[None], u[j][None], lo, hi, self.box_slack))
                k[j], gain[j] = kk, kg
                quu_k = quu @ kk
                d1 += float(kk @ qu)
                d2 += 0.5 * float(kk @ quu_k)
                vx = qx + kg.T @ (quu_k + qu) + qux.T @ kk
                vxx = qxx + kg.T @ (quu @ kg + qux) + qux.T @ kg
                vxx = 0.5 * (vxx + vxx.T)
            if not ok:
                mu = max(mu * 10.0, 1e-4)
                if mu > 1e8:
                    break
                continue
            expected = -(d1 + d2)
            if expected < self.tolerance * max(1.0, cost):
                converged = True
                break
            accepted = False
            step = 1.0
            for _ in range(8):
                nb, nu, nc = self._rollout_cost(b0, u, beliefs, k, gain, step, b_ref, u_ref,
                                                obs, obs_n)
                exp_red = -(step * d1 + step * step * d2)
                if np.isfinite(nc) and cost - nc >= 0.1 * exp_red:
                    beliefs, u, accepted = nb, nu, True
                    improvement = cost - nc
                    cost = nc
                    break
                step *= 0.5
            if not accepted:
                mu = max(mu * 10.0, 1e-4)
                if mu > 1e8:
                    break
                continue
            mu = max(mu / 10.0, 1e-9)
            if improvement < self.tolerance * max(1.0, abs(cost)):
                converged = True
                break
        if not (np.all(np.isfinite(u)) and np.all(np.isfinite(beliefs))):
            return self._fallback(b0, u_ref, "solver produced non-finite values")
        track = float(np.sum(self._stage(beliefs[:n].T, u.T, b_ref[:n].T, u_ref.T, obs_n)[3]))
        track += float(self._term(beliefs[n], b_ref[n], u_ref[-1], obs)[3][0, 0])
        return ControlResult(u, beliefs, cost, track, it, converged)

    def _fallback(self, b0: FloatArray, u_ref: FloatArray, message: str) -> ControlResult:
        return fallback_result(self.problem, b0, u_ref, message)


def fallback_result(problem: TrackingProblem, b0: FloatArray, u_ref: FloatArray,
                    message: str) -> ControlResult:
    """A failed solve's result: the clipped reference inputs, finite whatever came in."""
    lo, hi = problem.input_bounds
    u = np.clip(np.nan_to_num(u_ref, nan=0.0), lo, hi)
    beliefs = np.tile(np.nan_to_num(b0), (len(u) + 1, 1))
    return ControlResult(u, beliefs, float("inf"), float("inf"), 0, False, True, message)
