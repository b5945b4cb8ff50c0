"""The swarmtrack dialect: generated code matches the XML, ids clash with no shipped dialect."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from swarmlink import MESSAGE_ID_FIRST, MESSAGE_ID_LAST
from swarmlink import swarmtrack as mavlink
from swarmlink.generate import PY_PATH, XML_PATH, generate_source, pymavlink_definitions_dir

pytestmark = pytest.mark.unit

OWN = ("SWARMTRACK_RADAR", "SWARMTRACK_TARGET_TRUTH", "SWARMTRACK_UAV_TRUTH",
       "SWARMTRACK_SIM_STEP", "SWARMTRACK_SIM_STEP_ACK")
#: upstream common.xml messages pymavlink 2.4.50 lacks, with upstream's ids and CRC extras
UPSTREAM = {300: ("PROTOCOL_VERSION", 217), 397: ("COMPONENT_METADATA", 182)}


def test_generated_module_matches_xml() -> None:
    assert generate_source(XML_PATH) == PY_PATH.read_text(encoding="utf-8"), (
        "swarmlink/swarmtrack.py is stale: run python -m swarmlink.generate")


def _ids(xml: Path) -> dict[int, str]:
    text = xml.read_text(encoding="utf-8", errors="replace")
    out = {}
    for tag in re.findall(r"<message\b[^>]*>", text):
        mid = re.search(r'id="(\d+)"', tag)
        name = re.search(r'name="([A-Z0-9_]+)"', tag)
        if mid and name:
            out[int(mid.group(1))] = name.group(1)
    return out


def test_message_ids_outside_every_shipped_dialect() -> None:
    ours = _ids(XML_PATH)
    for mid, (name, crc_extra) in UPSTREAM.items():
        assert ours.pop(mid) == name
        assert getattr(mavlink, f"MAVLink_{name.lower()}_message").crc_extra == crc_extra
    assert sorted(ours.values()) == sorted(OWN)
    assert all(MESSAGE_ID_FIRST <= i <= MESSAGE_ID_LAST for i in ours)
    for xml in pymavlink_definitions_dir().glob("*.xml"):
        if xml.name == XML_PATH.name:
            continue
        clash = set(_ids(xml)) & (set(ours) | set(UPSTREAM))
        assert not clash, f"{xml.name} uses {sorted(clash)}"


def test_messages_round_trip_with_crc_extra() -> None:
    sender = mavlink.MAVLink(None, 3, 1)
    receiver = mavlink.MAVLink(None, 255, 190)
    msg = mavlink.MAVLink_swarmtrack_radar_message(123456789, 0, 101.5, 1.5, -0.4, 0.01,
                                                   3e-4, 3e-4)
    buf = msg.pack(sender)
    got = receiver.decode(bytearray(buf))
    assert got.get_type() == "SWARMTRACK_RADAR"
    assert got.time_usec == 123456789 and abs(got.range_m - 101.5) < 1e-4
    assert got.get_srcSystem() == 3
    for name in OWN:
        cls = getattr(mavlink, f"MAVLink_{name.lower()}_message")
        assert cls.id == getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
        assert 0 <= cls.crc_extra <= 255
        assert mavlink.mavlink_map[cls.id] is cls
