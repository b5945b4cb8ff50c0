"""``swarmtrack simulate`` on the command line: metrics as JSON, overrides, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from swarmtrack.cli import main

pytestmark = pytest.mark.unit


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


def test_a_mission_directory_keeps_the_overridden_scenario(tmp_path: Path) -> None:
    from gcs.records.mission_dir import SCENARIO
    from planner.config import load_scenario
    from swarmtrack.report import write_report

    out = tmp_path / "mission"
    assert main(["simulate", "paper", "--duration", "2", "--json", "--output",
                 str(tmp_path / "r.npz"), "--mission-dir", str(out),
                 "--set", "navigation.sigma_pitch_rad=0.001",
                 "--set", "radar.max_range_m=900"]) == 0
    text = (out / SCENARIO).read_text(encoding="utf-8")
    assert text.startswith("# paper.toml with --set navigation.sigma_pitch_rad=0.001")
    flown = load_scenario(out / SCENARIO)
    assert flown.navigation.sigma_pitch_rad == 0.001 and flown.radar.max_range_m == 900.0
    paper = load_scenario("scenarios/paper.toml")
    assert flown.model_copy(update={"navigation": paper.navigation, "radar": paper.radar}) == paper
    assert write_report(out)  # the report reads the directory, changed scenario and all


@pytest.mark.parametrize("duration", ["0", "-5", "0.05", "nan"])
def test_simulate_refuses_a_duration_shorter_than_a_step(
        duration: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 18: 0 silently ran 500 s; −5 and 0.05 crashed with an IndexError."""
    assert main(["simulate", "paper", "--duration", duration]) == 2
    assert "at least one control step" in capsys.readouterr().err


def test_simulate_writes_no_file_it_was_not_asked_for(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "paper", "--duration", "2", "--json"]) == 0
    assert list(tmp_path.iterdir()) == []
    assert "recording" not in json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_configure_takes_overrides(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["configure", "paper", "--json", "--set", "formation.mode=\"fixed\"",
                 "--set", "formation.alpha_rad=0.3"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["spread_rad"] == pytest.approx(0.3) and out["mode"] == "fixed"
    assert main(["configure", "paper", "--set", "formation.nope=1"]) == 2


@pytest.mark.parametrize("command", ["run", "sim", "gcs", "simulate", "configure"])
def test_every_command_that_takes_a_scenario_takes_set(
        command: str, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 18: ``--set`` on every command that takes a scenario (``run``, ``sim`` and ``gcs``
    had none). A bad change is refused before anything starts, naming it."""
    assert main([command, "paper", "--set", "nosuch.field=1"]) == 2
    assert "no section 'nosuch'" in capsys.readouterr().err
    assert main([command, "paper", "--set", "target.initial_speed_mps=-3"]) == 2
    assert "target.initial_speed_mps" in capsys.readouterr().err


@pytest.mark.parametrize(("command", "duration"), [
    ("gcs", "-1"), ("gcs", "0"), ("gcs", "0.05"), ("run", "-5"), ("run", "0"),
    ("sim", "-1"), ("sim", "nan"), ("simulate", "0"), ("simulate", "-5")])
def test_bad_durations_are_refused_before_anything_starts(
        command: str, duration: str, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 18: durations validated (``gcs --duration -1`` flew on; ``sim`` read −1 as
    forever). ``sim --duration 0`` keeps its documented meaning, forever."""
    assert main([command, "paper", "--duration", duration]) == 2
    assert "--duration" in capsys.readouterr().err
