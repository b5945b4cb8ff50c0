"""``swarmtrack run`` end to end (``python -m swarmtrack.run``): emulators, station and API as child
processes, 10 s lockstep, report written, metrics as one JSON line, no process left behind;
and Ctrl-C (SIGINT) in the middle of a long mission stops everything and still reports."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parent.parent


def _processes_mentioning(text: str) -> list[str]:
    out = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            cmd = (Path("/proc") / pid / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if text in cmd:
            out.append(f"{pid}: {cmd}")
    return out


def test_run_flies_reports_and_leaves_nothing(tmp_path: Path) -> None:
    mission = tmp_path / "m"
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "swarmtrack.run", "paper", "--lockstep", "--duration", "10",
         "--mission-dir", str(mission), "--api-port", "0", "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=180)
    wall = time.monotonic() - t0
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads(proc.stdout.strip().splitlines()[-1])
    assert metrics["end_reason"] == "duration" and metrics["mode"] == "lockstep"
    assert metrics["control_steps"] >= 95
    assert metrics["estimation_error_rms_m"] is not None
    for name in ("timeseries.npz", "metrics.json", "scenario.toml", "report.html",
                 "mission.sqlite", "gcs.log", "sim.log", "api_token"):
        assert (mission / name).is_file(), name
    assert (mission / "api_token").stat().st_mode & 0o077 == 0  # the owner's only
    assert metrics["outcome"] == "completed"
    assert list((mission / "figures").glob("*.png"))
    assert "dashboard http://127.0.0.1:" in proc.stderr
    assert not _processes_mentioning(str(mission))
    assert wall < 120


def test_run_without_the_api_still_reports(tmp_path: Path) -> None:
    mission = tmp_path / "m"
    proc = subprocess.run(
        [sys.executable, "-m", "swarmtrack.run", "paper", "--lockstep", "--duration", "5",
         "--mission-dir", str(mission), "--no-api", "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads(proc.stdout.strip().splitlines()[-1])
    assert metrics["end_reason"] == "duration" and metrics["control_steps"] >= 45
    for name in ("timeseries.npz", "metrics.json", "scenario.toml", "report.html"):
        assert (mission / name).is_file(), name
    assert "dashboard" not in proc.stderr
    assert not _processes_mentioning(str(mission))


def test_run_ctrl_c_stops_everything(tmp_path: Path) -> None:
    mission = tmp_path / "m"
    proc = subprocess.Popen(
        [sys.executable, "-m", "swarmtrack.run", "paper", "--lockstep", "--duration", "300",
         "--mission-dir", str(mission), "--api-port", "0", "--json"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stderr is not None
        line = ""
        deadline = time.monotonic() + 60
        while "dashboard" not in line and time.monotonic() < deadline:
            line = proc.stderr.readline()
        assert "dashboard" in line
        time.sleep(4.0)  # a few seconds of mission
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err
    metrics = json.loads(out.strip().splitlines()[-1])
    assert metrics["end_reason"] == "aborted" and metrics["control_steps"] > 0
    assert (mission / "report.html").is_file()
    assert not _processes_mentioning(str(mission))


def test_signing_key_file_is_private_and_kept(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import stat

    from swarmtrack.run import signing_key_file

    path = signing_key_file(tmp_path)
    text = path.read_text().strip()
    assert len(text) == 64 and bytes.fromhex(text)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert signing_key_file(tmp_path).read_text().strip() == text  # kept across runs


def test_run_refuses_busy_ports_at_once_and_leaves_no_directory(tmp_path: Path) -> None:
    """Issue 18: with port 8000 taken the Quick start failed after 103 s with only "no
    report", and left a half-made mission directory."""
    import socket

    from swarmtrack.launch import free_base_port

    api = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    api.bind(("127.0.0.1", 0))
    api.listen()
    busy = api.getsockname()[1]
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    base = free_base_port(3)
    udp.bind(("127.0.0.1", base))
    try:
        for extra, message in ((["--api-port", str(busy)], f"--api-port {busy} is in use"),
                               (["--api-port", "0", "--base-port", str(base)],
                                f"--base-port {base}: ports [{base}] are in use")):
            mission = tmp_path / "m"
            t0 = time.monotonic()
            proc = subprocess.run([sys.executable, "-m", "swarmtrack", "run", "paper",
                                   "--lockstep", "--duration", "5", "--mission-dir",
                                   str(mission), *extra], cwd=ROOT, capture_output=True,
                                  text=True, timeout=60)
            assert proc.returncode == 2 and message in proc.stderr, proc.stderr
            assert time.monotonic() - t0 < 10 and not mission.exists()
    finally:
        api.close()
        udp.close()

