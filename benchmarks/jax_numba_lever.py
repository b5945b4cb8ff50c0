"""Lever: do JAX (jit) or Numba beat CasADi's generated C on CILQG's hot functions?

The verdict was no: neither is a project dependency. This script keeps the measurement
reproducible.

Inputs: the script first runs the paper scenario (``scenarios/paper.toml``) offline for 20 s,
as ``swarmtrack bench control`` does, and logs every 3-UAV CILQG iteration's linearisation
point (beliefs [3, N, 20], inputs [3, N, 3]) and its backward-pass arguments.

Measured, each against the project's compiled C as the reference ("vs ref" is the ratio to it):

  a. belief-dynamics Jacobian (b' and [A|B]): CasADi's C (``BufferedFunction`` of
     ``linearise.map(S)``, called and reshaped as ``planner.cilqg.CILQG._iterate`` does) vs
     ``jax.jit(vmap(jacfwd / jacrev))`` of a port of ``TrackingProblem._symbolic_dynamics``;
     S = 1 (one stage), 12 (3 UAVs x N=4), 96 (24 UAVs x 4).
  b1. belief dynamics b' = F(b, u): CasADi's C vs a Numba ``njit`` port and ``jax.jit``.
  b2. backward pass: ``planner/backward_pass.c`` vs a line-by-line Numba port, both through
      the project's ctypes wrapper and as raw kernels.

How: for each table, every implementation is called once per round, in an order rotated each
round (so drift in load hits all alike); a sample is the mean over ``--inner`` consecutive
calls on different logged points (fewer for big batches: about inner x 12 stages a sample);
the table shows the median of ``--rounds`` samples. First calls (JAX trace and compile, Numba
compile) are timed apart and not in the tables. The accuracy lines give the largest relative
difference from the reference over every logged point.

Run (from the repo root; jax and numba go in a throwaway venv, not in the project's):

    python3 -m venv /tmp/levers
    /tmp/levers/bin/pip install -e . jax jaxlib numba
    nice -n 10 /tmp/levers/bin/python benchmarks/jax_numba_lever.py [--rounds 400] [--inner 10]

or, from any venv with the project's dependencies and jax, jaxlib and numba,
``PYTHONPATH=. python benchmarks/jax_numba_lever.py``. The compiled C is cached under
``$SWARMTRACK_CACHE`` (default ``~/.cache/swarmtrack``); on a cold cache the logging run builds
it first. The defaults take about 2 minutes on 2 cores (the install about 1).
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path
from typing import Any

import casadi as ca
import jax
import jax.numpy as jnp
import numba
import numpy as np
from numba import njit

from gcs.pipeline import TrackingPipeline
from planner.backward_pass import compiled_backward_pass, pass_buffers
from planner.config import load_scenario
from planner.fastcall import BufferedFunction
from planner.tracking_problem import NB, NU
from planner.uav_belief import TRIU
from swarmtrack.offline import simulate

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "scenarios" / "paper.toml"
LOG_S = 20.0
NZ = NB + NU
BW_KEYS = ("ab", "grads", "hess", "vx", "vxx", "mu", "u_nom")
# label, UAVs side by side (None: one stage, no UAV or stage axes)
SHAPES = (("S=1", None), ("S=12 (3 UAV x 4)", 3), ("S=96 (24 UAV x 4)", 24))
CAS_LIN = "CasADi C linearise (BufferedFunction)"
CAS_DYN = "CasADi C dynamics (BufferedFunction)"
C_BP = "C backward pass (project's ctypes wrapper)"
JAX_LIN_VARIANTS = {"jax jacfwd, unrolled solve": ("unrolled", "fwd"),
                    "jax jacrev, unrolled solve": ("unrolled", "rev"),
                    "jax jacfwd, jnp.linalg.solve": ("linalg", "fwd")}
# in a fresh interpreter, so that nothing here has imported their dependencies yet
IMPORT_PROBE = ("import time, numpy; t0 = time.perf_counter(); import jax; "
                "t1 = time.perf_counter(); import numba; print(t1 - t0, time.perf_counter() - t1)")

jax.config.update("jax_enable_x64", True)  # the C is double precision

Case = Callable[[int], Any]  # point index -> result


# ---------------------------------------------------------------- logged points
@dataclass
class Points:
    """CILQG's inputs, one row per logged 3-UAV iteration."""

    lin_b: np.ndarray  # [I, 3, N, NB]
    lin_u: np.ndarray  # [I, 3, N, NU]
    bw: dict[str, np.ndarray]  # the backward pass's arguments BW_KEYS, each [I, ...]
    lo: np.ndarray
    hi: np.ndarray
    slack: np.ndarray

    @property
    def count(self) -> int:
        return self.lin_b.shape[0]

    def stages(self, m_uav: int | None) -> tuple[np.ndarray, np.ndarray]:
        """Beliefs and inputs per point: [I, NB], [I, NU] (one stage) or [I, m_uav, N, NB],
        [I, m_uav, N, NU] (iterations i, i+1, ... side by side)."""
        if m_uav is None:
            return (np.ascontiguousarray(self.lin_b[:, 0, 0]),
                    np.ascontiguousarray(self.lin_u[:, 0, 0]))
        reps = m_uav // 3
        return tuple(np.concatenate([np.roll(x, -r, axis=0) for r in range(reps)], axis=1)
                     for x in (self.lin_b, self.lin_u))


