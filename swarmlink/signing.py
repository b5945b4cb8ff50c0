"""A stricter MAVLink 2 signature check for every parser of the project.

pymavlink's generated ``MAVLink.check_signature`` records a frame's timestamp for its stream
*before* it verifies the signature, so a single forged frame carrying a far-future timestamp
makes every later genuine frame of that stream look replayed and silences the link. This
check verifies the HMAC first and only then applies the timestamp rules (monotonic per
stream, or inside the replay window below; a new stream at most one minute behind our clock)
and records the timestamp.

Reordering. The spec rejects a frame whose timestamp is not above its stream's last one, so a
datagram overtaken by a later one is lost as a "replay": under 50 ± 50 ms of link jitter that
is a fifth to a half of a vehicle's telemetry. A parser given a *replay window* ``W``
(``replay_window_10us``, 0 by default: the spec) accepts, besides every timestamp above the
stream's highest ``t_max``, one in ``(t_max − W, t_max)`` that it has not accepted before —
the anti-replay window of IPsec (RFC 4303 §3.4.3) and DTLS (RFC 6347 §4.1.2.6). A replayed
frame either repeats an accepted timestamp or is older than the window: both are refused
(``replays`` counts them apart from bad signatures). The station parses with a window, since it
fuses telemetry on a delayed horizon in time order anyway; the emulators keep the spec, as PX4
does: for them an overtaken setpoint is stale.
"""

from __future__ import annotations

import hashlib
import heapq
import struct
import types
from pathlib import Path
from typing import Any

_TIMESTAMP = struct.Struct("<IH")


def check_signature(mav: Any, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
    """``True`` for a frame signed with our key whose timestamp is acceptable."""
    signing = mav.signing
    if signing.secret_key is None:
        return False
    h = hashlib.new("sha256")
    h.update(signing.secret_key)
    h.update(msgbuf[:-6])
    if h.digest()[:6] != bytes(msgbuf[-6:]):
        return False
    tlow, thigh = _TIMESTAMP.unpack(bytes(msgbuf[-12:-6]))
    timestamp = tlow + (thigh << 32)
    stream_key = (msgbuf[-13], src_system, src_component)
    last = signing.stream_timestamps.get(stream_key)
    window = getattr(signing, "replay_window_10us", 0)
    recent: dict[tuple[int, int, int], Any] | None = getattr(signing, "recent_timestamps", None)
    if last is not None and timestamp <= last:
        seen = recent.get(stream_key) if recent is not None else None
        if timestamp <= last - window or seen is None or timestamp in seen[1]:
            _count_replay(signing)
            return False
        heapq.heappush(seen[0], timestamp)
        seen[1].add(timestamp)
        return True
    if last is None and timestamp + 6000 * 1000 < signing.timestamp:
        _count_replay(signing)
        return False
    signing.stream_timestamps[stream_key] = timestamp
    signing.timestamp = max(signing.timestamp, timestamp)
    if window > 0 and recent is not None:
        heap, stamps = recent.setdefault(stream_key, ([], set()))
        heapq.heappush(heap, timestamp)
        stamps.add(timestamp)
        while heap[0] <= timestamp - window:
            stamps.discard(heapq.heappop(heap))
    return True


def _count_replay(signing: Any) -> None:
    signing.replays = getattr(signing, "replays", 0) + 1


def allow_reordering(mav: Any, window_s: float,
                     recent: dict[tuple[int, int, int], Any] | None = None) -> Any:
    """Give ``mav``'s signature check a replay window of ``window_s`` (see the module
    docstring); parsers that share their ``stream_timestamps`` must share ``recent`` too."""
    mav.signing.replay_window_10us = int(round(window_s * 1e5))
    mav.signing.recent_timestamps = {} if recent is None else recent
    return mav


def harden(mav: Any) -> Any:
    """Install :func:`check_signature` on a pymavlink ``MAVLink`` object; returns it."""
    mav.check_signature = types.MethodType(check_signature, mav)
    return mav


class SecretBytes(bytes):
    """Key bytes that do not show themselves: ``repr``, ``str`` and formatting give
    ``<secret: N bytes>``, so that a config's repr, a log line, an event or an error message
    cannot carry the key. Everything else is ``bytes`` (HMAC, pymavlink's signing);
    ``bytes(secret)`` is the deliberate way to the raw value."""

    def __repr__(self) -> str:
        return f"<secret: {len(self)} bytes>"

    __str__ = __repr__

    def __format__(self, _spec: str) -> str:
        return repr(self)


def secret(key: bytes | None) -> SecretBytes | None:
    """``key`` as :class:`SecretBytes` (``None`` stays ``None``)."""
    if key is None or isinstance(key, SecretBytes):
        return key
    return SecretBytes(key)


#: The environment variable that carries the key when no key file is given (compose).
SIGNING_KEY_ENV = "SWARMTRACK_SIGNING_KEY"


class SigningKeyError(ValueError):
    """A signing key file that cannot be used."""


def load_key(path: Path) -> SecretBytes:
    """The 32-byte MAVLink 2 key from a file: 64 hex characters, or any other text whose
    SHA-256 is the key (MAVProxy's ``signing setup <passphrase>`` convention). The station and
    the emulators read key files through this one function."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise SigningKeyError(f"cannot read signing key {path}: {err}") from err
    return key_from_text(text, f"signing key file {path}")


def key_from_text(text: str, source: str) -> SecretBytes:
    """The key that ``text`` (a key file's contents, or SIGNING_KEY_ENV's value) stands for."""
    text = text.strip()
    if not text:
        raise SigningKeyError(f"{source} is empty")
    if len(text) == 64:
        try:
            return SecretBytes(bytes.fromhex(text))
        except ValueError:
            pass
    return SecretBytes(hashlib.sha256(text.encode()).digest())
