"""CILQG's backward pass for ``M`` UAVs: compiled C (``planner/backward_pass.c``) or NumPy.

:mod:`planner.cilqg`'s backward pass and box-kept step (its docstring gives the why), written
with ``AB = [A | B]``: from the terminal value ``V_x [M, 20]``, ``V_xx [M, 20, 20]``, for
``j = N−1 … 0`` with ``AB_j = [A_j | B_j] [M, 20, 23]``, the stage gradient ``g_j [M, 23]``
and Hessian ``H_j [M, 23, 23]``:

.. math::
    q = g + AB^T V_x,\\ QQ = H + AB^T V_{xx} AB,\\ Q_{uu} = QQ_{uu} + μI,\\
    k = −Q_{uu}^{-1} Q_u,\\ K = −Q_{uu}^{-1} Q_{ux}\\ \\text{(box-kept,}
    \\ :func:`planner.cilqg.keep_in_box`\\text{)},

    V_x = Q_x + K^T (Q_{uu} k + Q_u) + Q_{ux}^T k,\\
    V_{xx} = Q_{xx} + K^T (Q_{uu} K + Q_{ux}) + Q_{ux}^T K

with the expected reduction's terms ``d_1 = Σ kᵀQ_u``, ``d_2 = ½ Σ kᵀQ_{uu}k``. A UAV whose
``Q_uu`` fails the Cholesky test anywhere has ``ok = False`` and its gains are not to be used.

The NumPy pass spends most of its time in the overhead of ~20 small stacked products per
stage; the C pass loops over UAVs and stages in one call. Both compute the same, to round-off
(``tests/test_cilqg_batch.py``); the C one is used when it builds (:mod:`planner.compiled`).
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from importlib import resources

import numpy as np

from planner.angles import FloatArray
from planner.compiled import shared_library
from planner.tracking_problem import NB, NU

NZ = NB + NU
# the loops want the vectoriser: GCC 12 at -O2 is 3× slower here (its cheap cost model)
C_FLAGS = ("-O3",)


@dataclass(frozen=True)
class Gains:
    """``k [M, N, 3]``, ``K [M, N, 3, 20]``, ``d1``, ``d2 [M]``, ``ok [M]`` (bool)."""

    k: FloatArray
    gain: FloatArray
    d1: FloatArray
    d2: FloatArray
    ok: np.ndarray


def numpy_backward_pass(ab: FloatArray, grads: FloatArray, hess: FloatArray, vx: FloatArray,
                        vxx: FloatArray, mu: FloatArray, u_nom: FloatArray, lo: FloatArray,
                        hi: FloatArray, slack: FloatArray) -> Gains:
    """The pass in stacked NumPy products. ``ab [M, N, 20, 23]``, ``grads [M, N, 23]``,
    ``hess [M, N, 23, 23]``, ``vx [M, 20]``, ``vxx [M, 20, 20]``, ``mu [M]``,
    ``u_nom [M, N, 3]``; ``lo``, ``hi``, ``slack [3]``."""
    m, n = u_nom.shape[:2]
    eye = np.eye(NU)
    k = np.zeros((m, n, NU))
    gain = np.zeros((m, n, NU, NB))
    d1, d2 = np.zeros(m), np.zeros(m)
    ok = np.ones(m, bool)
    for j in range(n - 1, -1, -1):
        # Q_x, Q_u and the blocks Q_xx, Q_ux, Q_uu of one [23, 23] product
        a = ab[:, j]
        q = grads[:, j] + np.einsum("mij,mi->mj", a, vx)
        qq = hess[:, j] + a.transpose(0, 2, 1) @ (vxx @ a)
        qx, qu = q[:, :NB], q[:, NB:]
        qxx, qux = qq[:, :NB, :NB], qq[:, NB:, :NB]
        quu = qq[:, NB:, NB:] + mu[:, None, None] * eye
        ok &= _positive_definite(quu)
        quu = np.where(ok[:, None, None], quu, eye)  # a failed UAV's pass is discarded
        quu_inv = np.linalg.inv(quu)
        kk, kg = keep_in_box(-np.einsum("mij,mj->mi", quu_inv, qu), -quu_inv @ qux, quu,
                             qu, qux, u_nom[:, j], lo, hi, slack)
        k[:, j], gain[:, j] = kk, kg
        quu_k = np.einsum("mij,mj->mi", quu, kk)
        d1 += np.einsum("mi,mi->m", kk, qu)
        d2 += 0.5 * np.einsum("mi,mi->m", kk, quu_k)
        vx = qx + np.einsum("mij,mi->mj", kg, quu_k + qu) + np.einsum("mij,mi->mj", qux, kk)
        vxx = qxx + kg.transpose(0, 2, 1) @ (quu @ kg + qux) + qux.transpose(0, 2, 1) @ kg
        vxx = 0.5 * (vxx + vxx.transpose(0, 2, 1))
    return Gains(k, gain, d1, d2, ok)


def keep_in_box(k: FloatArray, gain: FloatArray, quu: FloatArray, qu: FloatArray,
                qux: FloatArray, u_nom: FloatArray, lo: FloatArray, hi: FloatArray,
                slack: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The step ``k [M, 3]``, ``K [M, 3, 20]`` of each UAV whose ``u_nom + k`` passes
    ``[lo − slack, hi + slack]``, replaced by the box-kept one (:mod:`planner.cilqg`); the
    others are returned as they came. ``quu [M, 3, 3]``, ``qu [M, 3]``, ``qux [M, 3, 20]``,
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


def _positive_definite(a: FloatArray) -> np.ndarray:
    """Whether each ``a [M, k, k]`` admits a Cholesky factor (the one-UAV solver's test)."""
    try:
        np.linalg.cholesky(a)
        return np.ones(a.shape[0], bool)
    except np.linalg.LinAlgError:
        out = np.ones(a.shape[0], bool)
        for i in range(a.shape[0]):
            try:
                np.linalg.cholesky(a[i])
            except np.linalg.LinAlgError:
                out[i] = False
        return out


class CompiledBackwardPass:
    """The C pass through ``ctypes``; same arguments and result as
    :func:`numpy_backward_pass`."""

    def __init__(self, library: ctypes.CDLL) -> None:
        self._fn = library.swarmtrack_backward_pass_v1
        self._fn.restype = None
        # raw addresses: ``data_as`` would cost more than the pass itself at 3 UAVs
        self._fn.argtypes = [ctypes.c_int, ctypes.c_int] + [ctypes.c_void_p] * 15

    def __call__(self, ab: FloatArray, grads: FloatArray, hess: FloatArray, vx: FloatArray,
                 vxx: FloatArray, mu: FloatArray, u_nom: FloatArray, lo: FloatArray,
                 hi: FloatArray, slack: FloatArray) -> Gains:
        arrays, gains = pass_buffers(ab, grads, hess, vx, vxx, mu, u_nom, lo, hi, slack)
        m, n = u_nom.shape[:2]
        self._fn(m, n, *(x.ctypes.data for x in (*arrays, *gains)))
        k, gain, d1, d2, ok = gains
        return Gains(k, gain, d1, d2, ok.astype(bool))


def pass_buffers(ab: FloatArray, grads: FloatArray, hess: FloatArray, vx: FloatArray,
                 vxx: FloatArray, mu: FloatArray, u_nom: FloatArray, lo: FloatArray,
                 hi: FloatArray, slack: FloatArray) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """A compiled pass's arguments, checked and laid out as its loops read them: the inputs
    ``[ab, grads, hess, vx, vxx, mu, u_nom, lo, hi, slack]`` C-contiguous (``vx``, ``vxx``
    always copies: the pass overwrites the value function in place) and the outputs it fills,
    ``[k, gain, d1, d2, ok]``, for ``M`` UAVs over ``N`` stages (the shapes of the module
    docstring; any other raises ValueError)."""
    m, n = u_nom.shape[:2]
    shapes = ((ab, (m, n, NB, NZ)), (grads, (m, n, NZ)), (hess, (m, n, NZ, NZ)),
              (vx, (m, NB)), (vxx, (m, NB, NB)), (mu, (m,)), (u_nom, (m, n, NU)),
              (lo, (NU,)), (hi, (NU,)), (slack, (NU,)))
    for x, shape in shapes:  # the C loops trust these sizes
        if np.shape(x) != shape:
            raise ValueError(f"backward pass: an input of shape {np.shape(x)}, not {shape}")
    inputs = [np.ascontiguousarray(x, dtype=float) for x in (ab, grads, hess)]
    value = [np.array(vx, dtype=float, order="C"), np.array(vxx, dtype=float, order="C")]
    rest = [np.ascontiguousarray(x, dtype=float) for x in (mu, u_nom, lo, hi, slack)]
    outputs: list[np.ndarray] = [np.empty((m, n, NU)), np.empty((m, n, NU, NB)), np.empty(m),
                                 np.empty(m), np.empty(m, np.intc)]
    return [*inputs, *value, *rest], outputs


_LOADED: dict[str, CompiledBackwardPass | None] = {}


def compiled_backward_pass() -> CompiledBackwardPass | None:
    """The C pass, built on first use and cached per machine; ``None`` without a compiler."""
    if "c" not in _LOADED:
        source = resources.files("planner").joinpath("backward_pass.c").read_bytes()
        path = shared_library("swarmtrack_backward_pass_v1", source, C_FLAGS)
        library = None if path is None else ctypes.CDLL(str(path))
        if library is not None and library.swarmtrack_backward_pass_sizes() != NB * 100 + NU:
            library = None  # built for other sizes: the NumPy pass
        _LOADED["c"] = None if library is None else CompiledBackwardPass(library)
    return _LOADED["c"]
