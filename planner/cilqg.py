"""Constrained iterative LQG in belief space (paper §5, Algorithm 1; docs/design.md#cilqg).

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
below ``tolerance × max(1, J)`` (relative). ``μ`` (the ``Q_uu`` regularisation) grows when ``Q_uu``
is not positive
definite or no step is accepted, and shrinks after a success.

Every UAV's problem is solved in one vectorised pass (:class:`CILQG`; one UAV is a batch of
one). Each UAV keeps its own regularisation ``μ_m``, line-search step ``λ_m``, iteration count
and stopping decision, so each result equals the one-UAV algorithm's (the reference
implementation in ``tests/oracles/cilqg_reference.py``; tested to round-off). What is shared is
the work, each a compiled call for every UAV at once: per pass the Jacobians and the stage
costs over ``M·N`` stages, the backward pass (:mod:`planner.backward_pass`, C or NumPy), and
per line-search trial the forward pass with its cost
(:attr:`~planner.tracking_problem.TrackingProblem.forward_pass`, mapped over ``M``).

Shapes: ``b0 [M, 20]``, ``b_ref [M, N+1, 20]``, ``u_ref [M, N, 3]``,
``obstacles [M, P_MAX, 3]``, ``warm_start [M, N, 3]``, ``neighbours [M, N+1, K, 4]`` (the other
UAVs' predicted positions per stage and the distance to keep, :mod:`planner.tracking_problem`;
default none).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.angles import FloatArray, wrap_angle
from planner.backward_pass import compiled_backward_pass, numpy_backward_pass
from planner.fastcall import BufferedFunction
from planner.tracking_problem import (
    N_NEIGHBOURS,
    NB,
    NU,
    TrackingProblem,
    no_neighbours,
    stage_columns,
)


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


def align_reference_yaw(b0: FloatArray, b_ref: FloatArray) -> FloatArray:
    """Copy of ``b_ref [N+1, 20]`` whose yaw is unwrapped next to the current yaw ``b0[4]``."""
    out = b_ref.copy()
    prev = float(b0[4])
    for j in range(len(out)):
        out[j, 4] = prev + float(wrap_angle(out[j, 4] - prev))
        prev = out[j, 4]
    return out


def fallback_result(problem: TrackingProblem, b0: FloatArray, u_ref: FloatArray,
                    message: str) -> ControlResult:
    """A failed solve's result: the clipped reference inputs, finite whatever came in."""
    lo, hi = problem.input_bounds
    u = np.clip(np.nan_to_num(u_ref, nan=0.0), lo, hi)
    beliefs = np.tile(np.nan_to_num(b0), (len(u) + 1, 1))
    return ControlResult(u, beliefs, float("inf"), float("inf"), 0, False, True, message)


_NZ = NB + NU
LINE_SEARCH_STEPS = 8


@dataclass
class _Iteration:
    """What one pass leaves for the UAVs it computed (arrays over those UAVs)."""

    beliefs: FloatArray
    inputs: FloatArray
    cost: FloatArray
    mu: FloatArray
    converged: np.ndarray
    active: np.ndarray


def _obstacle_columns(obs: FloatArray) -> FloatArray:
    """``obstacles [M, P_MAX, 3]`` as the functions mapped over ``M`` UAVs take them:
    ``[P_MAX, 3M]``."""
    m, p, _ = obs.shape
    return obs.transpose(1, 0, 2).reshape(p, 3 * m)


def _obstacle_stage_columns(obs: FloatArray, n: int) -> FloatArray:
    """The same for the functions mapped over ``M·N`` stages: ``[P_MAX, 3MN]``."""
    m, p, _ = obs.shape
    return np.broadcast_to(obs[:, None], (m, n, p, 3)).transpose(2, 0, 1, 3).reshape(p, 3 * m * n)


