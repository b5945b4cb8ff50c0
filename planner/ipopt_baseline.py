"""The baseline of paper §6.3: the same tracking problem as an NLP solved by IPOPT
(docs/design.md#ipopt-baseline).

Single shooting over the inputs ``U [N, 3]``: the beliefs are the symbolic rollout of the same
belief dynamics CILQG uses, the objective is the same cost (tracking plus barriers), input
bounds are variable bounds, and pitch and obstacle clearance of every predicted belief are hard
constraints ``c ≤ 0`` (the altitude band stays a barrier, as in CILQG: a start outside it
would make the NLP infeasible, and so does the neighbours' separation: a pair already closer
would). The NLP is built once; each solve passes ``b_0``, the references, the obstacles and
the neighbours as parameters, starts from the warm start, and prints nothing.

``compiled=True`` gives IPOPT the NLP's functions (objective, constraints and their
derivatives, the Lagrangian's Hessian) as generated C, built once per machine and set of the
scenario's numbers (they are constants in it) and cached (:mod:`planner.compiled`); CasADi's
virtual machine evaluates them otherwise. The iterates are
the same to round-off: only the evaluation is faster.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from planner.angles import FloatArray
from planner.cilqg import ControlResult, align_reference_yaw
from planner.compiled import generated_library
from planner.tracking_problem import (
    HARD_ROWS,
    N_NEIGHBOURS,
    NB,
    NU,
    P_MAX,
    TrackingProblem,
    no_neighbours,
)


class IpoptTracker:
    """IPOPT on :class:`TrackingProblem`, with the :class:`planner.cilqg.CILQG` interface."""

    def __init__(self, problem: TrackingProblem, max_iterations: int = 200,
                 tolerance: float = 1e-8, compiled: bool = False) -> None:
        self.problem = problem
        n = problem.horizon
        f = problem.functions
        u = ca.SX.sym("U", NU * n)
        b0 = ca.SX.sym("b0", NB)
        bref = ca.SX.sym("bref", NB * (n + 1))
        uref = ca.SX.sym("uref", NU * n)
        obs = ca.SX.sym("obs", P_MAX * 3)
        obs_m = ca.reshape(obs, P_MAX, 3)
        nbr = ca.SX.sym("nbr", N_NEIGHBOURS * 4 * (n + 1))  # stage-major, each [K, 4] by column
        nbr_j = [ca.reshape(nbr[N_NEIGHBOURS * 4 * j:N_NEIGHBOURS * 4 * (j + 1)], N_NEIGHBOURS, 4)
                 for j in range(n + 1)]
        b = b0
        cost = ca.SX(0)
        cons = []
        for j in range(n):
            uj = u[NU * j:NU * (j + 1)]
            b_ref_j, u_ref_j = bref[NB * j:NB * (j + 1)], uref[NU * j:NU * (j + 1)]
            cost += f["stage"](b, uj, b_ref_j, u_ref_j, obs_m, nbr_j[j])[0]
            b = f["dynamics"](b, uj)
            # pitch and obstacle rows of the constraints on the predicted belief
            cons.append(f["constraints"](b, uj, obs_m, nbr_j[j + 1])[HARD_ROWS])
        cost += f["terminal"](b, bref[NB * n:], uref[NU * (n - 1):], obs_m, nbr_j[n])[0]
        g = ca.vertcat(*cons)
        self._n_g = int(g.shape[0])
        nlp = {"x": u, "p": ca.vertcat(b0, bref, uref, obs, nbr), "f": cost, "g": g}
        opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                "ipopt.max_iter": max_iterations, "ipopt.tol": tolerance,
                "ipopt.warm_start_init_point": "yes"}
        self.solver = ca.nlpsol("tracking_ipopt", "ipopt", nlp, opts)
        self.compiled = False
        if compiled:
            # the oracle and the derivatives IPOPT calls, found by name when loaded
            library = generated_library("swarmtrack_tracking_nlp", [
                self.solver.oracle(), *map(self.solver.get_function, self.solver.get_function())])
            if library is not None:
                self.solver = ca.nlpsol("tracking_ipopt", "ipopt", str(library), opts)
                self.compiled = True
        lo, hi = problem.input_bounds
        self._lbx = np.tile(lo, n)
        self._ubx = np.tile(hi, n)

    def solve(self, b0: FloatArray, b_ref: FloatArray, u_ref: FloatArray,
              obstacles: FloatArray, warm_start: FloatArray | None = None,
              neighbours: FloatArray | None = None) -> ControlResult:
        """Same arguments and result as :meth:`planner.cilqg.CILQG.solve`."""
        p = self.problem
        n = p.horizon
        b_ref = align_reference_yaw(b0, np.asarray(b_ref, float))
        u_ref = np.asarray(u_ref, float)
        obstacles = np.asarray(obstacles, float)
        nbr = no_neighbours(n + 1) if neighbours is None else np.asarray(neighbours, float)
        x0 = np.clip((warm_start if warm_start is not None else u_ref).reshape(-1),
                     self._lbx, self._ubx)
        params = np.concatenate([b0, b_ref.reshape(-1), u_ref.reshape(-1),
                                 obstacles.reshape(-1, order="F"),
                                 nbr.transpose(0, 2, 1).reshape(-1)])
        try:
            sol = self.solver(x0=x0, p=params, lbx=self._lbx, ubx=self._ubx,
                              lbg=-np.inf * np.ones(self._n_g), ubg=np.zeros(self._n_g))
        except RuntimeError as err:  # IPOPT raises on invalid numbers in the problem data
            return self._fallback(b0, u_ref, f"ipopt failed: {err}")
        stats = self.solver.stats()
        u = np.asarray(sol["x"], float).reshape(n, NU)
        if not np.all(np.isfinite(u)):
            return self._fallback(b0, u_ref, "ipopt returned non-finite inputs")
        beliefs = p.rollout(b0, u)
        cost, tracking = p.cost(beliefs, u, b_ref, u_ref, obstacles, nbr)
        return ControlResult(u, beliefs, cost, tracking, int(stats.get("iter_count", 0)),
                             bool(stats.get("success", False)), False,
                             str(stats.get("return_status", "")))

    def constraint_values(self, beliefs: FloatArray, inputs: FloatArray,
                          obstacles: FloatArray) -> FloatArray:
        """The hard-constraint rows ``[N, 2 + P_MAX]`` (pitch and obstacles, :data:`HARD_ROWS`;
        ≤ 0 is feasible) of a trajectory."""
        f = self.problem.functions["constraints"]
        far = no_neighbours(1)[0]
        return np.array([np.asarray(f(beliefs[j + 1], inputs[j], obstacles, far)).ravel()[
            HARD_ROWS] for j in range(len(inputs))])

    def _fallback(self, b0: FloatArray, u_ref: FloatArray, message: str) -> ControlResult:
        lo, hi = self.problem.input_bounds
        u = np.clip(np.nan_to_num(u_ref, nan=0.0), lo, hi)
        beliefs = np.tile(np.nan_to_num(b0), (len(u) + 1, 1))
        return ControlResult(u, beliefs, float("inf"), float("inf"), 0, False, True, message)
