"""Calling CasADi functions from NumPy without the per-call conversion cost.

A plain ``casadi.Function`` call converts every argument and result between NumPy and ``DM``
(about 30 µs per call); the hot loops of CILQG make dozens of calls per solve. CasADi's
buffer interface evaluates into preallocated memory instead (under 1 µs). CasADi stores
matrices column-major, so a ``(rows, cols)`` argument lives here as a C-ordered
``(cols, rows)`` array; :class:`BufferedFunction` hides that: arguments and results are given
and returned in CasADi's ``(rows, cols)`` shape. Results are views into the buffers and are
overwritten by the next call — copy what must be kept. Not thread-safe (one buffer set).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from planner.angles import FloatArray


class BufferedFunction:
    """A ``casadi.Function`` evaluated through its buffer interface; see the module docstring."""

    def __init__(self, fn: ca.Function) -> None:
        # the buffer holds nonzeros only: wrap so that every argument and result is dense
        args = [ca.MX.sym(f"a{i}", fn.size1_in(i), fn.size2_in(i)) for i in range(fn.n_in())]
        outs = fn.call(args)
        fn = ca.Function(f"dense_{fn.name()}", args, [ca.densify(o) for o in outs])
        self.fn = fn
        self._buf, self._eval = fn.buffer()
        self._args = [np.zeros((fn.size2_in(i), fn.size1_in(i))) for i in range(fn.n_in())]
        self._res = [np.zeros((fn.size2_out(i), fn.size1_out(i))) for i in range(fn.n_out())]
        for i, a in enumerate(self._args):
            self._buf.set_arg(i, a.data)
        for i, r in enumerate(self._res):
            self._buf.set_res(i, r.data)

    def __call__(self, *args: Any) -> list[FloatArray]:
        for buf, a in zip(self._args, args, strict=True):
            arr = np.asarray(a, dtype=float)
            if arr.ndim < 2:
                buf.reshape(-1)[:] = arr.reshape(-1)
            else:
                buf[...] = arr.T
        self._eval()
        return [r.T for r in self._res]
