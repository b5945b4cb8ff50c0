"""Two cases of the fault matrix (``swarmtrack bench faults``, ``docs/reliability.md``) in
real time, as the bench runs them: separate emulator processes, a proxy process whose ports
are all fixed, and the station recording into its mission store, with signing on.

- The proxy killed with SIGKILL for 8 s and restarted on the same ports: the station sees the
  same addresses (no re-binding), the swarm leaves and rejoins, the mission completes.
- The station killed with SIGKILL for 8 s and restarted on its mission directory: every row
  from before the kill is kept, and the track (older than ``lost_after_s`` by then) is
  resumed, predicted across the gap, and tracked again — before, it was dropped and the
  mission ended ``target_not_acquired``.
"""

from __future__ import annotations

import pytest

from gcs.outcome import EXIT_BELOW_MIN_TRACKED
from swarmtrack.bench_faults import run_case

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_proxy_restart_on_the_same_ports() -> None:
    r = run_case("proxy_restart", duration_s=44.0, fault_s=16.0, recover_s=24.0)
    assert "error" not in r, r
    ev = r["events"]
    assert "vehicle_rebound" not in ev, ev  # the same addresses throughout
    # each vehicle left and came back (a starved machine may see one leave twice)
    left = ev.get("vehicle_left_formation", 0)
    assert left >= 3 and ev.get("vehicle_joined_formation", 0) >= 3 + left, ev
    # the fraction tracked after the swarm loitered through the outage is the machine's luck
    assert r["outcome"] in ("completed", "completed_with_losses"), r
    assert r["exit_code"] in (0, EXIT_BELOW_MIN_TRACKED), r
    assert r["estimation_before"]["steps"] > 20 and r["estimation_before"]["rms_m"] < 5.0, r


def test_station_kill_resumes_and_reacquires() -> None:
    r = run_case("station_kill", duration_s=44.0, fault_s=16.0, recover_s=24.0)
    assert "error" not in r, r
    assert r["rows_before_kill_kept"] is True, r
    ev = r["events"]
    assert ev.get("mission_resumed") == 1 and ev.get("track_restored") == 1, ev
    # tracked again (reacquired, or never lost when a fix came with the first step)
    assert r["outcome"] in ("completed", "completed_with_losses") and r["exit_code"] == 0, r
    assert r["estimation_after"]["steps"] > 50, r
    assert r["estimation_after"]["rms_m"] < 6.0, r
