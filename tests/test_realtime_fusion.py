"""Real time on misaligned streams (issue 15), over UDP on 127.0.0.1: ODOMETRY at 30 Hz, the
radar at 10 Hz 40 ms off the reports' grid and 20–40 ms late, the three vehicles' clocks
booted 0, 3.7 and 12.25 s before the world. Every sample is fused at its own time on the
delayed horizon with the UAV-motion filter; the station maps each clock exactly and tracks as
on aligned streams.

Measured (2 shared cores, 40 s): estimation 1.54 / 3.85 m RMS / max, tracking 2.13 m RMS,
1136 of 1142 returns used, none stale. Before the fusion horizon the station fused each
return at the next step with a belief extrapolated to it and ran the errors-alone filter;
the emulators had neither the rates nor the clocks."""

from __future__ import annotations

from pathlib import Path

import pytest

from planner.config import scenario_to_toml
from swarmtrack.launch import free_base_port, launch_sim
from tests.support.station import run_station, scenario

pytestmark = pytest.mark.integration

DURATION_S = 40.0
OFFSETS_S = (0.0, 3.7, 12.25)


def misaligned(tmp_path: Path) -> tuple[Path, object]:
    sc = scenario()
    nav = sc.navigation.model_copy(update={"report_rate_hz": 30.0})
    radar = sc.radar.model_copy(update={"phase_s": 0.04, "latency_s": (0.02, 0.04)})
    uavs = [u.model_copy(update={"clock_offset_s": off})
            for u, off in zip(sc.uavs, OFFSETS_S, strict=True)]
    sc = sc.model_copy(update={"navigation": nav, "radar": radar, "uavs": uavs})
    path = tmp_path / "misaligned.toml"
    path.write_text(scenario_to_toml(sc), encoding="utf-8")
    return path, sc


def test_misaligned_rates_latencies_and_clocks_track_in_real_time(tmp_path: Path) -> None:
    path, sc = misaligned(tmp_path)
    base = free_base_port(3)
    with launch_sim(str(path), base, ["--duration", "0"]):
        station, summary = run_station(base, DURATION_S, tmp_path / "mission", sc=sc)
    print("misaligned real time:", {k: summary.get(k) for k in (
        "estimation_error_rms_m", "estimation_error_max_m", "tracking_error_rms_m",
        "radar_received", "radar_used", "radar_late_used", "radar_stale_dropped",
        "control_steps", "outcome")})
    assert summary["mode"] == "realtime" and summary["outcome"] == "completed"
    # every clock on the world's: the steps span the mission, none skipped wholesale
    assert summary["control_steps"] >= 0.9 * DURATION_S / sc.scenario.dt_s
    for index, offset in enumerate(OFFSETS_S):  # each clock mapped by its steps, exactly
        v = station.fusion.vehicles[index]
        assert v.synced and v.offset_s == pytest.approx(-offset, abs=1e-6)
    assert station.pipeline.ukf is not None and station.pipeline.ukf._motion
    # the returns fused at their own times, nearly all of them
    assert summary["radar_used"] >= 0.95 * summary["radar_received"] - 30
    assert summary["radar_stale_dropped"] <= 0.02 * summary["radar_received"] + 5
    assert station.fusion.counters.odometry_late <= 10
    # the reports are 30 Hz, three for each radar return
    assert len(station.fusion.vehicles[0].poses) > 25 * station.fusion.config.pose_history_s
    assert summary["estimation_error_rms_m"] <= 2.5, summary["estimation_error_rms_m"]
    assert summary["tracking_error_rms_m"] <= 3.0, summary["tracking_error_rms_m"]
