"""End to end over UDP with MAVLink 2 signing: a rogue sender of unsigned setpoints and
commands changes nothing, and perturbing the simulator's truth channel changes no estimate.

Each hostile run is compared step by step with a clean signed run of the same seed. Lockstep
runs are bit-reproducible (the world repeats the step it waits on, so the station's first
control step is step 0 whichever starts first): with a perturbed truth channel the estimates
must be the same to the micrometre, and so must the truth and the estimates under a rogue's
flood of unsigned setpoints and mode commands. Both runs record the same steps: truth the world
computes after the mission's last step (while the end goal is commanded) is not recorded."""

from __future__ import annotations

import asyncio
import json
import socket
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gcs.records import rows, truth_rows
from gcs.station import GroundStation
from swarmlink import SIM_SYSTEM_ID
from swarmlink import swarmtrack as mavlink
from swarmtrack.launch import free_base_port, launch_sim
from tests.support.station import run_station
from vehicle_sim.signing import wall_timestamp

pytestmark = pytest.mark.integration

DURATION_S = 8.0
KEY_HEX = "5a" * 32


class _Out:
    def __init__(self) -> None:
        self.buf = b""

    def write(self, b: bytes) -> None:
        self.buf = bytes(b)


def _packer(sysid: int, compid: int) -> tuple[Any, _Out]:
    out = _Out()
    return mavlink.MAVLink(out, sysid, compid), out


def _run(tmp: Path, name: str, side: Any = None) -> tuple[GroundStation, dict[str, Any], Path]:
    key_file = tmp / "key"
    key_file.write_text(KEY_HEX)
    base = free_base_port(3)
    out = tmp / name
    with launch_sim("paper", base, ["--lockstep", "--lockstep-timeout", "30", "--duration",
                                    str(DURATION_S + 5), "--signing-key", str(key_file),
                                    "--out", str(out / "sim")]):
        station, summary = run_station(base, DURATION_S, out, side=side(base) if side else None,
                                       signing_key=bytes.fromhex(KEY_HEX))
    return station, summary, out


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    return _run(tmp_path_factory.mktemp("signed"), "clean")


def _table(out: Path, table: str, truth: bool = False) -> list[tuple[Any, ...]]:
    db = out / "mission.sqlite"
    got = truth_rows(db, table, 1) if truth else rows(db, table, 1)
    return [tuple(v for k, v in r.items() if k != "mission_id") for r in got]


def _states(out: Path, table: str, truth: bool = False) -> dict[tuple[float, Any], Any]:
    key = "state_json" if truth else "mean_json"
    db = out / "mission.sqlite"
    got = truth_rows(db, table, 1) if truth else rows(db, table, 1)
    name = "vehicle_id" if truth else "subject"
    return {(r["t_s"], r[name]): np.array(json.loads(r[key]))[:3] for r in got}


def _max_diff(a: dict[tuple[float, Any], Any], b: dict[tuple[float, Any], Any]) -> float:
    assert set(a) == set(b)
    return max(float(np.max(np.abs(a[k][:2] - b[k][:2]))) for k in a)


def _rogue_setpoints(base: int) -> Any:
    async def side(station: GroundStation) -> None:
        mav, out = _packer(255, 190)  # claims to be the GCS, but cannot sign
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            while True:
                for k in range(3):
                    mav.set_position_target_local_ned_send(
                        0, k + 1, 1, 1, 0b0000_1111_1100_0111, 0, 0, 0, -30.0, 30.0, 0.0,
                        0, 0, 0, 0, 0.5)
                    sock.sendto(out.buf, ("127.0.0.1", base + 40 + k))
                    mav.command_long_send(k + 1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 4,
                                          3, 0, 0, 0, 0)
                    sock.sendto(out.buf, ("127.0.0.1", base + 40 + k))
                await asyncio.sleep(0.005)
        finally:
            sock.close()
    return side


def _rogue_truth(base: int) -> Any:
    async def side(station: GroundStation) -> None:
        mav, out = _packer(SIM_SYSTEM_ID, 25)
        mav.signing.secret_key = bytes.fromhex(KEY_HEX)  # a (signed) wrong truth source
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 77
        mav.signing.timestamp = wall_timestamp()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            while True:
                now = station.fusion.now_s or 0.0
                mav.swarmtrack_target_truth_send(int(now * 1e6), 0, 500.0, -300.0, 0.0, 1.0,
                                                 1.0, 0.0, 2.0, 0.1)
                sock.sendto(out.buf, ("127.0.0.1", base - 20))
                await asyncio.sleep(0.002)
        finally:
            sock.close()
    return side


@pytest.mark.slow
def test_unsigned_rogue_setpoints_change_nothing(clean, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    _, clean_summary, clean_out = clean
    station, summary, out = _run(tmp_path, "rogue", _rogue_setpoints)
    assert summary["control_steps"] == clean_summary["control_steps"]
    sim = json.loads((out / "sim" / "summary.json").read_text())
    assert sim["stats"]["lockstep_timeouts"] == 0
    assert _max_diff(_states(out, "truth_uav", True), _states(clean_out, "truth_uav", True)) < 1e-6
    assert _max_diff(_states(out, "estimates"), _states(clean_out, "estimates")) < 1e-6
    assert not [e for e in station.recorder.events if e["kind"] == "vehicle_statustext"
                and "Failsafe" in e["text"]]
    links = sim["links"]
    assert all(links[f"api{k}"]["rx_signature_rejects"] > 10 for k in (1, 2, 3))
    assert summary["command_refusals"] == 0


@pytest.mark.slow
def test_perturbed_truth_changes_no_estimate(clean, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    _, _, clean_out = clean
    station, summary, out = _run(tmp_path, "truth", _rogue_truth)
    assert _table(out, "truth_target", truth=True) != _table(clean_out, "truth_target",
                                                             truth=True)
    assert _max_diff(_states(out, "estimates"), _states(clean_out, "estimates")) < 1e-6
    # the metric (estimate against the recorded truth) moved; the estimates did not
    assert summary["estimation_error_rms_m"] > 10.0