def log_points(pipeline: TrackingPipeline, duration_s: float) -> Points:
    """Run the pipeline's scenario offline, logging the solver's 3-UAV iterations (its methods
    wrapped on this instance only)."""
    solver = pipeline.solver
    iterate, backward = solver._iterate, solver._backward
    lin_b, lin_u, bw = [], [], []

    def logged_iterate(b0, beliefs, u, *args, **kwargs):
        if beliefs.shape[0] == 3:
            lin_b.append(beliefs[:, :u.shape[1]].copy())
            lin_u.append(u.copy())
        return iterate(b0, beliefs, u, *args, **kwargs)

    def logged_backward(*args):
        if args[0].shape[0] == 3:
            bw.append([np.array(x, copy=True) for x in args[:len(BW_KEYS)]])
        return backward(*args)

    solver._iterate, solver._backward = logged_iterate, logged_backward
    simulate(pipeline.scenario, duration_s=duration_s, pipeline=pipeline)
    assert len(lin_b) == len(bw) > 0
    lo, hi = (np.array(x, dtype=float) for x in pipeline.problem.input_bounds)
    return Points(np.stack(lin_b), np.stack(lin_u),
                  {k: np.stack([b[i] for b in bw]) for i, k in enumerate(BW_KEYS)},
                  lo, hi, np.array(solver.box_slack, dtype=float))


# ---------------------------------------------------------------- the belief dynamics' constants
@dataclass(frozen=True)
class Belief:
    """What ``TrackingProblem._symbolic_dynamics`` takes from the problem."""

    dt: float
    input_cov: np.ndarray
    nav_cov: np.ndarray
    lam: float
    wm: np.ndarray
    wc: np.ndarray
    idx: np.ndarray  # [5, 5]: the index in b of cov[i, j]
    tri_i: np.ndarray
    tri_j: np.ndarray

    @classmethod
    def of(cls, pipeline: TrackingPipeline) -> Belief:
        p = pipeline.problem
        n = 5
        lam = p.ukf_alpha**2 * (n + p.ukf_kappa) - n
        wm = np.array([lam / (n + lam)] + [0.5 / (n + lam)] * (2 * n))
        wc = wm.copy()
        wc[0] = wm[0] + 1 - p.ukf_alpha**2 + p.ukf_beta
        idx = np.zeros((5, 5), dtype=np.int64)
        for k, (i, j) in enumerate(zip(TRIU[0], TRIU[1], strict=True)):
            idx[i, j] = idx[j, i] = 5 + k
        return cls(p.dt_s, pipeline.input_cov, pipeline.nav_cov, lam, wm, wc, idx,
                   np.asarray(TRIU[0]), np.asarray(TRIU[1]))

    def numba_args(self) -> tuple[Any, ...]:
        return (self.dt, self.input_cov, self.nav_cov, self.wm, self.wc, self.lam, self.idx,
                self.tri_i, self.tri_j)


# ---------------------------------------------------------------- JAX port of the belief dynamics
def _cholesky5_jax(p, floor: float | None = None):
    """Lower Cholesky factor of a 5x5 as nested lists of scalars, unrolled like CasADi's SX;
    ``floor`` clamps the pivots as ``_chol5`` does for the sigma points' root."""
    el = [[None] * 5 for _ in range(5)]
    for i in range(5):
        for j in range(i + 1):
            acc = p[i, j]
            for k in range(j):
                acc = acc - el[i][k] * el[j][k]
            if i != j:
                el[i][j] = acc / el[j][j]
            else:
                el[i][j] = jnp.sqrt(acc if floor is None else jnp.maximum(acc, floor))
    return el


def _spd_solve_unrolled(s, rhs):
    """s^{-1} rhs for SPD s [5, 5] by an unrolled Cholesky."""
    el = _cholesky5_jax(s)
    cols = []
    for c in range(rhs.shape[1]):
        y = [None] * 5
        for i in range(5):
            acc = rhs[i, c]
            for k in range(i):
                acc = acc - el[i][k] * y[k]
            y[i] = acc / el[i][i]
        x = [None] * 5
        for i in reversed(range(5)):
            acc = y[i]
            for k in range(i + 1, 5):
                acc = acc - el[k][i] * x[k]
            x[i] = acc / el[i][i]
        cols.append(jnp.stack(x))
    return jnp.stack(cols, axis=1)


