"""The trajectory-tracking problem of one UAV, defined once for CILQG and IPOPT
(docs/design.md#cilqg).

Notation: belief ``b [20]`` (see :mod:`planner.uav_belief`), input ``u [3]``, horizon ``N``,
``P_max`` obstacle slots (unused slots are far away and have zero radius), ``K`` =
``N_NEIGHBOURS`` keep-away slots per stage ``[K, 4]``: a point and the distance to keep from
it (unused slots are far away, distance 0), other UAVs' predicted positions at that stage; with
a geofence the last (``FENCE_SLOT``) is the fence's instead (a 3-UAV swarm never fills it with
a neighbour; a larger one keeps its two nearest others, the guard all of them): a point ``D``
outside the fence's nearest boundary point ``q`` along its inward normal ``n``, kept ``D + c``:
``D + c − ‖p − (q − D n)‖ = c − nᵀ(p − q) + O(|Δ|²/2D)`` for ``p`` ``Δ`` along the boundary,
the half-plane ``c`` inside the fence's tangent at ``q`` (:func:`planner.envelope.fence_slots`).

- Dynamics ``b_{j+1} = F(b_j, u_j)``: unscented prediction through the UAV model, then the
  expected navigation update — the same computation as :func:`planner.uav_belief.belief_step`,
  written here in CasADi symbols so that both solvers get exact derivatives.
- Stage cost ``ℓ = (b − b̄)ᵀ W (b − b̄) + (u − ū)ᵀ W_u (u − ū)``, terminal ``(b − b̄)ᵀ W_N (b − b̄)``;
  move suppression ``(u − u₋₁)ᵀ W_Δ (u − u₋₁)`` against the last command is folded into ``ū``
  and ``W_u`` (:meth:`TrackingProblem.input_reference`).
- Constraints ``c(b, u) ≤ 0``, each scaled to a natural unit: input bounds, pitch bounds,
  obstacle clearance of the belief,
  ``r_p + d_clear + κ σ_{xy} − ‖p − o_p‖ ≤ 0`` with ``σ_{xy} = \\sqrt{(P_{xx} + P_{yy})/2}``,
  the altitude envelope ``z − z_hi ≤ 0``, ``z_lo − z ≤ 0`` (``altitude_band_m``, the
  scenario's band inside its margin; :mod:`planner.envelope` keeps the last check), and
  separation from each neighbour ``k`` at the stage, ``d_k − ‖p − q_k‖ ≤ 0`` in metres (3-D;
  the neighbours' paths come from :func:`planner.separation.neighbour_slots`, and
  :mod:`planner.separation`'s guard keeps the last check with the navigation error), and the
  geofence's slot, the same row.

CILQG turns ``c`` into exponential barriers ``q_1 e^{q_2 c}`` (docs/design.md#cilqg); IPOPT keeps
``c ≤ 0``
as hard constraints and minimises the same cost including the barriers, so the two optimise the
same objective and their costs can be compared directly.
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from planner.angles import FloatArray
from planner.config import AirframeConfig, ControlConfig
from planner.uav_belief import BELIEF_DIM, TRIU

NB, NU = BELIEF_DIM, 3
P_MAX = 4
N_NEIGHBOURS = 3
#: with a geofence, the fence's slot (the last: a slot more cost CILQG 5-8 % per solve)
FENCE_SLOT = N_NEIGHBOURS - 1
FAR_AWAY_M = 1.0e7
# constraint scales: 1 m/s of speed, 0.02 rad/s of rate, 0.01 rad of pitch, 1 m of clearance
_INPUT_SCALE = np.array([1.0, 0.02, 0.02])
_PITCH_SCALE = 0.01
_ALTITUDE_SCALE = 1.0  # m, as the obstacles' clearance
BARRIER_CLIP = 5.0


def _layout(sizes: dict[str, int]) -> dict[str, slice]:
    out, at = {}, 0
    for key, size in sizes.items():
        out[key], at = slice(at, at + size), at + size
    return out


#: the layout of the cost parameters ``θ`` (:attr:`TrackingProblem.cost_parameters`)
THETA = _layout({"w": NB, "w_u": NU, "w_n": NB, "u_min": NU, "u_max": NU, "pitch_limit": 1,
                 "clearance": 1, "margin": 1, "q1": 1, "q2": 1, "altitude": 2})
N_THETA = THETA["altitude"].stop
#: the rows of :meth:`TrackingProblem._symbolic_constraints` IPOPT keeps hard: pitch and
#: obstacles (the inputs are its variable bounds). The altitude band stays a barrier in both
#: solvers: a belief already outside it would make the NLP infeasible.
HARD_ROWS = slice(6, 8 + P_MAX)


def _barrier(c: ca.SX, q1: ca.SX | ca.DM, q2: ca.SX | ca.DM) -> ca.SX:
    """``q1 e^{q2 c}``, continued linearly beyond ``c = BARRIER_CLIP`` so that a deep violation
    still has a gradient pointing out (a clipped exponential would go flat there)."""
    top = q1 * ca.exp(q2 * BARRIER_CLIP)
    return ca.if_else(c <= BARRIER_CLIP, q1 * ca.exp(q2 * ca.fmin(c, BARRIER_CLIP)),
                      top * (1.0 + q2 * (c - BARRIER_CLIP)))


def _chol5(p: ca.SX) -> ca.SX:
    """Lower Cholesky factor of a symbolic 5×5 matrix (the sizes are fixed, so unrolled)."""
    n = 5
    el = [[ca.SX(0) for _ in range(n)] for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            acc = p[i, j]
            for k in range(j):
                acc = acc - el[i][k] * el[j][k]
            el[i][j] = ca.sqrt(ca.fmax(acc, 1e-12)) if i == j else acc / el[j][j]
    return ca.vertcat(*[ca.horzcat(*row) for row in el])


def _unpack(b: ca.SX) -> tuple[ca.SX, ca.SX]:
    mean = b[:5]
    rows = [[ca.SX(0) for _ in range(5)] for _ in range(5)]
    for k, (i, j) in enumerate(zip(TRIU[0], TRIU[1], strict=True)):
        rows[i][j] = b[5 + k]
        rows[j][i] = b[5 + k]
    return mean, ca.vertcat(*[ca.horzcat(*r) for r in rows])


def _pack(mean: ca.SX, cov: ca.SX) -> ca.SX:
    return ca.vertcat(mean, *[cov[int(i), int(j)] for i, j in zip(TRIU[0], TRIU[1], strict=True)])


def _uav_step(s: ca.SX, u: ca.SX, dt: ca.SX | float) -> ca.SX:
    phi, beta = s[3], s[4]
    return ca.vertcat(
        s[0] + u[0] * ca.cos(phi) * ca.cos(beta) * dt,
        s[1] + u[0] * ca.cos(phi) * ca.sin(beta) * dt,
        s[2] + u[0] * ca.sin(phi) * dt,
        s[3] + u[1] * dt,
        s[4] + u[2] * dt,
    )


@dataclass(frozen=True)
class TrackingProblem:
    """Everything both solvers need, as compiled CasADi functions; see the module docstring."""

    control: ControlConfig
    airframe: AirframeConfig
    input_cov: FloatArray  # Σ_m [3, 3]
    nav_cov: FloatArray  # R [5, 5]
    ukf_alpha: float = 1.0
    ukf_beta: float = 2.0
    ukf_kappa: float = 0.0
    # (z_lo, z_hi), m: the envelope's band; the default is no band
    altitude_band_m: tuple[float, float] = (-1.0e6, 1.0e6)

    @property
    def horizon(self) -> int:
        return self.control.horizon

    @property
    def dt_s(self) -> float:
        return self.control.dt_s

    @cached_property
    def weights(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(W [20], W_u + W_Δ [3], W_N [20])`` as diagonals: the input weight holds the
        change weight ``W_Δ`` (:attr:`change_weights`, see :meth:`input_reference`)."""
        c = self.control
        w = np.concatenate([[c.weight_position, c.weight_position, c.weight_altitude,
                             c.weight_pitch, c.weight_yaw], np.full(NB - 5, c.weight_covariance)])
        return w, self._reference_weights + self.change_weights, w * c.weight_terminal

    @cached_property
    def _reference_weights(self) -> FloatArray:
        c = self.control
        return np.array([c.weight_speed, c.weight_pitch_rate, c.weight_yaw_rate])

    @cached_property
    def change_weights(self) -> FloatArray:
        """``W_Δ [3]``: the weight of every stage's input against the command sent last."""
        c = self.control
        return np.array([c.weight_speed_change, c.weight_pitch_rate_change,
                         c.weight_yaw_rate_change])

    def without_move_suppression(self) -> TrackingProblem:
        """This problem with ``W_Δ = 0`` (itself when it has none)."""
        if not np.any(self.change_weights):
            return self
        return dataclasses.replace(self, control=self.control.model_copy(update={
            "weight_speed_change": 0.0, "weight_pitch_rate_change": 0.0,
            "weight_yaw_rate_change": 0.0}))

    def input_reference(self, feedforward: FloatArray,
                        last_command: FloatArray | None) -> FloatArray:
        """The input reference ``ũ [N, 3]`` that folds move suppression into the stage cost.

        With the feedforward ``ū`` and the command sent at the last step ``u₋₁``,
        ``(u − ū)ᵀW_u(u − ū) + (u − u₋₁)ᵀW_Δ(u − u₋₁) = (u − ũ)ᵀ(W_u + W_Δ)(u − ũ) + const``,
        ``ũ = (W_u ū + W_Δ u₋₁) / (W_u + W_Δ)`` per input: the same quadratic, so both solvers
        keep their compiled functions and :attr:`weights` carries ``W_u + W_Δ``. Every stage is
        held to ``u₋₁``, not each to the one before it (which would need the input in the
        state): over the 0.4 s horizon the pull is nearly the same. Without a last command
        (``None`` or NaN) or with ``W_Δ = 0``, ``ũ = ū``.
        """
        ff = np.asarray(feedforward, float)
        if last_command is None or not np.any(self.change_weights):
            return ff.copy()
        last = np.asarray(last_command, float)
        wu, wd = self._reference_weights, self.change_weights
        total = wu + wd
        ok = np.isfinite(last) & (wd > 0.0) & (total > 0.0)
        blend = (wu * ff + wd * np.where(ok, last, 0.0)) / np.where(total > 0.0, total, 1.0)
        return np.where(ok, blend, ff)

    @cached_property
    def input_bounds(self) -> tuple[FloatArray, FloatArray]:
        a = self.airframe
        return (np.array([a.speed_min_mps, -a.pitch_rate_limit_radps, -a.yaw_rate_limit_radps]),
                np.array([a.speed_max_mps, a.pitch_rate_limit_radps, a.yaw_rate_limit_radps]))

    @property
    def input_scale(self) -> FloatArray:
        """The barrier's unit per input: ``F = (u − u_max) / scale`` (``[3]``)."""
        return _INPUT_SCALE.copy()

    def _symbolic_dynamics(self, b: ca.SX, u: ca.SX, dt: ca.SX | float | None = None,
                           input_cov: ca.SX | None = None, nav_cov: ca.SX | None = None) -> ca.SX:
        dt = self.dt_s if dt is None else dt
        q_in: ca.SX | ca.DM = ca.DM(self.input_cov) if input_cov is None else input_cov
        r_nav: ca.SX | ca.DM = ca.DM(self.nav_cov) if nav_cov is None else nav_cov
        n = 5
        lam = self.ukf_alpha**2 * (n + self.ukf_kappa) - n
        wm = [lam / (n + lam)] + [0.5 / (n + lam)] * (2 * n)
        wc = [wm[0] + 1 - self.ukf_alpha**2 + self.ukf_beta] + wm[1:]
        mean, cov = _unpack(b)
        root = _chol5((n + lam) * cov)
        pts = [mean] + [mean + root[:, i] for i in range(n)] + [mean - root[:, i] for i in range(n)]
        out = [_uav_step(p, u, dt) for p in pts]
        m = sum((wm[k] * out[k] for k in range(2 * n + 1)), ca.SX.zeros(n))
        p = ca.SX.zeros(n, n)
        for k in range(2 * n + 1):
            d = out[k] - m
            p = p + wc[k] * (d @ d.T)
        phi, beta = mean[3], mean[4]
        g = ca.SX.zeros(5, 3)
        g[0, 0] = ca.cos(phi) * ca.cos(beta)
        g[1, 0] = ca.cos(phi) * ca.sin(beta)
        g[2, 0] = ca.sin(phi)
        g[3, 1] = 1.0
        g[4, 2] = 1.0
        p = p + dt**2 * (g @ q_in @ g.T)
        s = p + r_nav
        p_post = p - p @ ca.solve(s, p)
        p_post = 0.5 * (p_post + p_post.T)
        return _pack(m, p_post)

    @property
    def _sigma_tag(self) -> str:
        """The unscented scaling ``(α, β, κ)`` is written into the compiled belief functions:
        their names carry it, so one process never mixes two scalings' functions."""
        key = repr((float(self.ukf_alpha), float(self.ukf_beta), float(self.ukf_kappa)))
        return hashlib.sha256(key.encode()).hexdigest()[:8]

    @cached_property
    def cost_parameters(self) -> FloatArray:
        """The costs' and constraints' numbers as one vector ``θ [56]`` (layout in
        :data:`THETA`), so that one compiled cost serves every scenario."""
        c = self.control
        w, wu, wn = self.weights
        lo, hi = self.input_bounds
        return np.concatenate([w, wu, wn, lo, hi, [
            self.airframe.pitch_limit_rad, c.obstacle_clearance_m, c.obstacle_sigma_margin,
            c.barrier_q1, c.barrier_q2], self.altitude_band_m])

    def _symbolic_constraints(self, b: ca.SX, u: ca.SX, obstacles: ca.SX, neighbours: ca.SX,
                              theta: ca.SX | None = None) -> ca.SX:
        t = ca.DM(self.cost_parameters) if theta is None else theta
        lo, hi = t[THETA["u_min"]], t[THETA["u_max"]]
        lim, clearance, margin = (t[THETA[k]] for k in ("pitch_limit", "clearance", "margin"))
        rows = [(u - hi) / ca.DM(_INPUT_SCALE), (lo - u) / ca.DM(_INPUT_SCALE)]
        rows.append(ca.vertcat(b[3] - lim, -lim - b[3]) / _PITCH_SCALE)
        mean, cov = _unpack(b)
        sigma = ca.sqrt(ca.fmax(0.5 * (cov[0, 0] + cov[1, 1]), 1e-12))
        for k in range(P_MAX):
            ox, oy, r = obstacles[k, 0], obstacles[k, 1], obstacles[k, 2]
            dist = ca.sqrt((mean[0] - ox) ** 2 + (mean[1] - oy) ** 2 + 1e-9)
            rows.append(r + clearance + margin * sigma - dist)
        band = t[THETA["altitude"]]
        rows.append(ca.vertcat(mean[2] - band[1], band[0] - mean[2]) / _ALTITUDE_SCALE)
        for k in range(N_NEIGHBOURS):
            q, keep = neighbours[k, :3].T, neighbours[k, 3]
            rows.append(keep - ca.sqrt(ca.sumsqr(mean[:3] - q) + 1e-9))
        return ca.vertcat(*rows)

    @cached_property
    def n_constraints(self) -> int:
        return 10 + P_MAX + N_NEIGHBOURS

    def _cost_functions(self, theta: ca.SX | None) -> dict[str, ca.Function]:
        """``stage``, ``terminal`` and ``constraints`` with ``θ`` as their last input (``theta``
        a symbol) or with this problem's numbers in it (``None``)."""
        b = ca.SX.sym("b", NB)
        u = ca.SX.sym("u", NU)
        bref = ca.SX.sym("bref", NB)
        uref = ca.SX.sym("uref", NU)
        obs = ca.SX.sym("obs", P_MAX, 3)
        nbr = ca.SX.sym("nbr", N_NEIGHBOURS, 4)
        t = ca.DM(self.cost_parameters) if theta is None else theta
        w, wu, wn = t[THETA["w"]], t[THETA["w_u"]], t[THETA["w_n"]]
        q1, q2 = t[THETA["q1"]], t[THETA["q2"]]
        db, du = b - bref, u - uref
        track = ca.sum1(w * db**2) + ca.sum1(wu * du**2)
        cons = self._symbolic_constraints(b, u, obs, nbr, theta)
        expo = _barrier(cons, q1, q2)
        barrier = ca.sum1(expo)
        stage = track + barrier
        z = ca.vertcat(b, u)
        jc = ca.jacobian(cons, z)
        # Gauss–Newton barrier Hessian q1 q2² e^{q2 F} ∇F ∇Fᵀ (docs/design.md#cilqg), exact
        # tracking Hessian
        hess = ca.diag(ca.vertcat(2 * w, 2 * wu)) + jc.T @ ca.diag(q2**2 * expo) @ jc
        grad = ca.gradient(stage, z)
        term = ca.sum1(wn * db**2)
        # the terminal belief has no input; its barrier uses the reference input
        cons_n = self._symbolic_constraints(b, uref, obs, nbr, theta)
        expo_n = _barrier(cons_n, q1, q2)
        term_full = term + ca.sum1(expo_n)
        jn = ca.jacobian(cons_n, b)
        hess_n = ca.diag(2 * wn) + jn.T @ ca.diag(q2**2 * expo_n) @ jn
        extra = [] if theta is None else [theta]
        return {
            "stage": ca.Function("stage", [b, u, bref, uref, obs, nbr, *extra],
                                 [stage, grad, hess, track]),
            "terminal": ca.Function("terminal", [b, bref, uref, obs, nbr, *extra],
                                    [term_full, ca.gradient(term_full, b), hess_n, term]),
            "constraints": ca.Function("constraints", [b, u, obs, nbr, *extra], [cons]),
        }

    @cached_property
    def functions(self) -> dict[str, ca.Function]:
        """Interpreted functions: ``dynamics``, ``stage``, ``terminal``, ``constraints`` (the
        Jacobians of the dynamics are in :attr:`horizon_functions`, compiled)."""
        b = ca.SX.sym("b", NB)
        u = ca.SX.sym("u", NU)
        return {"dynamics": ca.Function("dynamics", [b, u], [self._symbolic_dynamics(b, u)]),
                **self._cost_functions(None)}

    @cached_property
    def horizon_functions(self) -> dict[str, ca.Function]:
        """The per-stage functions mapped over the horizon (one call for all ``N`` stages)."""
        f = self.stage_functions
        n = self.horizon
        return {"linearise": f["linearise"].map(n), "stage": f["stage"].map(n),
                "dynamics": f["dynamics"]}

    @cached_property
    def stage_functions(self) -> dict[str, ca.Function]:
        """One stage's compiled ``dynamics (b, u) -> b'``, ``linearise (b, u) -> (b', A, B)``,
        ``stage`` and ``terminal`` costs, each unmapped.

        Each is compiled once for every scenario: ``ΔT``, ``Σ_m``, ``R`` and ``θ`` are its
        inputs rather than constants (see :mod:`planner.compiled`).
        """
        b = ca.SX.sym("b", NB)
        u = ca.SX.sym("u", NU)
        dt = ca.SX.sym("dt")
        qm = ca.SX.sym("input_cov", 3, 3)
        rn = ca.SX.sym("nav_cov", 5, 5)
        nxt = self._symbolic_dynamics(b, u, dt, qm, rn)
        # reverse mode, one sweep per output: 39 k instructions against forward mode's 61 k
        # (1.5× faster compiled); the result is [∂F/∂(b, u)]ᵀ [23, 20]
        jac_t = ca.jtimes(nxt, ca.vertcat(b, u), ca.DM.eye(NB), True)
        generic = ca.Function(f"swarmtrack_belief_linearise_v2_{self._sigma_tag}",
                              [b, u, dt, qm, rn], list(ca.cse([nxt, jac_t])))
        lin = _compiled_generic(generic)
        bb = ca.SX.sym("b", NB)
        uu = ca.SX.sym("u", NU)
        nxt_b, jac_tb = lin(bb, uu, self.dt_s, ca.DM(self.input_cov), ca.DM(self.nav_cov))
        bound = ca.Function("linearise_bound", [bb, uu],
                            [nxt_b, jac_tb[:NB, :].T, jac_tb[NB:, :].T])
        dyn_generic = ca.Function(f"swarmtrack_belief_dynamics_v1_{self._sigma_tag}",
                                  [b, u, dt, qm, rn], [ca.cse(nxt)])
        dyn = _compiled_generic(dyn_generic)
        dyn_bound = ca.Function("dynamics_bound", [bb, uu],
                                [dyn(bb, uu, self.dt_s, ca.DM(self.input_cov),
                                     ca.DM(self.nav_cov))])
        generic_costs = self._cost_functions(ca.SX.sym("theta", N_THETA))
        theta = ca.DM(self.cost_parameters)
        bound_costs = {}
        for key, name in (("stage", "swarmtrack_stage_cost_v3"),
                          ("terminal", "swarmtrack_terminal_cost_v3")):
            fn = generic_costs[key]
            cost = _compiled_generic(ca.Function(name, fn.sx_in(), fn.call(fn.sx_in())))
            args = [ca.SX.sym(f"a{i}", fn.size1_in(i), fn.size2_in(i))
                    for i in range(fn.n_in() - 1)]
            bound_costs[key] = ca.Function(f"{key}_bound", args, cost(*args, theta))
        return {"linearise": bound, "dynamics": dyn_bound, **bound_costs}

    @cached_property
    def forward_pass(self) -> ca.Function:
        """CILQG's forward pass over the horizon as one compiled function (docs/design.md#cilqg):
        ``u_j = ū_j + λ k_j + K_j (b_j − b̄_j)``, ``b_{j+1} = F(b_j, u_j)``, and the cost.

        ``(b0 [20], ū [3, N], b̄ [20, N], k [3, N], K [3, 20N], λ, b_ref [20, N+1],
        u_ref [3, N], obstacles [P_MAX, 3], neighbours [K, 4(N+1)]) -> (beliefs [20, N+1],
        inputs [3, N], cost)``, with ``K_j`` the columns ``20j … 20j+19`` of ``K`` and stage
        ``j``'s neighbours the columns ``4j … 4j+3``. Compiled once per machine and
        horizon, its numbers as inputs like :attr:`stage_functions`."""
        n = self.horizon
        dt = ca.SX.sym("dt")
        qm = ca.SX.sym("input_cov", 3, 3)
        rn = ca.SX.sym("nav_cov", 5, 5)
        theta = ca.SX.sym("theta", N_THETA)
        costs = self._cost_functions(theta)
        b0 = ca.SX.sym("b0", NB)
        u_nom, b_nom = ca.SX.sym("u_nom", NU, n), ca.SX.sym("b_nom", NB, n)
        k, gain, step = ca.SX.sym("k", NU, n), ca.SX.sym("K", NU, NB * n), ca.SX.sym("step")
        b_ref, u_ref = ca.SX.sym("b_ref", NB, n + 1), ca.SX.sym("u_ref", NU, n)
        obs = ca.SX.sym("obs", P_MAX, 3)
        nbr = ca.SX.sym("nbr", N_NEIGHBOURS, 4 * (n + 1))
        b, beliefs, inputs, cost = b0, [b0], [], ca.SX(0)
        for j in range(n):
            u = (u_nom[:, j] + step * k[:, j]
                 + gain[:, NB * j:NB * (j + 1)] @ (b - b_nom[:, j]))
            cost += costs["stage"](b, u, b_ref[:, j], u_ref[:, j], obs, nbr[:, 4 * j:4 * j + 4],
                                   theta)[0]
            b = self._symbolic_dynamics(b, u, dt, qm, rn)
            beliefs.append(b)
            inputs.append(u)
        cost += costs["terminal"](b, b_ref[:, n], u_ref[:, n - 1], obs, nbr[:, 4 * n:], theta)[0]
        args = [b0, u_nom, b_nom, k, gain, step, b_ref, u_ref, obs, nbr]
        outs = list(ca.cse([ca.horzcat(*beliefs), ca.horzcat(*inputs), cost]))
        generic = _compiled_generic(ca.Function(
            f"swarmtrack_forward_pass_n{n}_v3_{self._sigma_tag}", [*args, dt, qm, rn, theta],
            outs))
        bound = [ca.SX.sym(f"a{i}", a.shape[0], a.shape[1]) for i, a in enumerate(args)]
        fn: ca.Function = ca.Function(
            "forward_pass", bound, generic(*bound, self.dt_s, ca.DM(self.input_cov),
                                           ca.DM(self.nav_cov), ca.DM(self.cost_parameters)))
        return fn

    def cost(self, beliefs: FloatArray, inputs: FloatArray, b_ref: FloatArray,
             u_ref: FloatArray, obstacles: FloatArray,
             neighbours: FloatArray | None = None) -> tuple[float, float]:
        """``(total cost with barriers, tracking cost alone)`` of a trajectory.

        ``beliefs [N+1, 20]``, ``inputs [N, 3]``, ``b_ref [N+1, 20]``, ``u_ref [N, 3]``,
        ``obstacles [P_MAX, 3]``, ``neighbours [N+1, K, 4]`` (default: none).
        """
        f = self.horizon_functions["stage"]
        n = self.horizon
        nbr = no_neighbours(n + 1) if neighbours is None else np.asarray(neighbours, float)
        total, _, _, track = f(beliefs[:n].T, inputs.T, b_ref[:n].T, u_ref.T,
                               ca.repmat(ca.DM(obstacles), 1, n), stage_columns(nbr[:n]))
        tn, _, _, trk_n = self.functions["terminal"](beliefs[n], b_ref[n], u_ref[-1], obstacles,
                                                     nbr[n])
        return (float(np.sum(np.asarray(total))) + float(tn),
                float(np.sum(np.asarray(track))) + float(trk_n))

    def rollout(self, b0: FloatArray, inputs: FloatArray) -> FloatArray:
        """Beliefs ``[N+1, 20]`` under an open-loop input sequence ``[N, 3]``."""
        f = self.functions["dynamics"]
        out = np.zeros((len(inputs) + 1, NB))
        out[0] = b0
        for j, u in enumerate(inputs):
            out[j + 1] = np.asarray(f(out[j], u)).ravel()
        return out


