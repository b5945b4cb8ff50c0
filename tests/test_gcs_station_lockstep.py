"""End to end over UDP: the ground station flies the paper's swarm in lockstep (emulators in a
separate process), and its tlog holds every vehicle's traffic."""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest
from pymavlink import mavutil

from gcs.records import rows, truth_rows
from gcs.station import QUIET_STREAMS_HZ
from planner.config import load_scenario, resolve_scenario_path
from swarmtrack.launch import free_base_port, launch_sim
from swarmtrack.offline import simulate
from tests.support.station import events, run_station

pytestmark = pytest.mark.integration

LONG_S = 120.0


@pytest.fixture(scope="module")
def long_run(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    out = tmp_path_factory.mktemp("lockstep")
    base = free_base_port(3)
    with launch_sim("paper", base, ["--lockstep", "--lockstep-timeout", "30",
                                    "--duration", str(LONG_S + 10)]):
        station, summary = run_station(base, LONG_S, out)
    return station, summary, out


@pytest.mark.slow
def test_lockstep_run_flies_the_mission(long_run) -> None:  # type: ignore[no-untyped-def]
    station, summary, out = long_run
    assert summary["mode"] == "lockstep"
    assert summary["end_reason"] == "duration"
    assert summary["control_steps"] >= LONG_S / 0.1 - 2
    assert summary["radar_stale_dropped"] == 0 and summary["radar_gated"] == 0
    accepted = {(e["system_id"], e["action"]) for e in events(station, "command_accepted")}
    assert {(s, "offboard") for s in (1, 2, 3)} <= accepted
    assert {(s, "loiter") for s in (1, 2, 3)} <= accepted  # hold at the end
    assert not events(station, "command_refused") and not events(station, "vehicle_left_formation")
    slowed = {(e["system_id"], e["message"]) for e in events(station, "stream_rate_set")}
    assert slowed == {(s, m) for s in (1, 2, 3) for m in QUIET_STREAMS_HZ}
    a = station.arrays()
    # the first control step (always step 0) may come before the simulator's first truth
    # message (step 0's truth may be sent before the station's sockets open and the world
    # does not repeat truth); every later step has truth
    assert np.all(np.isfinite(a["target_true"][1:])) and np.all(np.isfinite(a["uav_true"][1:]))
    db = out / "mission.sqlite"
    mid = summary["mission_id"]
    assert len(rows(db, "estimates", mid)) > 3 * LONG_S / 0.1
    assert len(rows(db, "commands", mid)) >= 3 * (LONG_S / 0.1 - 2)
    assert rows(db, "link_figures", mid) and rows(db, "formation", mid)
    assert len(truth_rows(db, "truth_target", mid)) >= LONG_S / 0.1
    assert [r["state"] for r in rows(db, "mission_states", mid)] == ["running", "done"]
    # issue 18: the radar returns are in the store, so that another filter can replay them
    radar = rows(db, "radar_returns", mid)
    assert len(radar) >= summary["radar_used"] > 0
    assert {r["vehicle_id"] for r in radar} == {1, 2, 3}
    assert all(0.0 < r["range_m"] < 2000.0 and r["range_var_m2"] > 0 for r in radar)
    used = [r for r in radar if r["status"] in ("used", "used_late")]
    assert len(used) == summary["radar_used"]  # every return has the station's verdict


@pytest.mark.slow
def test_a_mission_replays_through_filterpy(long_run) -> None:  # type: ignore[no-untyped-def]
    """Issue 18: the store's radar returns and UAV estimates are enough to fly the mission's
    estimation again with another filter: FilterPy's UKF (the paper's target model, the
    returns as measured, the UAVs at their recorded beliefs) tracks the truth."""
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    from gcs.records import radar_returns
    from planner.angles import wrap_angle
    from planner.models import radar_measurement, target_process_noise, target_step
    from tests.oracles.filterpy_target import target_mean, target_residual

    _, summary, out = long_run
    db, mid = out / "mission.sqlite", summary["mission_id"]
    sc = load_scenario(resolve_scenario_path("paper"))
    used = radar_returns(db, mid).where("used", "used_late")
    beliefs = {(round(r["t_s"], 3), int(r["subject"][3:])): np.array(json.loads(r["mean_json"]))
               for r in rows(db, "estimates", mid) if r["subject"].startswith("uav")}
    target = [r for r in rows(db, "estimates", mid) if r["subject"] == "target"]
    truth = {round(r["t_s"], 3): np.array(json.loads(r["state_json"]))[:2]
             for r in truth_rows(db, "truth_target", mid)}
    t0 = target[0]["t_s"]
    tr = sc.tracker
    pts = MerweScaledSigmaPoints(5, alpha=tr.ukf_alpha, beta=tr.ukf_beta, kappa=tr.ukf_kappa)

    def z_res(a, b):  # type: ignore[no-untyped-def]
        d = a - b  # [range, azimuth, elevation] per return, stacked
        d[np.arange(len(d)) % 3 != 0] = wrap_angle(d[np.arange(len(d)) % 3 != 0])
        return d

    ukf = UnscentedKalmanFilter(5, 3, sc.scenario.dt_s, lambda x: x, target_step, pts,
                                x_mean_fn=target_mean, residual_x=target_residual, residual_z=z_res)
    ukf.x = np.array(json.loads(target[0]["mean_json"]), float)
    ukf.P = np.array(json.loads(target[0]["covariance_json"]), float)
    # a standard filter knows no navigation states: the UAVs' navigation errors (the
    # scenario's σ) are folded into the measurement noise, along and across the line of sight
    nav = sc.navigation
    extra = np.array([nav.sigma_horizontal_m**2 + nav.sigma_vertical_m**2,
                      nav.sigma_pitch_rad**2 + nav.sigma_yaw_rad**2,
                      nav.sigma_pitch_rad**2 + nav.sigma_yaw_rad**2])
    errors, station_errors, t = [], [], t0
    station = {round(r["t_s"], 3): np.array(json.loads(r["mean_json"]))[:2] for r in target}
    steps = sorted({round(x, 3) for x in used.t_s if x > t0})
    for ts in steps:
        ukf.Q = target_process_noise(ukf.x, ts - t, tr.accel_std_mps2, tr.turn_accel_std_radps2)
        ukf.predict(dt=ts - t)
        t = ts
        # the step's returns in one update (FilterPy's sigma points are those of predict)
        ks = [k for k in np.flatnonzero(np.isclose(used.t_s, ts, atol=1e-6))
              if (ts, int(used.vehicle_id[k])) in beliefs]
        if ks:
            uavs = np.stack([beliefs[(ts, int(used.vehicle_id[k]))] for k in ks])
            var = used.variances[ks] + extra
            var[:, 1:] += (nav.sigma_horizontal_m / used.z[ks, :1]) ** 2
            ukf.update(used.z[ks].ravel(), R=np.diag(var.ravel()),
                       hx=lambda x, s=uavs: radar_measurement(s, x[:2]).ravel())
        if ts in truth and ts in station and ts > t0 + 10.0:
            errors.append(float(np.hypot(*(ukf.x[:2] - truth[ts]))))
            station_errors.append(float(np.hypot(*(station[ts] - truth[ts]))))
    rms = float(np.sqrt(np.mean(np.square(errors))))
    ours = float(np.sqrt(np.mean(np.square(station_errors))))
    print(f"replay through FilterPy: {rms:.3f} m RMS; the station's filter: {ours:.3f} m")
    # measured (120 s, 2026-12-18): FilterPy 2.29 m, the station's filter 1.27 m
    assert len(errors) > 500 and rms < 3.5 and ours < rms, (len(errors), rms, ours)


@pytest.mark.slow
def test_lockstep_accuracy_targets(long_run) -> None:  # type: ignore[no-untyped-def]
    _, summary, _ = long_run
    assert summary["estimation_error_rms_m"] <= 2.0
    assert summary["tracking_error_rms_m"] <= 1.5
    assert summary["hfov_visible_fraction"] >= 0.95


@pytest.mark.slow
def test_lockstep_estimation_maximum(long_run) -> None:  # type: ignore[no-untyped-def]
    _, summary, _ = long_run
    assert summary["estimation_error_max_m"] <= 4.0


@pytest.mark.slow
def test_lockstep_metrics_match_the_offline_loop(long_run) -> None:  # type: ignore[no-untyped-def]
    """Same scenario, seed and pipeline, and the same target motion and navigation errors
    (both draw them from vehicle_sim.truth.rng_for's streams); the emulators put 50 Hz physics and
    an autopilot between setpoint and airframe, so the runs agree closely, not step for step
    (measured: 0.02 m, 0.02 m and 0.010 apart)."""
    _, summary, _ = long_run
    offline, _ = simulate(load_scenario(resolve_scenario_path("paper")), duration_s=LONG_S)
    for key, tol in (("estimation_error_rms_m", 0.25), ("tracking_error_rms_m", 0.25),
                     ("hfov_visible_fraction", 0.03)):
        assert abs(summary[key] - offline[key]) <= tol, (key, summary[key], offline[key])
    assert summary["comm_radius_violation_s"] <= offline["comm_radius_violation_s"] + 1.0


@pytest.mark.slow
def test_tlog_holds_every_vehicle(long_run) -> None:  # type: ignore[no-untyped-def]
    _, _, out = long_run
    log = mavutil.mavlink_connection(str(out / "mission.tlog"), dialect="common",
                                     robust_parsing=True)
    # pymavlink looks dialects up by name; point it at the project's generated module
    from swarmlink import swarmtrack

    log.mav = swarmtrack.MAVLink(log, srcSystem=255, srcComponent=0)
    log.mav.robust_parsing = True
    seen: Counter[tuple[int, str]] = Counter()
    while (m := log.recv_match()) is not None:
        if m.get_type() != "BAD_DATA":
            seen[(m.get_srcSystem(), m.get_type())] += 1
    for sysid in (1, 2, 3):
        assert seen[(sysid, "HEARTBEAT")] > 0
        assert seen[(sysid, "ODOMETRY")] > 100
        assert seen[(sysid, "SWARMTRACK_RADAR")] > 100
        assert seen[(sysid, "COMMAND_ACK")] >= 2
        # asked down to 1 Hz at the start (10 Hz is the emulators' default)
        assert 0 < seen[(sysid, "ATTITUDE")] <= 1.2 * LONG_S
    assert seen[(255, "SET_POSITION_TARGET_LOCAL_NED")] > 3 * 1000
    assert seen[(255, "SWARMTRACK_SIM_STEP_ACK")] > 3 * 1000
    assert seen[(250, "SWARMTRACK_TARGET_TRUTH")] > 1000