def make_jax_dynamics(c: Belief, solve: str):
    """b [20], u [3] -> b' [20]; ``solve``: "unrolled" or "linalg" (jnp.linalg.solve)."""
    q_in, r_nav, idx = jnp.asarray(c.input_cov), jnp.asarray(c.nav_cov), jnp.asarray(c.idx)
    wm, wc, dt, n = jnp.asarray(c.wm), jnp.asarray(c.wc), c.dt, 5

    def uav_step(s, u):
        phi, beta = s[3], s[4]
        return jnp.stack([
            s[0] + u[0] * jnp.cos(phi) * jnp.cos(beta) * dt,
            s[1] + u[0] * jnp.cos(phi) * jnp.sin(beta) * dt,
            s[2] + u[0] * jnp.sin(phi) * dt,
            s[3] + u[1] * dt,
            s[4] + u[2] * dt])

    def dynamics(b, u):
        mean = b[:5]
        el = _cholesky5_jax((n + c.lam) * b[idx], floor=1e-12)
        zero = jnp.zeros((), b.dtype)
        root = jnp.stack([jnp.stack([el[i][j] if j <= i else zero for j in range(5)])
                          for i in range(5)])
        chi = jnp.concatenate([mean[None], mean[None] + root.T, mean[None] - root.T])  # [11, 5]
        out = jax.vmap(uav_step, in_axes=(0, None))(chi, u)
        m = wm @ out
        d = out - m
        p = (d * wc[:, None]).T @ d
        phi, beta = mean[3], mean[4]
        g = jnp.zeros((5, 3), b.dtype)
        g = g.at[0, 0].set(jnp.cos(phi) * jnp.cos(beta)).at[1, 0].set(jnp.cos(phi) * jnp.sin(beta))
        g = g.at[2, 0].set(jnp.sin(phi)).at[3, 1].set(1.0).at[4, 2].set(1.0)
        p = p + dt**2 * (g @ q_in @ g.T)
        s = p + r_nav
        x = _spd_solve_unrolled(s, p) if solve == "unrolled" else jnp.linalg.solve(s, p)
        p_post = p - p @ x
        p_post = 0.5 * (p_post + p_post.T)
        return jnp.concatenate([m, p_post[c.tri_i, c.tri_j]])

    return dynamics


def make_jax_linearise(c: Belief, solve: str, mode: str):
    """b [20], u [3] -> (b' [20], [A|B] [20, 23]); ``mode``: "fwd" or "rev"."""
    dyn = make_jax_dynamics(c, solve)

    def f_z(z):
        y = dyn(z[:NB], z[NB:])
        return y, y

    jac = jax.jacfwd(f_z, has_aux=True) if mode == "fwd" else jax.jacrev(f_z, has_aux=True)

    def lin(b, u):
        ab, nxt = jac(jnp.concatenate([b, u]))
        return nxt, ab

    return lin


def jax_batched(fn, nd: int):
    """vmap over the leading ``nd`` axes (UAVs, stages), jitted."""
    for _ in range(nd):
        fn = jax.vmap(fn)
    return jax.jit(fn)


# ---------------------------------------------------------------- Numba ports
@njit
def _nb_dyn_one(b, u, dt, q_in, r_nav, wm, wc, lam, idx, tri_i, tri_j, out):
    n = 5
    cov = np.empty((5, 5))
    for i in range(5):
        for j in range(5):
            cov[i, j] = (n + lam) * b[idx[i, j]]
    el = np.zeros((5, 5))
    for i in range(5):
        for j in range(i + 1):
            acc = cov[i, j]
            for k in range(j):
                acc -= el[i, k] * el[j, k]
            if i == j:
                el[i, j] = np.sqrt(max(acc, 1e-12))
            else:
                el[i, j] = acc / el[j, j]
    chi = np.empty((11, 5))
    for c in range(5):
        chi[0, c] = b[c]
    for i in range(5):
        for c in range(5):
            chi[1 + i, c] = b[c] + el[c, i]
            chi[6 + i, c] = b[c] - el[c, i]
    y = np.empty((11, 5))
    for k in range(11):
        phi, beta = chi[k, 3], chi[k, 4]
        cp = np.cos(phi)
        y[k, 0] = chi[k, 0] + u[0] * cp * np.cos(beta) * dt
        y[k, 1] = chi[k, 1] + u[0] * cp * np.sin(beta) * dt
        y[k, 2] = chi[k, 2] + u[0] * np.sin(phi) * dt
        y[k, 3] = chi[k, 3] + u[1] * dt
        y[k, 4] = chi[k, 4] + u[2] * dt
    m = np.zeros(5)
    for k in range(11):
        for c in range(5):
            m[c] += wm[k] * y[k, c]
    p = np.zeros((5, 5))
    for k in range(11):
        for r in range(5):
            dr = y[k, r] - m[r]
            for c in range(5):
                p[r, c] += wc[k] * dr * (y[k, c] - m[c])
    phi, beta = b[3], b[4]
    g = np.zeros((5, 3))
    g[0, 0] = np.cos(phi) * np.cos(beta)
    g[1, 0] = np.cos(phi) * np.sin(beta)
    g[2, 0] = np.sin(phi)
    g[3, 1] = 1.0
    g[4, 2] = 1.0
    for r in range(5):
        for c in range(5):
            acc = 0.0
            for i in range(3):
                for j in range(3):
                    acc += g[r, i] * q_in[i, j] * g[c, j]
            p[r, c] += dt * dt * acc
    # x = s^{-1} p by Cholesky of s = p + R (SPD)
    s = p + r_nav
    ls = np.zeros((5, 5))
    for i in range(5):
        for j in range(i + 1):
            acc = s[i, j]
            for k in range(j):
                acc -= ls[i, k] * ls[j, k]
            if i == j:
                ls[i, j] = np.sqrt(acc)
            else:
                ls[i, j] = acc / ls[j, j]
    x = np.empty((5, 5))
    yv = np.empty(5)
    for c in range(5):
        for i in range(5):
            acc = p[i, c]
            for k in range(i):
                acc -= ls[i, k] * yv[k]
            yv[i] = acc / ls[i, i]
        for i in range(4, -1, -1):
            acc = yv[i]
            for k in range(i + 1, 5):
                acc -= ls[k, i] * x[k, c]
            x[i, c] = acc / ls[i, i]
    post = np.empty((5, 5))
    for r in range(5):
        for c in range(5):
            acc = p[r, c]
            for k in range(5):
                acc -= p[r, k] * x[k, c]
            post[r, c] = acc
    for c in range(5):
        out[c] = m[c]
    for k in range(15):
        i, j = tri_i[k], tri_j[k]
        out[5 + k] = 0.5 * (post[i, j] + post[j, i])


