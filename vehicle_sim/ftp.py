"""MAVLink FTP (FILE_TRANSFER_PROTOCOL) over a read-only in-memory file tree.

One request payload in, its reply payloads out; no I/O. The payload (251 bytes) is::

    seq u16 | session u8 | opcode u8 | size u8 | req_opcode u8 | burst_complete u8 | pad u8
    | offset u32 | data[239]

A reply carries ``seq + 1``, the request's opcode as ``req_opcode`` and ACK (128) or NAK
(129, ``data[0]`` the error code). The client names the session in its OpenFileRO (as
MAVProxy and ArduPilot do; up to :data:`MAX_SESSIONS` open at once). Served: ListDirectory (and the
ListDirectoryWithTime extension MAVProxy tries first), OpenFileRO (ACK with the file's size),
ReadFile, BurstReadFile (up to :data:`BURST_PACKETS` packets, ``burst_complete`` on the last;
NAK EndOfFile at the end), CalcFileCRC32 (zlib's CRC-32, as PX4's ``crc32_part``),
TerminateSession and ResetSessions. The tree is read-only: the write operations are refused
with FileProtected, unknown opcodes with UnknownCommand, never with silence.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field

HEADER = struct.Struct("<HBBBBBBI")
DATA_MAX = 239
PAYLOAD_LEN = HEADER.size + DATA_MAX  # 251
MAX_SESSIONS = 4
BURST_PACKETS = 32

OP_TERMINATE, OP_RESET, OP_LIST, OP_OPEN_RO, OP_READ = 1, 2, 3, 4, 5
OP_CREATE, OP_WRITE, OP_REMOVE, OP_MKDIR, OP_RMDIR, OP_OPEN_WO, OP_TRUNCATE, OP_RENAME = (
    6, 7, 8, 9, 10, 11, 12, 13)
OP_CRC32, OP_BURST_READ, OP_LIST_WITH_TIME = 14, 15, 16
OP_ACK, OP_NAK = 128, 129
WRITE_OPS = frozenset({OP_CREATE, OP_WRITE, OP_REMOVE, OP_MKDIR, OP_RMDIR, OP_OPEN_WO,
                       OP_TRUNCATE, OP_RENAME})

ERR_FAIL, ERR_INVALID_SIZE, ERR_INVALID_SESSION, ERR_NO_SESSIONS = 1, 3, 4, 5
ERR_EOF, ERR_UNKNOWN_COMMAND, ERR_PROTECTED, ERR_NOT_FOUND = 6, 7, 9, 10


@dataclass(frozen=True)
class FtpOp:
    """One FTP operation (request or reply)."""

    seq: int
    session: int
    opcode: int
    size: int
    req_opcode: int
    burst_complete: int
    offset: int
    data: bytes

    @classmethod
    def unpack(cls, payload: bytes | list[int]) -> FtpOp:
        raw = bytes(payload).ljust(PAYLOAD_LEN, b"\x00")
        seq, session, opcode, size, req, burst, _, offset = HEADER.unpack_from(raw)
        return cls(seq, session, opcode, size, req, burst, offset,
                   raw[HEADER.size:HEADER.size + min(size, DATA_MAX)])

    def pack(self) -> list[int]:
        head = HEADER.pack(self.seq & 0xFFFF, self.session, self.opcode, len(self.data),
                           self.req_opcode, self.burst_complete, 0, self.offset)
        return list((head + self.data).ljust(PAYLOAD_LEN, b"\x00"))


@dataclass
class FtpStats:
    requests: int = 0
    naks: int = 0
    repeats: int = 0


@dataclass
class FtpServer:
    """The server of one vehicle; ``files`` maps absolute paths ("/a/b.json") to contents."""

    files: dict[str, bytes]
    sessions: dict[int, str] = field(default_factory=dict)
    stats: FtpStats = field(default_factory=FtpStats)
    _last: tuple[FtpOp, list[FtpOp]] | None = None

    def handle(self, request: FtpOp) -> list[FtpOp]:
        """The replies to ``request``; a repeated request (a client's retry after a lost
        reply: same sequence number and contents) gets the same replies again, as in PX4,
        so a retried open does not take a second session."""
        self.stats.requests += 1
        if self._last is not None and self._last[0] == request:
            self.stats.repeats += 1
            return self._last[1]
        replies = self._execute(request)
        self._last = (request, replies)
        return replies

    def _execute(self, request: FtpOp) -> list[FtpOp]:
        op = request.opcode
        if op in (OP_LIST, OP_LIST_WITH_TIME):
            replies = [self._list(request)]
        elif op == OP_OPEN_RO:
            replies = [self._open(request)]
        elif op == OP_READ:
            replies = [self._read(request, request.offset, request.size or DATA_MAX, 0)]
        elif op == OP_BURST_READ:
            replies = self._burst(request)
        elif op == OP_CRC32:
            replies = [self._crc(request)]
        elif op == OP_TERMINATE:
            known = self.sessions.pop(request.session, None) is not None
            replies = [_ack(request) if known else _nak(request, ERR_INVALID_SESSION)]
        elif op == OP_RESET:
            self.sessions.clear()
            replies = [_ack(request)]
        elif op in WRITE_OPS:
            replies = [_nak(request, ERR_PROTECTED)]
        else:
            replies = [_nak(request, ERR_UNKNOWN_COMMAND)]
        self.stats.naks += sum(r.opcode == OP_NAK for r in replies)
        return replies

    def _path(self, request: FtpOp) -> str:
        name = request.data.split(b"\x00", 1)[0].decode("ascii", errors="replace").strip()
        name = name.removeprefix("@SYS").removeprefix("@ROMFS")
        return "/" + name.strip("/")

    def _entries(self, directory: str) -> list[tuple[str, int | None]]:
        """(name, size) of files and (name, None) of directories directly in ``directory``."""
        prefix = directory.rstrip("/") + "/"
        out: dict[str, int | None] = {}
        for path, content in self.files.items():
            if not path.startswith(prefix):
                continue
            head, sep, _ = path[len(prefix):].partition("/")
            out[head] = None if sep else len(content)
        return sorted(out.items())

    def _list(self, request: FtpOp) -> FtpOp:
        directory = self._path(request)
        entries = self._entries(directory)
        if not entries and directory != "/":
            return _nak(request, ERR_NOT_FOUND)
        with_time = request.opcode == OP_LIST_WITH_TIME
        data = b""
        for name, size in entries[request.offset:]:
            text = f"D{name}" if size is None else f"F{name}\t{size}"
            item = (text + ("\t0" if with_time else "")).encode() + b"\x00"
            if len(data) + len(item) > DATA_MAX:
                break
            data += item
        if not data:
            return _nak(request, ERR_EOF)
        return _ack(request, data)

    def _open(self, request: FtpOp) -> FtpOp:
        path = self._path(request)
        if path not in self.files:
            return _nak(request, ERR_NOT_FOUND)
        if request.session not in self.sessions and len(self.sessions) >= MAX_SESSIONS:
            return _nak(request, ERR_NO_SESSIONS)
        self.sessions[request.session] = path
        return _ack(request, struct.pack("<I", len(self.files[path])))

    def _read(self, request: FtpOp, offset: int, size: int, burst_complete: int,
              seq_step: int = 1) -> FtpOp:
        path = self.sessions.get(request.session)
        if path is None:
            return _nak(request, ERR_INVALID_SESSION)
        content = self.files[path]
        if offset >= len(content):
            return _nak(request, ERR_EOF, offset=offset)
        chunk = content[offset:offset + min(size, DATA_MAX)]
        return FtpOp(request.seq + seq_step, request.session, OP_ACK, len(chunk),
                     request.opcode, burst_complete, offset, chunk)

    def _burst(self, request: FtpOp) -> list[FtpOp]:
        path = self.sessions.get(request.session)
        if path is None:
            return [_nak(request, ERR_INVALID_SESSION)]
        size = min(request.size or DATA_MAX, DATA_MAX)
        end = len(self.files[path])
        if request.offset >= end:
            return [_nak(request, ERR_EOF, offset=request.offset)]
        offsets = list(range(request.offset, end, size))[:BURST_PACKETS]
        return [self._read(request, o, size, int(k == len(offsets) - 1), seq_step=k + 1)
                for k, o in enumerate(offsets)]

    def _crc(self, request: FtpOp) -> FtpOp:
        path = self._path(request)
        if path not in self.files:
            return _nak(request, ERR_NOT_FOUND)
        return _ack(request, struct.pack("<I", zlib.crc32(self.files[path]) & 0xFFFFFFFF))


def _ack(request: FtpOp, data: bytes = b"") -> FtpOp:
    return FtpOp(request.seq + 1, request.session, OP_ACK, len(data), request.opcode, 0,
                 request.offset, data)


def _nak(request: FtpOp, error: int, offset: int | None = None) -> FtpOp:
    return FtpOp(request.seq + 1, request.session, OP_NAK, 1, request.opcode, 0,
                 request.offset if offset is None else offset, bytes([error]))
