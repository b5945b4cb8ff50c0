"""Optional MAVLink 2 signing of every link, from a key file.

Key file: 64 hex characters (the 32-byte key), or any other text whose SHA-256 is the key
(MAVProxy's ``signing setup <passphrase>`` convention). Outgoing messages are signed.
Incoming *commands and setpoints* (:data:`PROTECTED_MESSAGES`) must carry a valid signature;
unsigned or badly signed ones are rejected and counted (``Endpoint.stats``). Other messages
(heartbeats, parameter reads, pings) are accepted unsigned.

Timestamps (10 µs units since 2015-01-01, as MAVLink specifies) never go backwards: they
start at ``max(wall clock, persisted + 1)`` and the highest value used is written to
``<key file>.timestamp`` periodically and when the simulator stops.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from swarmlink import swarmtrack as mavlink
from swarmlink.px4 import SIGNING_EPOCH_UNIX_S
from swarmlink.signing import SecretBytes, SigningKeyError, load_key

PROTECTED_MESSAGES = frozenset({
    mavlink.MAVLINK_MSG_ID_COMMAND_LONG, mavlink.MAVLINK_MSG_ID_COMMAND_INT,
    mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
    mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT,
    mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET, mavlink.MAVLINK_MSG_ID_SET_MODE,
    mavlink.MAVLINK_MSG_ID_PARAM_SET, mavlink.MAVLINK_MSG_ID_SWARMTRACK_SIM_STEP_ACK,
})


__all__ = ["SigningKeyError", "load_key"]


def wall_timestamp() -> int:
    """Now, in MAVLink signing units (10 µs since 2015-01-01)."""
    return int((time.time() - SIGNING_EPOCH_UNIX_S) * 1e5)


@dataclass
class Signing:
    """Signing state shared by every endpoint of one simulator process."""

    key: bytes
    timestamp_path: Path | None = None
    # last timestamp per (link id, system, component), one table for every endpoint: a signed
    # frame accepted on a vehicle's API link is a replay on its GCS link
    stream_timestamps: dict[tuple[int, int, int], int] = field(default_factory=dict,
                                                               repr=False)

    def __post_init__(self) -> None:
        self.key = SecretBytes(self.key)

    def initial_timestamp(self) -> int:
        persisted = 0
        if self.timestamp_path is not None and self.timestamp_path.exists():
            try:
                persisted = int(self.timestamp_path.read_text().strip() or 0)
            except (OSError, ValueError):
                persisted = 0
        return max(wall_timestamp(), persisted + 1)

    def setup(self, mav: mavlink.MAVLink, link_id: int, initial_timestamp: int) -> None:
        """Enable signing on one MAVLink instance."""
        mav.signing.secret_key = self.key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id & 0xFF
        mav.signing.timestamp = initial_timestamp
        mav.signing.allow_unsigned_callback = _allow_unsigned
        mav.signing.stream_timestamps = self.stream_timestamps

    def persist(self, timestamp: int) -> None:
        if self.timestamp_path is not None:
            self.timestamp_path.write_text(f"{timestamp}\n")


def _allow_unsigned(_mav: mavlink.MAVLink, msg_id: int) -> bool:
    return msg_id not in PROTECTED_MESSAGES


def advance_to_wall_clock(mav: mavlink.MAVLink) -> None:
    """Keep the outgoing timestamp at least the wall clock (MAVLink's recommendation)."""
    mav.signing.timestamp = max(mav.signing.timestamp, wall_timestamp())