@njit
def nb_dynamics_batch(b, u, dt, q_in, r_nav, wm, wc, lam, idx, tri_i, tri_j):
    """b [S, 20], u [S, 3] -> [S, 20]"""
    s = b.shape[0]
    out = np.empty((s, 20))
    for k in range(s):
        _nb_dyn_one(b[k], u[k], dt, q_in, r_nav, wm, wc, lam, idx, tri_i, tri_j, out[k])
    return out


@njit
def nb_dynamics_one(b, u, dt, q_in, r_nav, wm, wc, lam, idx, tri_i, tri_j):
    out = np.empty(20)
    _nb_dyn_one(b, u, dt, q_in, r_nav, wm, wc, lam, idx, tri_i, tri_j, out)
    return out


@njit
def _nb_positive_definite3(a):
    d = a[0, 0]
    if not (d > 0.0):
        return False
    l00 = np.sqrt(d)
    l10 = a[1, 0] / l00
    l20 = a[2, 0] / l00
    d = a[1, 1] - l10 * l10
    if not (d > 0.0):
        return False
    l11 = np.sqrt(d)
    l21 = (a[2, 1] - l20 * l10) / l11
    d = a[2, 2] - l20 * l20 - l21 * l21
    return d > 0.0


@njit
def _nb_inverse3(a, out):
    c00 = a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]
    c01 = a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]
    c02 = a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]
    det = a[0, 0] * c00 + a[0, 1] * c01 + a[0, 2] * c02
    s = 1.0 / det
    out[0, 0] = c00 * s
    out[0, 1] = (a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2]) * s
    out[0, 2] = (a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1]) * s
    out[1, 0] = c01 * s
    out[1, 1] = (a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0]) * s
    out[1, 2] = (a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2]) * s
    out[2, 0] = c02 * s
    out[2, 1] = (a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1]) * s
    out[2, 2] = (a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]) * s


@njit
def _nb_towards(u, step, lo, hi):
    t = u + step
    cut = (lo if t < lo else (hi if t > hi else t)) - u
    return 0.0 if cut * step < 0.0 else cut


