"""A ``.tlog`` of every MAVLink packet, in the format pymavlink, mavlogdump.py and MAVProxy read.

Each record is an 8-byte big-endian timestamp (microseconds since the Unix epoch) followed by
the raw packet bytes, both directions in one file (tlog has no direction field).

Durability: the file is flushed to the OS at least every ``flush_interval_s`` (checked on every
write) and on :meth:`TlogWriter.flush`/``close``, so a SIGKILL loses at most that much; an OS
crash or power loss can lose what the OS had not written yet (``fsync=True`` on ``flush``
narrows that at a cost). Not thread-safe: one writer per file, used from one thread (the
event loop's). The timestamp is for the record only — the loop never decides on it.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import TracebackType
from typing import BinaryIO

_STAMP = struct.Struct(">Q")


def wall_time_us() -> int:
    """Microseconds since the Unix epoch (what tlog readers expect)."""
    return time.time_ns() // 1000


class TlogWriter:
    """Appends timestamped packets to ``path``; use as a :class:`GcsLink` packet sink."""

    def __init__(self, path: str | Path, *, time_us: Callable[[], int] = wall_time_us,
                 flush_interval_s: float = 0.2) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: BinaryIO = open(self.path, "ab")  # closed in close()
        self._time_us = time_us
        self._flush_interval_s = flush_interval_s
        self._last_flush_s = time.monotonic()
        self.packets_written = 0

    def write(self, packet: bytes, t_us: int | None = None) -> None:
        """Append one packet stamped ``t_us`` (default: now)."""
        stamp = self._time_us() if t_us is None else t_us
        self._file.write(_STAMP.pack(stamp) + bytes(packet))
        self.packets_written += 1
        now = time.monotonic()
        if now - self._last_flush_s >= self._flush_interval_s:
            self._file.flush()
            self._last_flush_s = now

    def __call__(self, packet: bytes, outgoing: bool) -> None:
        """The :data:`gcs.links.link.PacketSink` signature: ``link.add_packet_sink(writer)``."""
        self.write(packet)

    def flush(self, fsync: bool = False) -> None:
        """Push buffered records to the OS (and to the disk with ``fsync``)."""
        self._file.flush()
        self._last_flush_s = time.monotonic()
        if fsync:
            import os

            os.fsync(self._file.fileno())

    def close(self) -> None:
        if not self._file.closed:
            self._file.flush()
            self._file.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def read_tlog_records(path: str | Path) -> Iterator[tuple[int, bytes]]:
    """``(t_us, packet)`` records of a tlog written by :class:`TlogWriter` (for replay tools).

    Packet boundaries come from the MAVLink header (v1 ``0xFE`` / v2 ``0xFD``, signed flag);
    a truncated last record (the writer was killed mid-write) is skipped.
    """
    data = Path(path).read_bytes()
    i = 0
    while i + 8 + 3 <= len(data):
        (t_us,) = _STAMP.unpack_from(data, i)
        j = i + 8
        magic, length = data[j], data[j + 1]
        if magic == 0xFD:
            size = 12 + length + (13 if data[j + 2] & 0x01 else 0)
        elif magic == 0xFE:
            size = 8 + length
        else:
            raise ValueError(f"{path}: no MAVLink packet at byte {j} (0x{magic:02x})")
        if j + size > len(data):
            return
        yield t_us, data[j:j + size]
        i = j + size
