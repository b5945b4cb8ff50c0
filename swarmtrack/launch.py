"""Start emulators from Python (tests, benches, the ground station's end-to-end runs).

- :func:`free_base_port` finds a base port whose whole layout is free on the host.
- :func:`launch_sim` is a context manager that runs ``python -m swarmtrack sim``
  in a subprocess with ``--json``, waits for its start line and
  yields a :class:`SimProcess` (ports, start info, the process); on exit it stops the
  process (SIGTERM, then SIGKILL after a timeout).
- :class:`MavClient` is a minimal MAVLink 2 UDP client with the swarmtrack dialect (binds
  a port like ``udpin:``, answers to whoever talks to it), for tests and diagnostics.

Example::

    with launch_sim("paper", base_port=free_base_port(3), extra=["--speed", "2"]) as sim:
        client = MavClient(sim.ports.api_port)       # vehicle 0's API link
        hb = client.recv_match("HEARTBEAT", timeout_s=5)
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import random
import selectors
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import IO, Any

from swarmlink import swarmtrack as mavlink
from vehicle_sim.link import LinkStats, split_frames
from vehicle_sim.ports import PortLayout


class SimLaunchError(RuntimeError):
    """The simulator did not start; the message carries its stderr."""


def _udp_free(host: str, port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def busy_ports(base_port: int, n_vehicles: int, host: str = "127.0.0.1") -> list[int]:
    """The UDP ports of the layout at ``base_port`` (:meth:`PortLayout.for_swarm`) for
    ``n_vehicles`` that something else holds now."""
    lay = PortLayout.for_swarm(n_vehicles, base_port, host)
    return [p for p in lay.ports(n_vehicles) if not _udp_free(host, p)]


def free_base_port(n_vehicles: int, host: str = "127.0.0.1", tries: int = 200) -> int:
    """A base port ``B`` whose layout (:meth:`PortLayout.for_swarm`) is free for
    ``n_vehicles``."""
    rng = random.Random(os.getpid() ^ time.monotonic_ns())
    for _ in range(tries):
        b = rng.randrange(20000, 55000, 50)
        if not busy_ports(b, n_vehicles, host):
            return b
    raise SimLaunchError("no free port range found")


def tcp_port_free(port: int, host: str = "127.0.0.1") -> bool:
    """Whether a TCP server could listen on ``host:port`` now."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        s.bind((host, port))
    except OSError:
        return False
    finally:
        s.close()
    return True


@dataclass
class SimProcess:
    """A running ``swarmtrack sim`` subprocess."""

    proc: subprocess.Popen[str]
    info: dict[str, Any]
    ports: PortLayout
    events: queue.Queue[dict[str, Any]] = field(default_factory=queue.Queue)

    def wait_event(self, predicate: Callable[[dict[str, Any]], bool],
                   timeout_s: float) -> dict[str, Any] | None:
        """The next JSON line (STATUSTEXT event or end) satisfying ``predicate``."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                ev = self.events.get(timeout=left)
            except queue.Empty:
                return None
            if predicate(ev):
                return ev
        return None


def _pump(stream: IO[str], out: queue.Queue[dict[str, Any]]) -> None:
    for line in stream:
        try:
            out.put(json.loads(line))
        except json.JSONDecodeError:
            out.put({"event": "text", "text": line.rstrip()})


@contextlib.contextmanager
def launch_sim(scenario: str, base_port: int, extra: list[str] | None = None,
               host: str = "127.0.0.1", start_timeout_s: float = 20.0,
               ports: PortLayout | None = None) -> Iterator[SimProcess]:
    """Run the scenario's emulators in a subprocess for the duration of the ``with`` block,
    on PX4's layout at ``base_port`` or on ``ports`` (:meth:`PortLayout.for_swarm` for a
    swarm of more than 10)."""
    layout = ports or PortLayout.from_base(base_port, host)
    cmd = [sys.executable, "-m", "swarmtrack", "sim", scenario, "--json", "--base-port",
           str(base_port), "--host", host, *layout.arguments(), *(extra or [])]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        sel = selectors.DefaultSelector()
        sel.register(proc.stdout, selectors.EVENT_READ)
        ready = sel.select(start_timeout_s)
        sel.close()
        line = proc.stdout.readline() if ready else ""
        if not line:
            proc.kill()
            _, err = proc.communicate(timeout=5)
            raise SimLaunchError(f"simulator did not start: {' '.join(cmd)}\n{err}")
        info = json.loads(line)
        sim = SimProcess(proc, info, layout)
        threading.Thread(target=_pump, args=(proc.stdout, sim.events), daemon=True).start()
        yield sim
    finally:
        stop_process(proc)


def stop_process(proc: subprocess.Popen[str], timeout_s: float = 10.0) -> None:
    """SIGTERM, then SIGKILL if it has not ended in ``timeout_s``; its pipes closed."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
    for s in (proc.stdin, proc.stdout, proc.stderr):
        if s is not None:
            s.close()


class MavClient:
    """A MAVLink 2 endpoint on ``host:port`` that replies to the last peer (like ``udpin:``)."""

    def __init__(self, port: int, host: str = "127.0.0.1", system_id: int = 255,
                 component_id: int = 190) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.settimeout(0.1)
        self.peer: tuple[str, int] | None = None
        self.mav = mavlink.MAVLink(self, system_id, component_id)
        self.stats = LinkStats()
        self._pending: list[Any] = []

    def write(self, buf: bytes) -> None:
        if self.peer is not None:
            self.sock.sendto(buf, self.peer)

    def send_raw(self, data: bytes) -> None:
        assert self.peer is not None, "no peer yet: receive something first"
        self.sock.sendto(data, self.peer)

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> MavClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def recv(self, timeout_s: float) -> Any | None:
        """The next message, or ``None`` after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while not self._pending:
            if time.monotonic() >= deadline:
                return None
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            self.peer = addr
            self._pending.extend(split_frames(self.mav, data, self.stats))
        return self._pending.pop(0)

    def recv_match(self, msg_type: str | tuple[str, ...], timeout_s: float,
                   condition: Callable[[Any], bool] | None = None) -> Any | None:
        """The next message of ``msg_type`` (and ``condition``), or ``None`` after the timeout."""
        types = (msg_type,) if isinstance(msg_type, str) else msg_type
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            m = self.recv(left)
            if m is not None and m.get_type() in types and (condition is None or condition(m)):
                return m
        return None

    def drain(self, duration_s: float) -> list[Any]:
        """Every message received during ``duration_s``."""
        out = []
        deadline = time.monotonic() + duration_s
        while (left := deadline - time.monotonic()) > 0:
            m = self.recv(left)
            if m is not None:
                out.append(m)
        return out
