"""The mission directory: what a flown mission leaves for ``swarmtrack report``.

Written by ``swarmtrack simulate --mission-dir``, ``swarmtrack run`` and the API at the end
of a mission; read by :mod:`swarmtrack.report`::

    timeseries.npz   arrays of gcs.records.recording.Recording.arrays(), T steps, I UAVs:
                     t_s [T], target_true [T,5] (x, y, θ, V, ω ENU), target_est [T,5] (NaN
                     before the track starts), target_cov [T,5,5], uav_true [T,I,5]
                     (x, y, z, pitch, yaw), uav_est [T,I,5], reference [T,I,5], inputs [T,I,3],
                     visible [T,I] (0/1), solve_ms [T,I], formation [T,4] (α, R, δ, feasible)
    metrics.json     the metrics dict (gcs.metrics.compute_metrics plus run facts)
    scenario.toml    the scenario the mission flew (planner.config.load_scenario reads it)
"""

from __future__ import annotations

import json
import math
import shutil
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from planner.config import (
    Scenario,
    ScenarioError,
    load_scenario,
    resolve_scenario_path,
    scenario_to_toml,
    with_overrides,
)

if TYPE_CHECKING:
    from gcs.records.recording import Recording

TIMESERIES = "timeseries.npz"
METRICS = "metrics.json"
SCENARIO = "scenario.toml"

# name -> (trailing dimensions after T; "I" is the UAV count)
ARRAYS: dict[str, tuple[int | str, ...]] = {
    "t_s": (),
    "target_true": (5,),
    "target_est": (5,),
    "target_cov": (5, 5),
    "uav_true": ("I", 5),
    "uav_est": ("I", 5),
    "reference": ("I", 5),
    "inputs": ("I", 3),
    "visible": ("I",),
    "solve_ms": ("I",),
    "formation": (4,),
}
# checked when present: missions recorded before the phases (gcs.phases) have none
OPTIONAL_ARRAYS: dict[str, tuple[int | str, ...]] = {"phase": ()}

class MissionError(ValueError):
    """A mission directory that cannot be read; the message names the file and the reason."""


@dataclass(frozen=True)
class Mission:
    """A loaded mission directory: ``arrays`` have the shapes of :data:`ARRAYS`."""

    directory: Path
    scenario: Scenario
    metrics: dict[str, Any]
    arrays: dict[str, np.ndarray]

    @property
    def steps(self) -> int:
        return int(self.arrays["t_s"].shape[0])

    @property
    def uav_count(self) -> int:
        return int(self.arrays["uav_true"].shape[1])


# --------------------------------------------------------------------------- writing and reading
def _json_safe(value: Any) -> Any:
    """``value`` with non-finite floats as ``None`` and NumPy scalars as Python ones."""
    if isinstance(value, Mapping):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_mission_dir(directory: str | Path, scenario_path: str | Path,
                      metrics: Mapping[str, Any],
                      recording: Recording | Mapping[str, np.ndarray],
                      overrides: Sequence[str] = ()) -> Path:
    """Write a mission directory that :func:`write_report` (and ``swarmtrack report``) reads.

    Parameters
    ----------
    directory
        Created if missing; the three files in it are replaced.
    scenario_path
        The scenario file flown, or a shipped scenario's name (``"paper"``); it is validated
        and copied byte for byte to ``scenario.toml``.
    overrides
        ``section.field=value`` changes the run was flown with
        (:func:`planner.config.with_overrides`): ``scenario.toml`` is then the changed
        scenario written out in full, under a comment naming the file and the changes.
    metrics
        The metrics dict (``swarmtrack.offline.simulate``'s first result); written as strict JSON,
        non-finite floats as ``null``.
    recording
        A :class:`gcs.records.recording.Recording` or the mapping of its :meth:`arrays`; every name
        of
        :data:`ARRAYS` must be present with the shapes documented there.

    Returns the directory. Raises :class:`MissionError` on a bad scenario or recording.
    """
    out = Path(directory)
    try:
        source = resolve_scenario_path(scenario_path)
        scenario = load_scenario(source)
        if overrides:
            scenario = with_overrides(scenario, list(overrides))
    except ScenarioError as err:
        raise MissionError(str(err)) from err
    raw: Mapping[str, Any] = recording if isinstance(recording, Mapping) else recording.arrays()
    arrays = {k: np.asarray(v, dtype=float) for k, v in raw.items()}
    _check_arrays(arrays, scenario, f"recording for {out}")
    out.mkdir(parents=True, exist_ok=True)
    if overrides:
        header = f"# {source.name} with " + " ".join(f"--set {o}" for o in overrides) + "\n"
        (out / SCENARIO).write_text(header + scenario_to_toml(scenario), encoding="utf-8")
    else:
        shutil.copyfile(source, out / SCENARIO)
    np.savez_compressed(out / TIMESERIES, **arrays)  # type: ignore[arg-type]
    text = json.dumps(_json_safe(dict(metrics)), indent=2, allow_nan=False)
    (out / METRICS).write_text(text + "\n", encoding="utf-8")
    return out


def _check_arrays(arrays: Mapping[str, np.ndarray], scenario: Scenario, where: str) -> None:
    missing = sorted(set(ARRAYS) - set(arrays))
    if missing:
        raise MissionError(f"{where}: missing arrays {', '.join(missing)}")
    steps = arrays["t_s"].shape[0] if arrays["t_s"].ndim == 1 else -1
    if steps < 1:
        raise MissionError(f"{where}: t_s must be a non-empty 1-D array, got shape "
                           f"{arrays['t_s'].shape}")
    count = len(scenario.uavs)
    for name, trailing in [*ARRAYS.items(), *((n, d) for n, d in OPTIONAL_ARRAYS.items()
                                              if n in arrays and arrays[n].size)]:
        want = (steps, *(count if d == "I" else d for d in trailing))
        if arrays[name].shape != want:
            raise MissionError(f"{where}: {name} has shape {arrays[name].shape}, expected "
                               f"{want} ({steps} steps, {count} UAVs in the scenario)")


def load_mission(directory: str | Path) -> Mission:
    """Read and check a mission directory; raises :class:`MissionError` naming what is wrong."""
    d = Path(directory)
    if not d.is_dir():
        raise MissionError(f"{d}: not a mission directory (no such directory)")
    missing = [n for n in (TIMESERIES, METRICS, SCENARIO) if not (d / n).is_file()]
    if missing:
        raise MissionError(f"{d}: not a mission directory (missing {', '.join(missing)})")
    try:
        scenario = load_scenario(d / SCENARIO)
    except ScenarioError as err:
        raise MissionError(str(err)) from err
    try:
        metrics = json.loads((d / METRICS).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise MissionError(f"{d / METRICS}: not valid JSON: {err}") from err
    if not isinstance(metrics, dict):
        raise MissionError(f"{d / METRICS}: expected a JSON object, got {type(metrics).__name__}")
    try:
        with np.load(d / TIMESERIES, allow_pickle=False) as npz:
            arrays = {k: np.asarray(npz[k], dtype=float) for k in npz.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise MissionError(f"{d / TIMESERIES}: not a readable .npz file: {err}") from err
    _check_arrays(arrays, scenario, str(d / TIMESERIES))
    return Mission(d, scenario, metrics, arrays)


# --------------------------------------------------------------------------- derived series
