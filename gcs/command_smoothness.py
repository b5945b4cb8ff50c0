"""How smooth the commands are: the figures of a run's inputs, folded step by step.

From the commands ``u [T, I, 3]`` (speed, pitch rate, yaw rate; NaN where a UAV had none),
in order, at steps ``dt_s`` apart:

- ``yaw_rate_command_rms_radps``: RMS of the yaw-rate command;
- ``yaw_rate_command_step_rms_radps``, ``speed_command_step_rms_mps``: RMS of the change
  ``u_k − u_{k−1}`` from one step to the next, over the pairs of steps that both have one;
- ``yaw_rate_reversals_per_s``: per UAV and second of commands, how often the yaw-rate
  command goes from beyond ``+REVERSAL_BAND_RADPS`` to beyond ``−REVERSAL_BAND_RADPS`` or
  back (noise inside the band, in straight flight, is no reversal).

:class:`CommandSmoothness` keeps the sums, the last row and each UAV's last side, so that any
cut of the steps into folds gives the figures of the whole
(:func:`gcs.metrics.compute_metrics` folds once, :class:`gcs.running_metrics.RunningMetrics`
at every read; ``tests/test_running_metrics.py``).
"""

from __future__ import annotations

import math

import numpy as np

REVERSAL_BAND_RADPS = 0.02

NAMES = ("yaw_rate_command_rms_radps", "yaw_rate_command_step_rms_radps",
         "speed_command_step_rms_mps", "yaw_rate_reversals_per_s")


class CommandSmoothness:
    """The figures of the module docstring over the rows folded so far."""

    def __init__(self) -> None:
        self.rows = 0
        self.last: np.ndarray | None = None  # [I, 3], the last row folded
        self.side: np.ndarray | None = None  # [I], each UAV's last side beyond the band (0: none)
        self.sumsq = np.zeros(3)  # yaw rate, its step, the speed's step
        self.count = np.zeros(3, np.int64)
        self.reversals = 0
        self.samples = 0  # finite yaw-rate commands

    def _add(self, k: int, x: np.ndarray) -> None:
        x = x[np.isfinite(x)]
        self.sumsq[k] += float(np.sum(x**2))
        self.count[k] += int(x.size)

    def fold(self, inputs: np.ndarray) -> CommandSmoothness:
        """Add the rows ``inputs [T, I, 3]`` (the next ones after those folded)."""
        u = np.asarray(inputs, float)
        if u.ndim != 3 or not u.shape[0] or not u.shape[1]:
            return self
        rows = u if self.last is None else np.concatenate([self.last[None], u])
        step = np.diff(rows, axis=0)  # NaN where either row lacks a command
        self._add(0, u[:, :, 2])
        self._add(1, step[:, :, 2])
        self._add(2, step[:, :, 0])
        side = np.zeros(u.shape[1]) if self.side is None else self.side
        for i in range(u.shape[1]):
            r = u[:, i, 2]
            r = r[np.isfinite(r)]
            self.samples += len(r)
            sides = np.sign(r[np.abs(r) > REVERSAL_BAND_RADPS])
            if side[i] != 0.0:
                sides = np.concatenate([[side[i]], sides])
            if len(sides):
                self.reversals += int(np.sum(sides[1:] != sides[:-1]))
                side[i] = sides[-1]
        self.side = side
        self.last = u[-1].copy()
        self.rows += u.shape[0]
        return self

    def figures(self, dt_s: float) -> dict[str, float | None]:
        """The figures, rounded as the run's metrics are (``None`` before two rows)."""
        if self.rows < 2:
            return dict.fromkeys(NAMES)

        def rms(k: int) -> float | None:
            return round(math.sqrt(self.sumsq[k] / self.count[k]), 4) if self.count[k] else None

        seconds = self.samples * dt_s
        return {"yaw_rate_command_rms_radps": rms(0), "yaw_rate_command_step_rms_radps": rms(1),
                "speed_command_step_rms_mps": rms(2),
                "yaw_rate_reversals_per_s": round(self.reversals / seconds, 3)
                if seconds > 0 else None}