class _Mapped:
    """The stage functions mapped for ``M`` UAVs (``M·N`` stages)."""

    def __init__(self, problem: TrackingProblem, m: int) -> None:
        f = problem.stage_functions
        n = problem.horizon
        self.forward = BufferedFunction(problem.forward_pass.map(m))
        self.lin = BufferedFunction(f["linearise"].map(m * n))
        self.stage = BufferedFunction(f["stage"].map(m * n))
        self.term = BufferedFunction(f["terminal"].map(m))


class CILQG:
    """Belief-space iLQG for several UAVs' tracking problems in one vectorised pass."""

    def __init__(self, problem: TrackingProblem, max_iterations: int | None = None,
                 tolerance: float = 1e-3, box_trigger: float = BOX_TRIGGER,
                 compiled: bool = True) -> None:
        """``compiled``: the backward pass in C when it builds (else, and with ``False``, in
        NumPy; the results are equal to round-off)."""
        self.problem = problem
        self._backward = (compiled and compiled_backward_pass()) or numpy_backward_pass
        self.max_iterations = max_iterations or problem.control.max_iterations
        self.tolerance = tolerance
        self.box_slack = box_trigger * problem.input_scale
        self._mapped: dict[int, _Mapped] = {}

    def prepare(self, count: int) -> None:
        """Map the stage functions for every batch size up to ``count`` now (2–5 ms each):
        a pass computes only the UAVs still iterating, so any size may come up in a step."""
        for m in range(1, count + 1):
            self._functions(m)

    def _functions(self, m: int) -> _Mapped:
        if m not in self._mapped:
            self._mapped[m] = _Mapped(self.problem, m)
        return self._mapped[m]

    def _costs(self, f: _Mapped, beliefs: FloatArray, inputs: FloatArray, b_ref: FloatArray,
               u_ref: FloatArray, obs_k: FloatArray, obs_m: FloatArray, nbr: FloatArray,
               ) -> tuple[list[FloatArray], list[FloatArray]]:
        """Stage outputs over ``M·N`` stages and terminal outputs over ``M`` UAVs."""
        m, n = inputs.shape[:2]
        stage = f.stage(beliefs[:, :n].reshape(m * n, NB).T, inputs.reshape(m * n, NU).T,
                        b_ref[:, :n].reshape(m * n, NB).T, u_ref.reshape(m * n, NU).T, obs_k,
                        stage_columns(nbr[:, :n].reshape(m * n, *nbr.shape[2:])))
        term = f.term(beliefs[:, n].T, b_ref[:, n].T, u_ref[:, -1].T, obs_m,
                      stage_columns(nbr[:, n]))
        return stage, term

    def _rollout(self, f: _Mapped, b0: FloatArray, u_nom: FloatArray, b_nom: FloatArray,
                 k: FloatArray, gain: FloatArray, step: FloatArray, b_ref: FloatArray,
                 u_ref: FloatArray, obs_m: FloatArray, nbr: FloatArray,
                 ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``u_j = ū_j + λ k_j + K_j (b_j − b̄_j)``, ``b_{j+1} = F(b_j, u_j)`` for every UAV in
        one compiled call (:attr:`TrackingProblem.forward_pass`); returns beliefs
        ``[M, N+1, 20]``, inputs ``[M, N, 3]`` and costs ``[M]``."""
        m, n = u_nom.shape[:2]
        out = f.forward(b0.T, u_nom.reshape(m * n, NU).T, b_nom[:, :n].reshape(m * n, NB).T,
                        k.reshape(m * n, NU).T, gain.transpose(2, 0, 1, 3).reshape(NU, -1),
                        step, b_ref.reshape(m * (n + 1), NB).T, u_ref.reshape(m * n, NU).T,
                        obs_m, stage_columns(nbr.reshape(m * (n + 1), *nbr.shape[2:])))
        return (np.array(out[0].T).reshape(m, n + 1, NB), np.array(out[1].T).reshape(m, n, NU),
                np.array(out[2]).ravel())

    def solve_many(self, b0: FloatArray, b_ref: FloatArray, u_ref: FloatArray,
                   obstacles: FloatArray, warm_start: FloatArray | None = None,
                   neighbours: FloatArray | None = None) -> list[ControlResult]:
        """One :class:`~planner.cilqg.ControlResult` per UAV; shapes in the module docstring."""
        p = self.problem
        n = p.horizon
        lo, hi = p.input_bounds
        b0 = np.asarray(b0, float)
        m = b0.shape[0]
        f = self._functions(m)
        b_ref = np.stack([align_reference_yaw(b0[i], np.asarray(b_ref[i], float))
                          for i in range(m)])
        u_ref = np.asarray(u_ref, float)
        obs = np.asarray(obstacles, float)
        obs_m, obs_k = _obstacle_columns(obs), _obstacle_stage_columns(obs, n)
        nbr = (np.broadcast_to(no_neighbours(n + 1), (m, n + 1, N_NEIGHBOURS, 4))
               if neighbours is None else np.asarray(neighbours, float))
        start = warm_start if warm_start is not None else u_ref
        u = np.clip(np.asarray(start, float), lo, hi)
        zero_k, zero_gain = np.zeros((m, n, NU)), np.zeros((m, n, NU, NB))
        beliefs, u, cost = self._rollout(f, b0, u, np.zeros((m, n + 1, NB)), zero_k, zero_gain,
                                         np.zeros(m), b_ref, u_ref, obs_m, nbr)
        mu = np.full(m, 1e-6)
        active = np.isfinite(cost)
        converged = np.zeros(m, bool)
        iters = np.zeros(m, int)
        for iteration in range(1, self.max_iterations + 1):
            if not active.any():
                break
            # only the UAVs still iterating are computed: a pass costs what they need (at 24
            # UAVs one UAV at its yaw-rate bound would otherwise keep all 24 iterating)
            s = np.flatnonzero(active)
            iters[s] = iteration
            it = self._iterate(b0[s], beliefs[s], u[s], cost[s], mu[s], b_ref[s], u_ref[s],
                               obs[s], nbr[s])
            beliefs[s], u[s], cost[s], mu[s] = it.beliefs, it.inputs, it.cost, it.mu
            converged[s] = it.converged
            active[s] = it.active
        stage, term = self._costs(f, beliefs, u, b_ref, u_ref, obs_k, obs_m, nbr)
        track = stage[3].reshape(m, n).sum(axis=1) + term[3].ravel()
        out = []
        for i in range(m):
            if not np.isfinite(cost[i]) and iters[i] == 0:
                out.append(fallback_result(p, b0[i], u_ref[i], "initial rollout is not finite"))
            elif not (np.all(np.isfinite(u[i])) and np.all(np.isfinite(beliefs[i]))):
                out.append(fallback_result(p, b0[i], u_ref[i],
                                           "solver produced non-finite values"))
            else:
                out.append(ControlResult(u[i].copy(), beliefs[i].copy(), float(cost[i]),
                                         float(track[i]), int(iters[i]), bool(converged[i])))
        return out

    def solve(self, b0: FloatArray, b_ref: FloatArray, u_ref: FloatArray,
              obstacles: FloatArray, warm_start: FloatArray | None = None,
              neighbours: FloatArray | None = None) -> ControlResult:
        """One UAV's problem as a batch of one: ``b0 [20]``, ``b_ref [N+1, 20]``,
        ``u_ref [N, 3]``, ``obstacles [P_MAX, 3]``, ``warm_start [N, 3]``,
        ``neighbours [N+1, K, 4]``."""
        warm = None if warm_start is None else np.asarray(warm_start, float)[None]
        nbr = None if neighbours is None else np.asarray(neighbours, float)[None]
        return self.solve_many(np.asarray(b0, float)[None], np.asarray(b_ref, float)[None],
                               np.asarray(u_ref, float)[None],
                               np.asarray(obstacles, float)[None], warm, nbr)[0]

    def _iterate(self, b0: FloatArray, beliefs: FloatArray, u: FloatArray, cost: FloatArray,
                 mu: FloatArray, b_ref: FloatArray, u_ref: FloatArray, obs: FloatArray,
                 nbr: FloatArray) -> _Iteration:
        """One pass (linearise, backward pass, line search) for ``M`` UAVs that are all still
        iterating; the arrays are theirs (copies), updated and returned."""
        m, n = u.shape[:2]
        f = self._functions(m)
        obs_m, obs_k = _obstacle_columns(obs), _obstacle_stage_columns(obs, n)
        lo, hi = self.problem.input_bounds
        beliefs, u, cost, mu = beliefs.copy(), u.copy(), cost.copy(), mu.copy()
        active = np.ones(m, bool)
        converged = np.zeros(m, bool)
        lin = f.lin(beliefs[:, :n].reshape(m * n, NB).T, u.reshape(m * n, NU).T)
        a_all = lin[1].reshape(NB, m, n, NB).transpose(1, 2, 0, 3)  # [M, N, 20, 20]
        b_all = lin[2].reshape(NB, m, n, NU).transpose(1, 2, 0, 3)  # [M, N, 20, 3]
        stage, term = self._costs(f, beliefs, u, b_ref, u_ref, obs_k, obs_m, nbr)
        grads = stage[1].T.reshape(m, n, _NZ)
        hess = stage[2].reshape(_NZ, m, n, _NZ).transpose(1, 2, 0, 3)
        vx = term[1].T.copy()  # [M, 20]
        vxx = term[2].reshape(NB, m, NB).transpose(1, 0, 2).copy()
        ab_all = np.concatenate([a_all, b_all], axis=3)  # [M, N, 20, 23]: ∂F/∂(b, u)
        g = self._backward(ab_all, grads, hess, vx, vxx, mu, u, lo, hi, self.box_slack)
        k, gain, d1, d2, ok = g.k, g.gain, g.d1, g.d2, g.ok
        failed = active & ~ok
        mu[failed] = np.maximum(mu[failed] * 10.0, 1e-4)
        active &= ~(failed & (mu > 1e8))
        expected = -(d1 + d2)
        done = active & ok & (expected < self.tolerance * np.maximum(1.0, cost))
        converged |= done
        active &= ~done
        search = active & ok
        if not search.any():
            return _Iteration(beliefs, u, cost, mu, converged, active)
        step = np.where(search, 1.0, 0.0)
        pending = search.copy()
        accepted = np.zeros(m, bool)
        improvement = np.zeros(m)
        for _ in range(LINE_SEARCH_STEPS):
            # each trial rolls out only the UAVs still searching (one UAV halving its step
            # eight times would otherwise roll all of them out eight times)
            idx = np.flatnonzero(pending)
            if idx.size == m:
                nb, nu, nc = self._rollout(f, b0, u, beliefs, k, gain, step, b_ref, u_ref,
                                           obs_m, nbr)
            else:
                sub_m = _obstacle_columns(obs[idx])
                nb, nu, nc = self._rollout(self._functions(idx.size), b0[idx], u[idx],
                                           beliefs[idx], k[idx], gain[idx], step[idx],
                                           b_ref[idx], u_ref[idx], sub_m, nbr[idx])
            exp_red = -(step[idx] * d1[idx] + step[idx] * step[idx] * d2[idx])
            ok_trial = np.isfinite(nc) & (cost[idx] - nc >= 0.1 * exp_red)
            take = idx[ok_trial]
            if take.size:
                beliefs[take], u[take] = nb[ok_trial], nu[ok_trial]
                improvement[take] = cost[take] - nc[ok_trial]
                cost[take] = nc[ok_trial]
                accepted[take] = True
                pending[take] = False
            if not pending.any():
                break
            step = np.where(pending, 0.5 * step, step)
        rejected = search & ~accepted
        mu[rejected] = np.maximum(mu[rejected] * 10.0, 1e-4)
        active &= ~(rejected & (mu > 1e8))
        mu[accepted] = np.maximum(mu[accepted] / 10.0, 1e-9)
        small = accepted & (improvement < self.tolerance * np.maximum(1.0, np.abs(cost)))
        converged |= small
        active &= ~small
        return _Iteration(beliefs, u, cost, mu, converged, active)
