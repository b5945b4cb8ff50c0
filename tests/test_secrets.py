"""Signing keys never show themselves (issue 14, "What broke" 10): not in ``repr``, ``str``,
f-strings, logs or exceptions of the configs that hold them, and they sign as plain bytes."""

from __future__ import annotations

import hashlib
import logging
import pickle
from pathlib import Path

import pytest

from gcs.links.codec import SigningConfig
from gcs.station import StationConfig
from swarmlink.signing import SecretBytes, load_key
from vehicle_sim.signing import Signing

pytestmark = pytest.mark.unit

KEY = bytes(range(7, 39))


def _leaks(text: str) -> bool:
    return KEY.hex() in text or repr(KEY)[2:-1] in text or KEY.hex().upper() in text


@pytest.mark.parametrize("holder", [
    lambda: SigningConfig(KEY),
    lambda: StationConfig.local(3, signing_key=KEY),
    lambda: Signing(KEY),
    lambda: SecretBytes(KEY),
], ids=["SigningConfig", "StationConfig", "Signing", "SecretBytes"])
def test_no_representation_shows_the_key(holder, caplog: pytest.LogCaptureFixture) -> None:  # type: ignore[no-untyped-def]
    obj = holder()
    with caplog.at_level(logging.INFO):
        logging.getLogger("swarmtrack.test").info("config %s %r", obj, obj)
    err = ValueError(f"bad config {obj} / {obj!r}")
    for text in (repr(obj), str(obj), f"{obj}", f"{obj!r:>10}", caplog.text, str(err)):
        assert not _leaks(text), text
    assert "<secret: 32 bytes>" in repr(obj)


def test_a_secret_is_still_the_key_for_signing() -> None:
    s = SecretBytes(KEY)
    assert s == KEY and bytes(s) == KEY and len(s) == 32
    assert hashlib.sha256(s + b"frame").digest() == hashlib.sha256(KEY + b"frame").digest()
    back = pickle.loads(pickle.dumps(s))
    assert isinstance(back, SecretBytes) and back == KEY and not _leaks(repr(back))


def test_a_loaded_key_is_secret(tmp_path: Path) -> None:
    path = tmp_path / "key"
    path.write_text(KEY.hex())
    key = load_key(path)
    assert isinstance(key, SecretBytes) and key == KEY
    assert not _leaks(repr(Signing(key))) and not _leaks(repr(SigningConfig(key)))