@njit
def _nb_keep_in_box(k, gain, quu, qu, qux, un, lo, hi, slack):
    box_lo = np.empty(3)
    box_hi = np.empty(3)
    newton = np.empty(3)
    pas = np.zeros(3, np.bool_)
    anyp = False
    for i in range(3):
        box_lo[i] = lo[i] - slack[i]
        box_hi[i] = hi[i] + slack[i]
        t = un[i] + k[i]
        pas[i] = (t > box_hi[i]) or (t < box_lo[i])
        anyp |= pas[i]
        newton[i] = k[i]
    if not anyp:
        return
    k_c = np.empty(3)
    h = np.empty((3, 3))
    h_inv = np.empty((3, 3))
    r = np.empty(3)
    kept = np.empty(3)
    for i in range(3):
        k_c[i] = _nb_towards(un[i], newton[i], lo[i], hi[i]) if pas[i] else 0.0
    for i in range(3):
        for j in range(3):
            if (not pas[i]) and (not pas[j]):
                h[i, j] = quu[i, j]
            else:
                h[i, j] = 1.0 if (i == j and pas[i]) else 0.0
    _nb_inverse3(h, h_inv)
    for i in range(3):
        acc = qu[i]
        for j in range(3):
            acc += quu[i, j] * k_c[j]
        r[i] = 0.0 if pas[i] else acc
    for i in range(3):
        step = k_c[i]
        for j in range(3):
            step -= h_inv[i, j] * r[j]
        kept[i] = k_c[i] if pas[i] else _nb_towards(un[i], step, box_lo[i], box_hi[i])
    model = 0.0
    for i in range(3):
        hk = 0.0
        for j in range(3):
            hk += quu[i, j] * kept[j]
        model += kept[i] * qu[i] + 0.5 * kept[i] * hk
    if model > 0.0:
        scale = np.inf
        for i in range(3):
            if newton[i] > 0.0:
                room = (box_hi[i] - un[i]) / newton[i]
            elif newton[i] < 0.0:
                room = (box_lo[i] - un[i]) / newton[i]
            else:
                room = np.inf
            if room < scale:
                scale = room
        scale = 0.0 if scale < 0.0 else (1.0 if scale > 1.0 else scale)
        for i in range(3):
            k[i] = scale * newton[i]
        return
    for i in range(3):
        k[i] = kept[i]
        for c in range(20):
            acc = 0.0
            for j in range(3):
                acc -= h_inv[i, j] * (0.0 if pas[j] else qux[j, c])
            gain[i, c] = acc


@njit
def nb_backward_pass(ab, grads, hess, vx_all, vxx_all, mu, u_nom, lo, hi, slack,
                     k_out, gain_out, d1, d2, ok):
    """The C pass line by line; vx_all, vxx_all overwritten like the C."""
    m_count, n = u_nom.shape[0], u_nom.shape[1]
    w = np.empty((20, 23))
    q = np.empty(23)
    qq = np.empty((23, 23))
    quu = np.empty((3, 3))
    quu_inv = np.empty((3, 3))
    qux = np.empty((3, 20))
    t = np.empty((3, 20))
    quu_k = np.empty(3)
    vxx_new = np.empty((20, 20))
    for m in range(m_count):
        vx = vx_all[m]
        vxx = vxx_all[m]
        d1[m] = 0.0
        d2[m] = 0.0
        ok[m] = 1
        k_out[m] = 0.0
        gain_out[m] = 0.0
        for j in range(n - 1, -1, -1):
            a = ab[m, j]
            g = grads[m, j]
            h = hess[m, j]
            k = k_out[m, j]
            gain = gain_out[m, j]
            for c in range(23):
                q[c] = g[c]
            for i in range(20):
                for c in range(23):
                    q[c] += a[i, c] * vx[i]
            for i in range(20):
                for c in range(23):
                    w[i, c] = 0.0
                for l in range(20):
                    vil = vxx[i, l]
                    for c in range(23):
                        w[i, c] += vil * a[l, c]
            for r in range(23):
                for c in range(23):
                    qq[r, c] = h[r, c]
            for i in range(20):
                for r in range(23):
                    air = a[i, r]
                    for c in range(23):
                        qq[r, c] += air * w[i, c]
            for i in range(3):
                for jj in range(3):
                    quu[i, jj] = qq[20 + i, 20 + jj]
                quu[i, i] += mu[m]
                for c in range(20):
                    qux[i, c] = qq[20 + i, c]
            if not _nb_positive_definite3(quu):
                ok[m] = 0
                break
            _nb_inverse3(quu, quu_inv)
            qu = q[20:]
            for i in range(3):
                acc = 0.0
                for jj in range(3):
                    acc -= quu_inv[i, jj] * qu[jj]
                k[i] = acc
                for c in range(20):
                    s = 0.0
                    for jj in range(3):
                        s -= quu_inv[i, jj] * qux[jj, c]
                    gain[i, c] = s
            _nb_keep_in_box(k, gain, quu, qu, qux, u_nom[m, j], lo, hi, slack)
            for i in range(3):
                acc = 0.0
                for jj in range(3):
                    acc += quu[i, jj] * k[jj]
                quu_k[i] = acc
                d1[m] += k[i] * qu[i]
                d2[m] += 0.5 * k[i] * acc
            for c in range(20):
                acc = q[c]
                for i in range(3):
                    acc += gain[i, c] * (quu_k[i] + qu[i]) + qux[i, c] * k[i]
                vx[c] = acc
            for i in range(3):
                for c in range(20):
                    acc = qux[i, c]
                    for jj in range(3):
                        acc += quu[i, jj] * gain[jj, c]
                    t[i, c] = acc
            for r in range(20):
                for c in range(20):
                    acc = qq[r, c]
                    for i in range(3):
                        acc += gain[i, r] * t[i, c] + qux[i, r] * gain[i, c]
                    vxx_new[r, c] = acc
            for r in range(20):
                for c in range(20):
                    vxx[r, c] = 0.5 * (vxx_new[r, c] + vxx_new[c, r])


