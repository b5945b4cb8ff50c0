"""The API flies each mission in a process of its own: no request can reach the control loop.

A station on a thread of the API's process shared its interpreter with every request: under
50 stream clients and 200 GETs a second the radar-to-setpoint p99 rose 3.7 times
(``docs/measurements.md#api-load``), whatever the thread switch interval. So
:class:`StationLauncher` (:class:`api.service.Launcher`) starts each mission as a child
process (``forkserver``: forked from a server that has imported the station once, so a start
costs a fork, not the imports) running :func:`fly`:

- the child builds the :class:`~gcs.station.GroundStation` and runs it on its main thread;
- each published view (``GroundStation.on_publish``, right after a step) becomes a
  :class:`gcs.view_feed.ViewPacket` (the latest view and what grew since the last one),
  pickled on the station's thread, and a sender thread writes it to a pipe. Views published
  while a packet is on its way are merged into the next one, which the station builds when
  its loop is next free (``GroundStation.post``): a slow reader never delays the station, it
  only sees fewer views, and no packet is built on another thread in the middle of a step
  (under load the reader drains the pipe at any moment; a sender that pickled then took the
  interpreter from the step);
- a receiver thread takes :mod:`gcs.operator` commands from the pipe and posts them to the
  station's loop (``GroundStation.post``); a closed pipe (the API died) stops the mission;
- at the end the child writes the mission directory and sends ``("end", summary)``.

The API's side is a :class:`ProcessFeed`: a reader thread applies the packets to a
:class:`gcs.view_feed.ViewMirror` (its own track, the metrics folded step by step), which
:class:`api.live.LiveStation` reads; commands go the other way. A child that dies without a
summary ends its mission with an error saying so (the mission reads ``failed``).

Signals: the child ignores SIGINT (Ctrl-C reaches the API's process, which stops the
mission through the pipe) and takes SIGTERM as a stop (vehicles to their end goal).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import multiprocessing
import multiprocessing.forkserver
import os
import queue
import signal
import threading
from collections.abc import Callable
from dataclasses import dataclass, replace
from multiprocessing.connection import Connection
from multiprocessing.reduction import ForkingPickler
from pathlib import Path
from typing import Any

from api.live import LiveStation, json_safe, write_mission_files
from api.service import Mission
from gcs.operator import OperatorCommand, apply
from gcs.station import GroundStation, StationConfig
from gcs.view import StationView, initial_view
from gcs.view_feed import FeedCursor, ViewMirror
from planner.config import Scenario

log = logging.getLogger(__name__)

_CTX = multiprocessing.get_context("forkserver")
# what the fork server imports once, so that each mission's child starts at once
PRELOAD = ["api.station_process"]
JOIN_TIMEOUT_S = 10.0


@dataclass(frozen=True)
class MissionFiles:
    directory: Path
    mission_id: int
    scenario_path: Path | None


def fly(scenario: Scenario, config: StationConfig, files: MissionFiles | None,
        conn: Connection, cpus: frozenset[int] | None = None) -> None:
    """The child's main: fly one mission, feeding views to ``conn`` (module docstring), on
    ``cpus`` if given."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if cpus:
        os.sched_setaffinity(0, cpus)  # before any thread starts: they inherit it
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    station = GroundStation(scenario, config)
    # posted from a thread: the handler runs between bytecodes of the main thread, which may
    # hold the lock post() takes
    signal.signal(signal.SIGTERM, lambda _sig, _frame: threading.Thread(
        target=station.post, args=(station.stop,), daemon=True).start())
    views = ViewSender(station, conn)

    def receiver() -> None:
        while True:
            try:
                command = conn.recv()
            except (OSError, EOFError):
                station.post(station.stop)
                return
            station.post(functools.partial(apply, station, command))

    views.start()
    threading.Thread(target=receiver, name="command-receiver", daemon=True).start()
    summary: dict[str, Any]
    try:
        summary = asyncio.run(station.run())
        if files is not None:
            write_mission_files(files.directory, files.mission_id, scenario,
                                files.scenario_path, station, summary)
    except Exception as err:  # the mission fails; the API stays up and says why
        log.exception("the mission's station failed")
        summary = {"error": f"{type(err).__name__}: {err}"}
    views.finish(("end", json_safe(summary)))
    conn.close()