_GENERIC: dict[str, ca.Function] = {}


def _compiled_generic(fn: ca.Function) -> ca.Function:
    """One compiled copy per process of a function whose name says everything written into
    it (the scenario's numbers are its inputs)."""
    from planner.compiled import compiled

    if fn.name() not in _GENERIC:
        _GENERIC[fn.name()] = compiled(fn)
    return _GENERIC[fn.name()]


def no_neighbours(stages: int) -> FloatArray:
    """``[stages, K, 4]`` neighbour slots that are all unused (far away, distance 0)."""
    out = np.zeros((stages, N_NEIGHBOURS, 4))
    out[..., :3] = FAR_AWAY_M
    return out


def stage_columns(neighbours: FloatArray) -> FloatArray:
    """Neighbour slots ``[S, K, 4]`` of ``S`` stages as the mapped functions take them:
    ``[K, 4S]``, stage-major."""
    s, k, w = neighbours.shape
    return np.ascontiguousarray(neighbours.transpose(1, 0, 2).reshape(k, w * s))


def obstacle_array(obstacles: list[tuple[float, float, float]], near_xy: FloatArray) -> FloatArray:
    """The ``P_MAX`` obstacles ``[P_MAX, 3]`` (x, y, radius) nearest ``near_xy``, padded."""
    out = np.tile([FAR_AWAY_M, FAR_AWAY_M, 0.0], (P_MAX, 1))
    ranked = sorted(obstacles, key=lambda o: np.hypot(o[0] - near_xy[0], o[1] - near_xy[1]) - o[2])
    for k, o in enumerate(ranked[:P_MAX]):
        out[k] = o
    return out
