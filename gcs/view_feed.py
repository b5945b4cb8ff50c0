"""What crosses from a flying station to an observer in another process: views and new steps.

The station publishes a :class:`~gcs.view.StationView` per step (:mod:`gcs.view`); an
observer in another process (the API, :mod:`api.station_process`) cannot share its memory,
so the station's side sends :class:`ViewPacket`\\ s, each the latest view plus what grew since
the last packet:

- ``track_tail``: the target-track points ``[track_offset, track_offset + n)``;
- ``rows``: the recorded steps ``[rows_offset, rows_offset + m)``, with truth joined, as
  :meth:`gcs.mission.MissionRecorder.arrays` gives them — only steps at least
  ``ROWS_GRACE_S`` of mission time old (their truth, on the simulator's channel, may arrive
  after the step), every step once the station has ended.

A :class:`ViewMirror` on the observer's side appends the tail to its own
:class:`~gcs.view.TrackLog` and folds the rows into a :class:`~gcs.running_metrics.
RunningMetrics`: a packet costs what it carries, and a read (a track page, the metrics so
far) costs the same at any mission length. :class:`FeedCursor` is the station's side; it only
reads what the station published (the view, the append-only track, the recorder's lists), so
it may run on a thread of its own.

:class:`LocalFeed` is the same exchange within one process (an observer of a station it holds:
tests, tools), with the same mirror.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from gcs.operator import OperatorCommand, apply
from gcs.running_metrics import RunningMetrics
from gcs.view import StationView, TrackLog
from planner.config import Scenario

if TYPE_CHECKING:
    from gcs.station import GroundStation

ROWS_GRACE_S = 1.0
TrackPoint = tuple[float, np.ndarray, np.ndarray]


@dataclass(frozen=True)
class ViewPacket:
    view: StationView  # its track and recording left out (``track=None``)
    track_offset: int
    track_tail: tuple[TrackPoint, ...]
    rows_offset: int
    rows: dict[str, np.ndarray] | None


class FeedCursor:
    """The station's side: what has been sent so far."""

    def __init__(self) -> None:
        self.track_sent = 0
        self.rows_sent = 0

    def packet(self, station: GroundStation) -> ViewPacket:
        view = station.view
        n_track = len(station.track)
        tail = tuple(station.track.page(self.track_sent, n_track - self.track_sent))
        track_offset, self.track_sent = self.track_sent, self.track_sent + len(tail)
        rows = None
        rows_offset = self.rows_sent
        rec = station.recorder
        if rec is not None:
            grace = 0 if view.ended else int(math.ceil(ROWS_GRACE_S / station.dt_s))
            ready = max(0, view.steps_recorded - grace)
            if ready > self.rows_sent:
                rows = rec.arrays(ready, self.rows_sent)
                self.rows_sent = ready
        return ViewPacket(view=replace(view, track=None, _arrays=None),
                          track_offset=track_offset, track_tail=tail,
                          rows_offset=rows_offset, rows=rows)


class ViewMirror:
    """The observer's side: the latest view, its own track, the metrics so far."""

    def __init__(self, scenario: Scenario, view: StationView) -> None:
        self.track = TrackLog()
        self.metrics = RunningMetrics(scenario)
        self.rows_folded = 0
        self.packets = 0
        self.view = replace(view, track=self.track, _arrays=None)
        self._lock = threading.Lock()  # one applier at a time; readers never wait

    def apply(self, packet: ViewPacket) -> None:
        with self._lock:
            if packet.track_offset != len(self.track) or packet.rows_offset != self.rows_folded:
                raise ValueError("view packets out of order: "
                                 f"track {packet.track_offset} after {len(self.track)}, "
                                 f"rows {packet.rows_offset} after {self.rows_folded}")
            for t_s, mean, cov_xy in packet.track_tail:
                self.track.append(t_s, mean, cov_xy)
            if packet.rows is not None:
                self.metrics.fold(packet.rows)
                self.rows_folded += len(packet.rows["t_s"])
            self.packets += 1
            self.view = replace(packet.view, track=self.track)

    def figures(self) -> dict[str, Any]:
        return self.metrics.figures()


class LocalFeed:
    """A station in this process, observed through the same packets and mirror."""

    def __init__(self, station: GroundStation) -> None:
        self.station = station
        self.scenario = station.scenario
        self._cursor = FeedCursor()
        self.mirror = ViewMirror(station.scenario, station.view)
        self._seen: StationView | None = None
        self._lock = threading.Lock()

    @property
    def view(self) -> StationView:
        with self._lock:
            published = self.station.view
            if published is not self._seen:
                self._seen = published
                self.mirror.apply(self._cursor.packet(self.station))
        return self.mirror.view

    def figures(self) -> dict[str, Any]:
        _ = self.view
        return self.mirror.figures()

    def send(self, command: OperatorCommand) -> None:
        station = self.station
        station.post(lambda: apply(station, command))
