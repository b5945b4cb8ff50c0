"""The per-step arrays of a flown mission (``T`` steps, ``I`` UAVs).

The offline loop fills a :class:`Recording` step by step; the station's recorder keeps the
same arrays (:class:`gcs.mission.MissionRecorder`), and the mission directory stores them as
``timeseries.npz`` (:mod:`gcs.records.mission_dir`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


@dataclass
class Recording:
    """Per-step arrays of a run (``T`` steps, ``I`` UAVs)."""

    t_s: list[float] = field(default_factory=list)
    target_true: list[Any] = field(default_factory=list)  # [T, 5]
    target_est: list[Any] = field(default_factory=list)  # [T, 5] (NaN before the track)
    target_cov: list[Any] = field(default_factory=list)  # [T, 5, 5]
    uav_true: list[Any] = field(default_factory=list)  # [T, I, 5]
    uav_est: list[Any] = field(default_factory=list)  # [T, I, 5]
    reference: list[Any] = field(default_factory=list)  # [T, I, 5] (NaN before the track)
    inputs: list[Any] = field(default_factory=list)  # [T, I, 3]
    visible: list[Any] = field(default_factory=list)  # [T, I] bool
    solve_ms: list[Any] = field(default_factory=list)  # [T, I]
    formation: list[Any] = field(default_factory=list)  # [T, 4]: α, R, δ, feasible
    phase: list[Any] = field(default_factory=list)  # [T]: gcs.phases.PHASE_CODES

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v, dtype=float) for k, v in self.__dict__.items()}


def save_recording(rec: Recording, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **rec.arrays())  # type: ignore[arg-type]
