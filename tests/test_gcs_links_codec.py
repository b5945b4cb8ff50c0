"""The protocol layer: own ids and sequence numbers, robustness, signing."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as dialect

from gcs.links.codec import MavCodec, SigningConfig, signing_clock_10us
from tests.support.links import KEY

pytestmark = pytest.mark.unit

PEER = ("10.0.0.2", 14580)


def _vehicle(**kw: object) -> MavCodec:
    return MavCodec(dialect, system_id=1, component_id=1, **kw)  # type: ignore[arg-type]


def _hb(codec: MavCodec) -> bytes:
    return codec.pack(codec.factory.heartbeat_encode(2, 12, 0, 0, 4))


def test_outgoing_uses_gcs_ids_and_per_link_sequence() -> None:
    gcs = MavCodec(dialect)
    rx = _vehicle()
    frames = [_hb(gcs) for _ in range(300)]
    msgs = [m for f in frames for m in rx.unpack(f, PEER)]
    assert len(msgs) == 300
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in msgs} == {(255, 190)}
    assert [m.get_seq() for m in msgs] == [i % 256 for i in range(300)]
    assert frames[0][0] == 0xFD  # MAVLink 2
    assert gcs.packets_sent == 300


def test_garbage_truncated_and_bad_crc_are_counted_not_raised() -> None:
    tx, rx = _vehicle(), MavCodec(dialect)
    good = _hb(tx)
    bad_crc = bytearray(_hb(tx))
    bad_crc[-1] ^= 0xFF
    truncated = _hb(tx)[:-4]
    assert rx.unpack(b"\x00\x01garbage\x02", PEER) == []
    assert len(rx.unpack(b"junk" + good + b"more junk", PEER)) == 1
    assert rx.unpack(bytes(bad_crc), PEER) == []
    assert rx.unpack(truncated, PEER) == []
    # the truncated frame does not swallow the next datagram
    assert len(rx.unpack(_hb(tx), PEER)) == 1
    r = rx.rejections(PEER)
    assert r.bad_crc == 1 and r.truncated == 1 and r.garbage >= 3
    assert rx.rejections().total == r.total
    assert rx.rejections(("1.2.3.4", 1)).total == 0


def test_random_bytes_never_raise() -> None:
    import random

    rng = random.Random(5)
    rx = MavCodec(dialect)
    tx = _vehicle()
    for _ in range(300):
        junk = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 120)))
        if rng.random() < 0.3:
            junk = junk.replace(b"\x00", b"\xfd")
        rx.unpack(junk, PEER)
    assert rx.rejections().total > 0
    assert len(rx.unpack(_hb(tx), PEER)) == 1


def test_unknown_message_id_counted() -> None:
    tx, rx = _vehicle(), MavCodec(dialect)
    frame = bytearray(_hb(tx))
    frame[7:10] = (60000).to_bytes(3, "little")  # an id outside the dialect
    assert rx.unpack(bytes(frame), PEER) == []
    assert rx.rejections(PEER).unknown_message == 1


def test_stream_mode_reassembles_frames_split_across_reads() -> None:
    tx, rx = _vehicle(), MavCodec(dialect, stream=True)
    data = _hb(tx) + _hb(tx)
    assert rx.unpack(data[:7], PEER) == []
    assert len(rx.unpack(data[7:25], PEER)) == 1
    assert len(rx.unpack(data[25:], PEER)) == 1
    assert rx.rejections().total == 0


def test_signed_accepted_unsigned_and_forged_rejected_when_required() -> None:
    signing = SigningConfig(KEY, link_id=3)
    rx = MavCodec(dialect, signing=signing)
    signed_tx = _vehicle(signing=SigningConfig(KEY, link_id=1))
    plain_tx = _vehicle()
    forged_tx = _vehicle(signing=SigningConfig(bytes(32), link_id=1))
    frame = _hb(signed_tx)
    assert frame[2] & 0x01  # signed flag
    msgs = rx.unpack(frame, PEER)
    assert len(msgs) == 1 and msgs[0].get_signed()
    assert rx.unpack(_hb(plain_tx), PEER) == []
    assert rx.unpack(_hb(forged_tx), ("10.0.0.9", 1)) == []
    assert rx.unpack(frame, PEER) == []  # replay: same timestamp again
    r = rx.rejections()
    assert r.unsigned == 1 and r.bad_signature == 1 and r.replay == 1


def test_unsigned_accepted_when_signing_optional_and_outgoing_still_signed() -> None:
    gcs = MavCodec(dialect, signing=SigningConfig(KEY, require_signed=False))
    assert len(gcs.unpack(_hb(_vehicle()), PEER)) == 1
    out = _hb(gcs)
    assert out[2] & 0x01
    strict = _vehicle(signing=SigningConfig(KEY))
    assert len(strict.unpack(out, PEER)) == 1


def test_signing_timestamp_never_goes_backwards() -> None:
    ticks = iter([1000, 900, 800, 5000])
    gcs = MavCodec(dialect, signing=SigningConfig(KEY, timestamp_10us=lambda: next(ticks)))
    stamps = []
    for _ in range(3):
        frame = _hb(gcs)
        stamps.append(int.from_bytes(frame[-12:-6], "little"))
    assert stamps == sorted(stamps) and len(set(stamps)) == 3
    assert stamps[-1] == 5000


def _signed_stream(n: int, step_10us: int = 3334) -> list[bytes]:
    """``n`` heartbeats of one signed vehicle, 33.34 ms apart on its signing clock."""
    ticks = itertools.count(signing_clock_10us()(), step_10us)
    tx = _vehicle(signing=SigningConfig(KEY, link_id=1, timestamp_10us=lambda: next(ticks)))
    return [_hb(tx) for _ in range(n)]


def test_signed_frames_reordered_by_jitter_are_all_taken_and_each_only_once() -> None:
    # 30 Hz frames, each delayed 0-100 ms (the loss test's jitter): a third or more arrive
    # after a later one, and the spec's strict check refused every one of them
    rng = np.random.default_rng(3)
    frames = _signed_stream(300)
    arrival = np.arange(300) * 0.0333 + rng.uniform(0.0, 0.1, 300)
    order = np.argsort(arrival)
    overtaken = sum(int(np.any(order[:j] > order[j])) for j in range(300))
    assert overtaken > 60
    strict = MavCodec(dialect, signing=SigningConfig(KEY, replay_window_s=0.0))
    assert sum(len(strict.unpack(frames[i], PEER)) for i in order) == 300 - overtaken
    assert strict.rejections().replay == overtaken and strict.rejections().bad_signature == 0
    rx = MavCodec(dialect, signing=SigningConfig(KEY))
    assert sum(len(rx.unpack(frames[i], PEER)) for i in order) == 300
    # every one replayed, from its address or another, in any order: refused, as replays
    again = sum(len(rx.unpack(frames[i], peer)) for i in rng.permutation(300)
                for peer in (PEER, ("10.0.0.7", 5)))
    assert again == 0 and rx.rejections().replay == 600


def test_a_signed_frame_older_than_the_window_is_a_replay() -> None:
    frames = _signed_stream(40)  # 33.34 ms apart: 15 of them span 0.5001 s
    rx = MavCodec(dialect, signing=SigningConfig(KEY))
    assert len(rx.unpack(frames[39], PEER)) == 1
    taken = [len(rx.unpack(frames[i], PEER)) for i in range(39)]
    # inside the window (t > t_max − 0.5 s): frames 25..38; frame 24 is 0.5001 s older
    assert taken == [0] * 25 + [1] * 14
    assert rx.rejections().replay == 25


def test_the_replay_window_is_bounded_in_memory() -> None:
    frames = _signed_stream(3000, step_10us=100)  # 1 ms apart, 3 s
    rx = MavCodec(dialect, signing=SigningConfig(KEY))
    for f in frames:
        rx.unpack(f, PEER)
    ((heap, stamps),) = rx._recent_timestamps.values()
    assert len(heap) == len(stamps) == 500  # the window's 0.5 s, not the stream's 3 s
