"""The mission child's view sender (:class:`api.station_process.ViewSender`): a packet is
built only on the station's thread, never by the sender while it waits on a slow reader.

Under API load the reader (the API's process, at idle priority) drains the pipe at any
moment; a sender that then built and pickled the merged packet on its own thread took the
interpreter from whatever step was running. Here the reader stalls while the station
publishes, then reads: the merged packet is built when the station's loop next runs what it
was handed (``post``), every track point arrives once and in order, and the last view and
the end follow.
"""

from __future__ import annotations

import multiprocessing
import threading
from collections.abc import Callable
from dataclasses import replace
from typing import Any, cast

import numpy as np
import pytest

from api.station_process import ViewSender
from gcs.station import GroundStation
from gcs.view import TrackLog, initial_view
from gcs.view_feed import FeedCursor, ViewMirror
from planner.config import load_scenario, resolve_scenario_path

pytestmark = pytest.mark.unit


class _Station:
    """What the sender reads of a station, and a ``post`` that only queues."""

    def __init__(self) -> None:
        self.scenario = load_scenario(resolve_scenario_path("paper"))
        self.view = initial_view(self.scenario, 3)
        self.track = TrackLog()
        self.recorder = None
        self.dt_s = 0.1
        self.on_publish: Callable[[], None] | None = None
        self.deferred: list[Callable[[], None]] = []

    def post(self, action: Callable[[], None], refresh_view: bool = True) -> None:
        self.deferred.append(action)

    def grow(self, n: int) -> None:
        for _ in range(n):
            k = len(self.track)
            self.track.append(0.1 * k, np.full(5, float(k)), np.eye(2))


def test_a_slow_reader_gets_merged_packets_built_on_the_station_thread(
        monkeypatch: pytest.MonkeyPatch) -> None:
    built_on: list[int] = []
    packet = FeedCursor.packet

    def spy(self: FeedCursor, station: Any) -> Any:
        built_on.append(threading.get_ident())
        return packet(self, station)

    monkeypatch.setattr(FeedCursor, "packet", spy)
    fake = _Station()
    here, there = multiprocessing.Pipe(duplex=True)
    sender = ViewSender(cast(GroundStation, fake), there)
    assert fake.on_publish == sender.publish
    sender.start()
    mirror = ViewMirror(fake.scenario, fake.view)

    fake.grow(40_000)  # some MB: the write blocks until the reader reads
    fake.on_publish()
    for _ in range(5):  # published while the first packet is on its way: merged, not built
        fake.grow(10)
        fake.on_publish()
    assert sender.packets == 1

    first = here.recv()
    assert first[0] == "view" and len(first[1].track_tail) == 40_000
    mirror.apply(first[1])
    for _ in range(200):  # the sender hands the merged packet to the station's loop
        if fake.deferred:
            break
        threading.Event().wait(0.01)
    assert len(fake.deferred) == 1 and sender.packets == 1
    fake.deferred.pop()()  # the station's loop runs it
    merged = here.recv()
    assert merged[1].track_offset == 40_000 and len(merged[1].track_tail) == 50
    mirror.apply(merged[1])

    fake.grow(3)
    fake.view = replace(fake.view, ended=True)
    sender.finish(("end", {"outcome": "completed"}))
    last, end = here.recv(), here.recv()
    mirror.apply(last[1])
    assert end == ("end", {"outcome": "completed"})
    assert mirror.view.ended
    assert len(mirror.track) == 40_053
    assert [p[0] for p in mirror.track.page(0, 40_053)] == [0.1 * k for k in range(40_053)]
    assert set(built_on) == {threading.get_ident()}, "a packet was built off the station thread"