class ViewSender:
    """A station's views to a pipe: packets built and pickled on the station's thread, written
    by a thread of their own, merged while one is on its way (module docstring)."""

    def __init__(self, station: GroundStation, conn: Connection) -> None:
        self.station = station
        self.conn = conn
        self.send_lock = threading.Lock()
        self.cursor = FeedCursor()
        self.packets = 0
        self._outbox: queue.SimpleQueue[memoryview | None] = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._busy = False  # a packet is on its way
        self._dirty = False  # a view was published meanwhile
        self._thread = threading.Thread(target=self._send, name="view-sender", daemon=True)
        station.on_publish = self.publish

    def start(self) -> None:
        self._thread.start()

    def publish(self) -> None:
        """On the station's thread: right after the step that published, or when its loop is
        next free."""
        with self._lock:
            if self._busy:
                self._dirty = True
                return
            self._busy = True
        self.packets += 1
        self._outbox.put(ForkingPickler.dumps(("view", self.cursor.packet(self.station))))

    def finish(self, last: tuple[str, Any]) -> None:
        """Once the station has ended: the packet on its way, then the last view (every row
        left), then ``last``."""
        self._outbox.put(None)
        if self._thread.is_alive():
            self._thread.join(JOIN_TIMEOUT_S)
        with contextlib.suppress(OSError, EOFError), self.send_lock:
            self.conn.send(("view", self.cursor.packet(self.station)))
            self.conn.send(last)

    def _send(self) -> None:
        while True:
            data = self._outbox.get()
            if data is None:
                return
            try:
                with self.send_lock:
                    self.conn.send_bytes(data)
            except (OSError, EOFError):
                return  # the observer is gone; the receiver stops the mission
            with self._lock:
                self._busy = False
                again, self._dirty = self._dirty, False
            if again:
                self.station.post(self.publish, refresh_view=False)


class ProcessFeed:
    """The API's side of a station in a child process (a :class:`api.live.StationFeed`)."""

    def __init__(self, scenario: Scenario, first_view: StationView, conn: Connection,
                 process: multiprocessing.process.BaseProcess,
                 on_end: Callable[[dict[str, Any]], None]) -> None:
        self.scenario = scenario
        self.mirror = ViewMirror(scenario, first_view)
        self.process = process
        self.ended = threading.Event()
        self._conn = conn
        self._send_lock = threading.Lock()
        self._on_end = on_end
        self._reader = threading.Thread(target=self._read, name=f"feed-{process.name}",
                                        daemon=True)
        self._reader.start()

    @property
    def view(self) -> StationView:
        return self.mirror.view

    def figures(self) -> dict[str, Any]:
        return self.mirror.figures()

    def send(self, command: OperatorCommand) -> None:
        try:
            with self._send_lock:
                self._conn.send(command)
        except (OSError, EOFError):
            log.warning("the mission's station has ended; %s not delivered",
                        type(command).__name__)

    def _read(self) -> None:
        summary: dict[str, Any] | None = None
        while summary is None:
            try:
                kind, payload = self._conn.recv()
            except (OSError, EOFError):
                break
            if kind == "view":
                self.mirror.apply(payload)
            elif kind == "end":
                summary = payload
        self.process.join(JOIN_TIMEOUT_S)
        if summary is None:
            summary = {"error": "the station's process ended without a summary "
                                f"(exit code {self.process.exitcode})"}
        with contextlib.suppress(OSError):
            self._conn.close()
        self.ended.set()
        self._on_end(summary)


class StationLauncher:
    """Flies each started mission in a child process on ``config``'s links (module
    docstring); the first mission writes ``mission_dir``, later ones
    ``mission_dir/mission-<id>``."""

    def __init__(self, config: StationConfig, cpus: frozenset[int] | None = None) -> None:
        self.config = config
        self.cpus = cpus  # the CPUs the missions fly on (api.settings: station_cpus)
        self.vehicle_count = len(config.urls)
        self.feeds: list[ProcessFeed] = []
        _CTX.set_forkserver_preload(PRELOAD)
        # the fork server starts now (it imports the station while the API starts serving),
        # with this process's scheduling priority: the missions it forks keep that one
        multiprocessing.forkserver.ensure_running()

    def busy(self) -> bool:
        return bool(self.feeds) and not self.feeds[-1].ended.is_set()

    def mission_dir(self, mission: Mission) -> Path | None:
        root = self.config.mission_dir
        if root is None:
            return None
        return root if not self.feeds else root / f"mission-{mission.id}"

    def launch(self, mission: Mission, on_end: Callable[[dict[str, Any]], None]) -> LiveStation:
        directory = self.mission_dir(mission)
        cfg = replace(self.config, duration_s=mission.duration_s, mission_dir=directory,
                      resume=self.config.resume and not self.feeds)
        files = None if directory is None else MissionFiles(directory, mission.id,
                                                            mission.scenario_path)
        api_loop = asyncio.get_running_loop()

        def ended(summary: dict[str, Any]) -> None:
            with contextlib.suppress(RuntimeError):  # the API's loop closed first
                api_loop.call_soon_threadsafe(on_end, summary)

        here, there = _CTX.Pipe(duplex=True)
        process = _CTX.Process(target=fly, args=(mission.scenario, cfg, files, there, self.cpus),
                               name=f"mission-{mission.id}", daemon=True)
        process.start()
        there.close()
        feed = ProcessFeed(mission.scenario, initial_view(mission.scenario, self.vehicle_count),
                           here, process, ended)
        self.feeds.append(feed)
        return LiveStation(feed)