class NumbaBackwardPass:
    """Drop-in for planner.backward_pass.CompiledBackwardPass (same checks and copies)."""

    def __call__(self, ab, grads, hess, vx, vxx, mu, u_nom, lo, hi, slack):
        arrays, gains = pass_buffers(ab, grads, hess, vx, vxx, mu, u_nom, lo, hi, slack)
        nb_backward_pass(*arrays, *gains)
        k, gain, d1, d2, ok = gains
        return k, gain, d1, d2, ok.astype(bool)


# ---------------------------------------------------------------- timing and reporting
@dataclass(frozen=True)
class Timing:
    rounds: int
    inner: int
    points: int

    def medians(self, cases: dict[str, Case], stages: int = 1) -> dict[str, float]:
        """Median µs per call of each case, interleaved (see the module docstring)."""
        inner = max(1, min(self.inner, self.inner * 12 // stages))
        names = list(cases)
        for nm in names:  # warm
            for i in range(20):
                cases[nm](i % self.points)
        samples = {nm: np.empty(self.rounds) for nm in names}
        pc = time.perf_counter
        for r in range(self.rounds):
            order = names[r % len(names):] + names[:r % len(names)]
            base = (r * inner) % self.points
            for nm in order:
                fn = cases[nm]
                t0 = pc()
                for i in range(inner):
                    fn((base + i) % self.points)
                samples[nm][r] = (pc() - t0) / inner * 1e6
        return {nm: float(np.median(s)) for nm, s in samples.items()}


def first_call_s(call: Callable[[], Any]) -> float:
    t0 = time.perf_counter()
    call()
    return time.perf_counter() - t0


def rel_err(x, ref) -> tuple[float, float]:
    """(normwise max|d|/max|ref|, elementwise over entries > 1e-8 max|ref|)."""
    x, ref = np.asarray(x), np.asarray(ref)
    d = np.abs(x - ref)
    scale = np.max(np.abs(ref))
    norm = float(np.max(d) / scale) if scale > 0 else float(np.max(d))
    big = np.abs(ref) > 1e-8 * scale
    elem = float(np.max(d[big] / np.abs(ref)[big])) if big.any() else 0.0
    return norm, elem


def row_err(x, ref) -> float:
    """Max over rows (output components, axis -2) of max|d_row| / max|ref_row|."""
    x, ref = np.asarray(x), np.asarray(ref)
    scale = np.max(np.abs(ref), axis=-1, keepdims=True)
    return float(np.max(np.abs(x - ref) / np.where(scale > 0, scale, 1.0)))


def report(title: str, med: dict[str, float], ref_name: str, per_stage: int) -> None:
    print(f"\n{title}")
    print(f"  {'implementation':<44}{'µs/call':>10}{'µs/stage':>10}{'vs ref':>9}")
    for nm, v in med.items():
        print(f"  {nm:<44}{v:10.2f}{v / per_stage:10.2f}{v / med[ref_name]:8.2f}x")


def loadavg() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def import_times() -> tuple[float, float]:
    out = subprocess.run([sys.executable, "-c", IMPORT_PROBE], capture_output=True, text=True,
                         check=True).stdout.split()
    return float(out[0]), float(out[1])


def print_header() -> None:
    print("python", platform.python_version(), "| numpy", np.__version__, "| casadi",
          ca.__version__, "| jax", jax.__version__, "| jaxlib", version("jaxlib"), "| numba",
          numba.__version__)
    print("jax devices", jax.devices(), "| x64", jax.config.jax_enable_x64)
    print(f"nproc {len(os.sched_getaffinity(0))} | cpu {cpu_model()} | loadavg {loadavg()}")
    t_jax, t_numba = import_times()
    print(f"imports (fresh interpreter, after numpy): jax {t_jax:.2f} s, numba {t_numba:.2f} s")


# ---------------------------------------------------------------- a. Jacobian
def casadi_linearise(fn: ca.Function, b: np.ndarray, u: np.ndarray, m_uav: int | None) -> Case:
    """Point i -> (b', [A|B]) from the C, as the solver reads them; b' is [20, S] when
    batched (CasADi's layout; a view, overwritten by the next call)."""
    if m_uav is None:
        cas = BufferedFunction(fn)

        def one(i):
            out = cas(b[i], u[i])
            return out[0].ravel().copy(), np.concatenate([out[1], out[2]], axis=1)

        return one
    n = b.shape[2]
    s = m_uav * n
    cas = BufferedFunction(fn.map(s))

    def batch(i):
        # exactly planner.cilqg.CILQG._iterate's calls and reshapes
        lin = cas(b[i].reshape(s, NB).T, u[i].reshape(s, NU).T)
        a_all = lin[1].reshape(NB, m_uav, n, NB).transpose(1, 2, 0, 3)
        b_all = lin[2].reshape(NB, m_uav, n, NU).transpose(1, 2, 0, 3)
        return lin[0], np.concatenate([a_all, b_all], axis=3)

    return batch


def jax_linearise(c: Belief, solve: str, mode: str, b: np.ndarray, u: np.ndarray,
                  batched: bool) -> tuple[Case, float]:
    """Point i -> (b', [A|B]) from JAX, and its first call's seconds (trace and compile)."""
    fn = jax_batched(make_jax_linearise(c, solve, mode), 2 if batched else 0)
    t_first = first_call_s(lambda: jax.block_until_ready(fn(b[0], u[0])))

    def call(i):
        nxt, ab = fn(b[i], u[i])
        return np.asarray(nxt), np.asarray(ab)

    return call, t_first


def linearise_errors(ref: Case, call: Case, points: int, batched: bool) -> np.ndarray:
    """Worst over the points: b' (normwise, elementwise), [A|B] (normwise, elementwise,
    per row)."""
    worst = np.zeros(5)
    for i in range(points):
        rn, rab = ref(i)
        rn = np.array(rn).T.reshape(-1) if batched else rn
        rab = np.array(rab)
        jn, jab = call(i)
        jab = jab.reshape(rab.shape)
        worst = np.maximum(worst, [*rel_err(jn.reshape(-1), rn), *rel_err(jab, rab),
                                   row_err(jab, rab)])
    return worst


def bench_jacobian(fns: dict[str, ca.Function], c: Belief, pts: Points, timing: Timing) -> None:
    for label, m_uav in SHAPES:
        b, u = pts.stages(m_uav)
        batched = m_uav is not None
        s_count = b.shape[1] * b.shape[2] if batched else 1
        cases = {CAS_LIN: casadi_linearise(fns["linearise"], b, u, m_uav)}
        first = {}
        for name, (solve, mode) in JAX_LIN_VARIANTS.items():
            cases[name], first[name] = jax_linearise(c, solve, mode, b, u, batched)
        errs = {name: linearise_errors(cases[CAS_LIN], cases[name], pts.count, batched)
                for name in JAX_LIN_VARIANTS}
        med = timing.medians(cases, stages=s_count)
        report(f"a. belief-dynamics Jacobian (b' and [A|B]), {label}", med, CAS_LIN, s_count)
        for name, w in errs.items():
            print(f"  {name}: first call (trace+compile) {first[name]:.2f} s; max rel diff "
                  f"vs CasADi over {pts.count} pts: b' {w[0]:.1e} (elementwise {w[1]:.1e}), "
                  f"[A|B] {w[2]:.1e} (per row {w[4]:.1e}, elementwise {w[3]:.1e})")


# ---------------------------------------------------------------- b1. dynamics
def dynamics_cases(fns: dict[str, ca.Function], c: Belief, b: np.ndarray, u: np.ndarray,
                   ) -> tuple[dict[str, Case], float, float]:
    """The three implementations on [I, 20] (one stage) or [I, S, 20] points, and the
    Numba and JAX first calls' seconds."""
    batched = b.ndim == 3
    args = c.numba_args()
    nb_fn = nb_dynamics_batch if batched else nb_dynamics_one
    dyn = make_jax_dynamics(c, "unrolled")
    jdyn = jax.jit(jax.vmap(dyn) if batched else dyn)
    if batched:
        cas = BufferedFunction(fns["dynamics"].map(b.shape[1]))

        def cas_dyn(i):
            return cas(b[i].T, u[i].T)[0].T.copy()  # [S, 20], like the others
    else:
        cas = BufferedFunction(fns["dynamics"])

        def cas_dyn(i):
            return cas(b[i], u[i])[0].ravel().copy()

    def nb_dyn(i):
        return nb_fn(b[i], u[i], *args)

    def jax_dyn(i):
        return np.asarray(jdyn(b[i], u[i]))

    t_nb = first_call_s(lambda: nb_dyn(0))
    t_jax = first_call_s(lambda: jax.block_until_ready(jdyn(b[0], u[0])))
    cases = {CAS_DYN: cas_dyn, "numba njit dynamics": nb_dyn,
             "jax jit dynamics (unrolled solve)": jax_dyn}
    return cases, t_nb, t_jax


def bench_dynamics(fns: dict[str, ca.Function], c: Belief, pts: Points, timing: Timing) -> None:
    for label, m_uav in SHAPES:
        b, u = pts.stages(m_uav)
        if m_uav is not None:
            b, u = b.reshape(pts.count, -1, NB), u.reshape(pts.count, -1, NU)
        s_count = b.shape[1] if m_uav is not None else 1
        cases, t_nb, t_jax = dynamics_cases(fns, c, b, u)
        e_nb, e_jax = np.zeros(2), np.zeros(2)
        for i in range(pts.count):
            ref = cases[CAS_DYN](i)
            e_nb = np.maximum(e_nb, rel_err(cases["numba njit dynamics"](i), ref))
            e_jax = np.maximum(e_jax, rel_err(cases["jax jit dynamics (unrolled solve)"](i), ref))
        med = timing.medians(cases, stages=s_count)
        report(f"b1. belief dynamics b' = F(b, u), {label}", med, CAS_DYN, s_count)
        print(f"  numba first call (compile) {t_nb:.2f} s; jax first call {t_jax:.2f} s")
        print(f"  max rel diff vs CasADi: numba {e_nb[0]:.1e} (elementwise {e_nb[1]:.1e}), "
              f"jax {e_jax[0]:.1e} (elementwise {e_jax[1]:.1e})")


# ---------------------------------------------------------------- b2. backward pass
def raw_kernels(c_fn: Any, pts: Points) -> dict[str, Case]:
    """Both kernels called directly, the value function copied in each call (both overwrite
    it), into shared output buffers."""
    bw, lo, hi, slack = pts.bw, pts.lo, pts.hi, pts.slack
    m, n = bw["u_nom"].shape[1:3]
    vx, vxx = np.empty((m, NB)), np.empty((m, NB, NB))
    k, gain = np.empty((m, n, NU)), np.empty((m, n, NU, NB))
    d1, d2, ok = np.empty(m), np.empty(m), np.empty(m, np.intc)

    def c_raw(i):
        np.copyto(vx, bw["vx"][i])
        np.copyto(vxx, bw["vxx"][i])
        c_fn(m, n, bw["ab"][i].ctypes.data, bw["grads"][i].ctypes.data,
             bw["hess"][i].ctypes.data, vx.ctypes.data, vxx.ctypes.data,
             bw["mu"][i].ctypes.data, bw["u_nom"][i].ctypes.data, lo.ctypes.data,
             hi.ctypes.data, slack.ctypes.data, k.ctypes.data, gain.ctypes.data,
             d1.ctypes.data, d2.ctypes.data, ok.ctypes.data)

    def n_raw(i):
        np.copyto(vx, bw["vx"][i])
        np.copyto(vxx, bw["vxx"][i])
        nb_backward_pass(bw["ab"][i], bw["grads"][i], bw["hess"][i], vx, vxx, bw["mu"][i],
                         bw["u_nom"][i], lo, hi, slack, k, gain, d1, d2, ok)

    return {"C kernel via ctypes, raw": c_raw, "numba kernel, raw": n_raw}


def bench_backward(pts: Points, timing: Timing) -> None:
    cbp = compiled_backward_pass()
    assert cbp is not None, "the C backward pass did not build"
    nbp = NumbaBackwardPass()

    def args(i):
        return (*(pts.bw[k][i] for k in BW_KEYS), pts.lo, pts.hi, pts.slack)

    t_first = first_call_s(lambda: nbp(*args(0)))
    worst = dict.fromkeys(("k", "gain", "d1", "d2"), 0.0)
    ok_same = True
    for i in range(pts.count):
        rc, rn = cbp(*args(i)), nbp(*args(i))
        if rc.ok.any():
            for nm, x, y in zip(worst, rn[:4], (rc.k, rc.gain, rc.d1, rc.d2), strict=True):
                worst[nm] = max(worst[nm], rel_err(x[rc.ok], y[rc.ok])[0])
        ok_same &= bool(np.array_equal(rn[4], rc.ok))
    m, n = pts.bw["u_nom"].shape[1:3]
    cases = {C_BP: lambda i: cbp(*args(i)),
             "numba njit backward pass (same wrapper)": lambda i: nbp(*args(i)),
             **raw_kernels(cbp._fn, pts)}  # the C function behind the wrapper
    med = timing.medians(cases)
    report(f"b2. backward pass, M={m} UAVs x N={n} stages", med, C_BP, m * n)
    print(f"  raw numba / raw C: {med['numba kernel, raw'] / med['C kernel via ctypes, raw']:.2f}x")
    print(f"  numba first call (compile) {t_first:.2f} s; ok flags identical: {ok_same}; "
          f"max rel diff vs C: " + ", ".join(f"{k} {v:.1e}" for k, v in worst.items()))


# ---------------------------------------------------------------- main
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=400, help="samples per implementation")
    ap.add_argument("--inner", type=int, default=10, help="calls per sample (at S <= 12)")
    opts = ap.parse_args()
    print_header()
    pipeline = TrackingPipeline(load_scenario(SCENARIO))
    t0 = time.perf_counter()
    pts = log_points(pipeline, LOG_S)
    t_log = time.perf_counter() - t0
    n = pipeline.problem.horizon
    print(f"points: {LOG_S:.0f} s offline run of {SCENARIO.relative_to(REPO)} in {t_log:.1f} s")
    print(f"rounds {opts.rounds} x inner {opts.inner}; points {pts.count} logged CILQG "
          f"iterations (3 UAVs, N={n})")
    timing = Timing(opts.rounds, opts.inner, pts.count)
    fns = pipeline.problem.stage_functions
    belief = Belief.of(pipeline)
    bench_jacobian(fns, belief, pts, timing)
    bench_dynamics(fns, belief, pts, timing)
    bench_backward(pts, timing)
    print(f"\nloadavg at end {loadavg()}")


if __name__ == "__main__":
    main()
