"""A stricter MAVLink 2 signature check for every parser of the project.

pymavlink's generated ``MAVLink.check_signature`` records a frame's timestamp for its stream
*before* it verifies the signature, so a single forged frame carrying a far-future timestamp
makes every later genuine frame of that stream look replayed and silences the link. This
check verifies the HMAC first and only then applies the timestamp rules (monotonic per
stream; a new stream at most one minute behind our clock) and records the timestamp.
"""

from __future__ import annotations

import hashlib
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
    if last is not None:
        if timestamp <= last:
            return False
    elif timestamp + 6000 * 1000 < signing.timestamp:
        return False
    signing.stream_timestamps[stream_key] = timestamp
    signing.timestamp = max(signing.timestamp, timestamp)
    return True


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
