"""The one-UAV CILQG, kept as the tests' oracle for :class:`planner.cilqg.CILQG`.

The same algorithm as :mod:`planner.cilqg` (see its docstring for the equations), written for a
single UAV with one call per stage: the batched solver must reproduce it to round-off.
"""

from __future__ import annotations

import numpy as np

from planner.angles import FloatArray
from planner.backward_pass import keep_in_box
from planner.cilqg import (
    BOX_TRIGGER,
    ControlResult,
    align_reference_yaw,
    fallback_result,
)
from planner.fastcall import BufferedFunction
from planner.tracking_problem import NB, NU, TrackingProblem, no_neighbours, stage_columns


class ReferenceCILQG:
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
        stage = BufferedFunction(hf["stage"])
        term = BufferedFunction(problem.functions["terminal"])
        self._neighbours = no_neighbours(problem.horizon + 1)  # the solve's, set by solve()
        n = problem.horizon
        self._stage = lambda *a: stage(*a, stage_columns(self._neighbours[:n]))
        self._term = lambda *a: term(*a, self._neighbours[n])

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
        terminal = float(self._term(beliefs[n], b_ref[n], u_ref[-1], obs)[0][0, 0])
        return beliefs, inputs, total + terminal

    def solve(self, b0: FloatArray, b_ref: FloatArray, u_ref: FloatArray,
              obstacles: FloatArray, warm_start: FloatArray | None = None,
              neighbours: FloatArray | None = None) -> ControlResult:
        """Minimise the horizon cost from belief ``b0 [20]``.

        ``b_ref [N+1, 20]`` reference beliefs, ``u_ref [N, 3]`` reference inputs,
        ``obstacles [P_MAX, 3]``, ``warm_start [N, 3]`` (e.g. the shifted previous solution),
        ``neighbours [N+1, K, 4]`` (default none).
        """
        p = self.problem
        n = p.horizon
        self._neighbours = (no_neighbours(n + 1) if neighbours is None
                            else np.asarray(neighbours, float))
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
