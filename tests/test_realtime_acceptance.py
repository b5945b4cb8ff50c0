"""The whole paper scenario in real time (speed 1, 500 s) against lockstep of the same seed,
both through ``swarmtrack run`` (issue 15): real time is the product, so its figures must
be lockstep's. Aims (idle machine): estimation RMS within 10 % of lockstep's, maximum ≤ 4 m;
asserted here with the room a shared CI machine needs (RMS within 25 %, maximum ≤ 5 m), the
paper's targets (tracking ≤ 3 m RMS) as they are.

Measured (2 shared cores, 2026-12-18, commit 265b8f8): see docs/measurements.md#realtime."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def _run(tmp_path: Path, name: str, lockstep: bool) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "swarmtrack", "run", "paper", "--no-api", "--json",
           "--mission-dir", str(tmp_path / name)] + (["--lockstep"] if lockstep else [])
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=1200, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    out: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    return out


def test_the_paper_scenario_in_real_time_is_as_good_as_in_lockstep(tmp_path: Path) -> None:
    locked = _run(tmp_path, "lockstep", lockstep=True)
    live = _run(tmp_path, "realtime", lockstep=False)
    keys = ("outcome", "estimation_error_rms_m", "estimation_error_max_m",
            "tracking_error_rms_m", "tracking_error_max_m", "hfov_visible_fraction",
            "acquisition_s", "assembly_s")
    print("lockstep:", {k: locked.get(k) for k in keys})
    print("realtime:", {k: live.get(k) for k in keys})
    assert live["outcome"] == locked["outcome"] == "completed"
    assert live["estimation_error_rms_m"] <= 1.25 * locked["estimation_error_rms_m"]
    assert live["estimation_error_max_m"] <= 5.0
    assert live["tracking_error_rms_m"] <= 3.0
    assert live["hfov_visible_fraction"] >= 0.95
