"""``swarmtrack simulate`` on the command line: metrics as JSON, overrides, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from api.cli import main


def test_simulate_prints_metrics_and_applies_overrides(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run.npz"
    args = ["simulate", "paper", "--duration", "3", "--json", "--output", str(out)]
    assert main(args) == 0
    plain = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert plain["steps"] == 30 and plain["recording"] == str(out) and out.exists()
    # without navigation error the fixes carry none of it
    assert main([*args, "--set", "navigation.sigma_horizontal_m=0", "--set",
                 "navigation.sigma_vertical_m=0", "--set", "navigation.sigma_pitch_rad=0",
                 "--set", "navigation.sigma_yaw_rad=0"]) == 0
    exact = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert exact["nav_shared_shift_max_m"] == 0.0 < plain["nav_shared_shift_max_m"]
    assert np.load(out)["uav_est"].shape == (30, 3, 5)


def test_simulate_refuses_a_bad_override(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "paper", "--duration", "1", "--set", "formation.bogus=1"]) == 2
    assert "formation.bogus" in capsys.readouterr().err
