"""Every link through the impairment proxy with 20 % loss and 50 ± 50 ms delay each way
(real time; lockstep is meaningless when its acknowledgements can be lost), signed as
``swarmtrack run`` signs: the station keeps the formation and the target, estimation error
RMS ≤ 2.5 m over the track phase, and the link figures show the loss.

Measured (2 shared cores, 2026-12-22, commit of this docstring): 1.33 and 1.43 m signed,
1.22, 1.40 and 1.29 m unsigned (issue 15's aim: 1.5 m); NIS 1.08–1.10 per degree of
freedom. Two causes were found on the way there:

- Signed, the jitter's reordering cost more than the loss: the spec's strict timestamp rule
  refused every frame overtaken by a later one (about 900 per vehicle in 60 s), and the swarm
  never tracked the target (83 returns received, 16 used; commit 3baa16f). The station now
  takes reordered frames within a replay window (``SigningConfig.replay_window_s``,
  :mod:`swarmlink.signing`); a few frames per vehicle still arrive past it (the proxy shares
  the station's event loop, and holds them while it is busy). Most of those came at the
  start, while the station built its functions on the loop after the discovery: 0, 11, 14
  refused in three runs, 39 and 49 in two with move suppression on; it builds them before
  any link opens since (docs/station.md#start): 4 in two runs.
- The filter took each report's speed as the speed flown over the interval before it. In
  real time a setpoint takes effect inside the interval, and the station's speed commands
  change by 3.6 m/s a step (RMS) under this impairment: the believed-position fixes were
  0.1 m off at 0.011 m of modelled noise (NIS 1.65), and RMS was 1.7–3.3 m over runs.
  ``TargetUKF.predict(speeds_at_ends=True)``, the real-time station's reading, fixed it.

The bound was 2 m until a CI run measured 2.03 m (2026-12-24, commit 0de7574). Sixteen runs
of that commit the same day on an idle 2-core machine: 1.32–1.86 m, median 1.55, mean 1.58,
σ 0.16; five of c3d5d83 (the commit of the figures above): 1.17–1.68 m, mean 1.43 (σ 0.20, no
significant difference). Most of the figure is the UAVs' navigation errors over these 60 s,
not the link: the same seed over a clean link in real time gave 1.48 m, offline (``swarmtrack
simulate paper --duration 60 --seed 7``) 1.51 m, and offline seeds 1 and 2 1.55 and 1.00 m.
The real-time timing draws a different realisation each run; 2.5 m is the mean plus 5 σ. The
failures this test found gave ``nan`` (never tracked) and 1.7–3.3 m.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from swarmtrack.impair import Impairment
from tests.support.faults import launch_proxied_sim, proxied_base_port, run_impaired
from tests.support.links import KEY
from tests.support.station import events

pytestmark = pytest.mark.integration

DURATION_S = 60.0
LOSSY = Impairment(loss=0.2, delay_s=0.05, jitter_s=0.05)


@pytest.mark.slow
def test_tracking_through_loss_and_jitter(tmp_path: Path) -> None:
    base = proxied_base_port()
    key_file = tmp_path / "mavlink.key"
    key_file.write_text(KEY.hex())
    with launch_proxied_sim(base, ["--signing-key", str(key_file)]):
        station, summary, proxy = run_impaired(base, LOSSY, DURATION_S, tmp_path / "mission",
                                               signing_key=KEY)
    print("loss/jitter run:", {k: summary[k] for k in (
        "estimation_error_rms_m", "estimation_error_max_m", "tracking_error_rms_m",
        "hfov_visible_fraction", "radar_used", "radar_late_used", "control_steps")})
    assert summary["end_reason"] == "duration"
    assert summary["mode"] == "realtime"
    # the proxy did what it was asked: about a fifth of every link's datagrams dropped
    for link in proxy.links.values():
        for direction in ("forward", "back"):
            st = link.stats[direction]
            assert st.received > 200
            assert 0.15 < st.dropped_loss / st.received < 0.25, (link.name, direction, st)
    # ...and the station's link figures see it (sequence gaps of the vehicles' packets).
    # Reordering by the jitter makes gaps too (4, 6, 5, 7 counts 2 lost), so the figure
    # over-counts: it is a lower bound here, not an estimate.
    for i in range(3):
        uav = station.uav(i)
        assert uav is not None
        health = uav.health()
        assert health.loss_fraction > 0.15, health
        reasons = dict(health.rejected_by_reason)
        # signed throughout; reordered frames taken, not refused as replays
        assert health.rejected_frames == reasons["replay"] and health.conflicts == 0, health
        assert reasons["replay"] < 0.03 * health.packets_received, health
    # tracking continued: nobody left the formation, the target was never lost
    assert not events(station, "vehicle_left_formation")
    assert not events(station, "target_lost")
    a = station.arrays()
    late = a["t_s"] > a["t_s"][0] + 5.0
    assert np.all(np.isfinite(a["target_est"][late, 0]))
    assert np.all(np.isfinite(a["uav_est"][late, :, 0]))
    assert summary["estimation_error_rms_m"] <= 2.5, summary["estimation_error_rms_m"]
