"""One vehicle's link cut for 5 s (both directions, at the proxy): it enters its offboard-loss
failsafe, the other two re-form and keep the target; when the link returns it rejoins and is
put back into OFFBOARD. Real time, over UDP. (Vehicle 1's telemetry is also corrupted, 5 %
of datagrams, to show rejections in its ``health()``.)"""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest

from gcs.station import GroundStation
from swarmtrack.impair import CLEAN, CUT, Impairment, ImpairmentProxy
from tests.support.faults import (
    launch_proxied_sim,
    proxied_base_port,
    run_impaired,
    statustexts,
)
from tests.support.station import events

pytestmark = pytest.mark.integration

CUT_AT_S, CUT_FOR_S, END_S = 12.0, 5.0, 30.0


@pytest.mark.slow
def test_cut_link_failsafe_reform_rejoin(tmp_path: Path) -> None:
    times: dict[str, float] = {}

    async def cut(station: GroundStation, proxy: ImpairmentProxy) -> None:
        proxy["v0"].set(forward=Impairment(corrupt=0.05))  # rejections in health() (below)
        while (station.fusion.now_s or 0.0) < CUT_AT_S:
            await asyncio.sleep(0.01)
        proxy["v2"].set_both(CUT)
        times["cut"] = station.fusion.now_s or 0.0
        await asyncio.sleep(CUT_FOR_S)  # wall = sim: the emulators run at speed 1
        proxy["v2"].set_both(CLEAN)
        times["restore"] = station.fusion.now_s or 0.0

    base = proxied_base_port()
    with launch_proxied_sim(base) as sim:
        station, summary, proxy = run_impaired(base, CLEAN, END_S, tmp_path, side=cut)
        texts = statustexts(sim)
    assert summary["end_reason"] == "duration"
    assert times["restore"] - times["cut"] == pytest.approx(CUT_FOR_S, abs=0.5)
    assert proxy["v2"].stats["forward"].dropped_cut > 100
    assert proxy["v2"].stats["back"].dropped_cut > 30
    # the vehicle (system 3) failed safe while cut, nobody else did
    failsafe = [e for e in texts if "Failsafe" in e["text"]]
    assert failsafe and {e["system_id"] for e in failsafe} == {3}, texts
    assert times["cut"] < failsafe[0]["t_s"] < times["cut"] + 2.0
    # the others re-formed without it, 3 s (the silence timeout) after its last data
    left = [e for e in events(station, "vehicle_left_formation") if e["system_id"] == 3]
    assert len(left) == 1 and left[0]["members"] == [1, 2]
    assert times["cut"] + 2.5 < left[0]["t_s"] < times["cut"] + 3.6
    a = station.arrays()
    t = a["t_s"]
    two = (t > left[0]["t_s"] + 0.05) & (t < times["restore"])
    assert two.sum() >= 10 and np.all(np.isnan(a["uav_est"][two, 2, 0]))
    assert np.all(np.isfinite(a["uav_est"][two, :2, 0]))
    err = np.hypot(*(a["target_est"][two, :2] - a["target_true"][two, :2]).T)
    assert np.all(err <= 6.0), float(np.max(err))
    assert not events(station, "target_lost")
    # it rejoined after the link returned and was switched back to OFFBOARD
    joined = [e for e in events(station, "vehicle_joined_formation")
              if e["system_id"] == 3 and e["t_s"] > left[0]["t_s"]]
    assert joined and joined[0]["members"] == [1, 2, 3]
    assert times["restore"] <= joined[0]["t_s"] < times["restore"] + 1.0
    offboard = [e for e in events(station, "command_accepted") if e["system_id"] == 3
                and e["action"] == "offboard" and e["t_s"] >= joined[0]["t_s"]]
    assert offboard, "the vehicle was not put back into OFFBOARD after the cut"
    # corrupted datagrams from vehicle 1's own address are counted in its link figures
    health = station.uav(0).health()  # type: ignore[union-attr]
    assert health.rejected_frames >= 0.5 * proxy["v0"].stats["forward"].corrupted > 0, health
    after = t > offboard[0]["t_s"] + 1.0
    assert after.sum() > 50 and np.all(np.isfinite(a["uav_est"][after, 2, 0]))
