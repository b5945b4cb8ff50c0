"""A UDP impairment proxy: loss, delay, jitter, duplication, reordering and corruption.

Placed between a ground station and its vehicles (or any two UDP peers), one
:class:`ProxyLink` per vehicle link::

    vehicle ──► listen ┐                ┌──► target (the station's udpin port)
                       │  ProxyLink k   │
    vehicle ◄── (peer) ┘   (forward ►)  └─── upstream socket ◄── station's replies
                           (◄ back)

``forward`` is what arrives on ``listen`` (vehicle → station: telemetry); the proxy sends it
to ``target`` from its own upstream socket, so the station sees one stable address per
vehicle and replies there; ``back`` is what arrives on the upstream socket (station →
vehicle: setpoints, commands), sent to the last address that spoke to ``listen``.

Each direction has its own :class:`Impairment` and its own random generator, seeded from
``(seed, link name, direction)``, so one link's draws never depend on another's traffic.
Per datagram, in this order: cut (drop all) → loss → corruption (1–3 bytes XOR-ed with a
non-zero value) → delay ``delay_s + U(−jitter_s, +jitter_s)`` (clipped at 0), plus
``reorder_delay_s`` with probability ``reorder`` → duplication (a second copy after its own
delay draw). Delays are timers on the event loop, so jitter alone reorders too. Every count is
in :class:`DirectionStats`. Impairments can be changed while running (:meth:`ProxyLink.set`),
e.g. to cut one vehicle's link for 5 s.

``swarmtrack impair --link LISTEN:TARGET[:FROM] [--link ...] [--loss P] [--delay S] [--jitter S]
[--duplicate P] [--reorder P] [--corrupt P] [--direction both|forward|back] [--seed N]
[--settings FILE] [--duration S] [--json]`` runs the proxy from the command line (ports on
``--host``). With ``--settings FILE`` (JSON: the same names as the options, ``loss``,
``delay``, …, ``direction``, and optionally ``"links": {"link0": {...}}`` per link) the
impairment is read from the file at start and again on every SIGHUP, while every socket
stays where it is: the station and the vehicles see the same addresses throughout. A
``{"event": "settings"}`` line on stdout reports each change; a file that does not read or
validate is reported (``{"event": "settings_error"}``) and changes nothing.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import random
import signal
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from gcs.signals import on_stop_signals
from swarmtrack import output

Address = tuple[str, int]


class ImpairmentError(ValueError):
    """An impairment value out of range (names the field and the value)."""


@dataclass(frozen=True)
class Impairment:
    """What happens to the datagrams of one direction (probabilities per datagram)."""

    loss: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_delay_s: float = 0.05
    corrupt: float = 0.0
    cut: bool = False

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder", "corrupt"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ImpairmentError(f"{name}: probability must be in [0, 1], got {p}")
        for name in ("delay_s", "jitter_s", "reorder_delay_s"):
            v = getattr(self, name)
            if not v >= 0.0:
                raise ImpairmentError(f"{name}: must be >= 0, got {v}")


CLEAN = Impairment()
CUT = Impairment(cut=True)


@dataclass
class DirectionStats:
    """Counts of one direction of one link."""

    received: int = 0
    delivered: int = 0
    dropped_cut: int = 0
    dropped_loss: int = 0
    corrupted: int = 0
    duplicated: int = 0
    reordered: int = 0
    no_peer: int = 0
    send_errors: int = 0


class _Side(asyncio.DatagramProtocol):
    def __init__(self, link: ProxyLink, direction: str) -> None:
        self.link = link
        self.direction = direction

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.link._received(self.direction, bytes(data), (str(addr[0]), int(addr[1])))

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable: the far side is not listening (yet)
        self.link.stats["back" if self.direction == "forward" else "forward"].send_errors += 1


@dataclass
class ProxyLink:
    """One proxied link: ``listen`` (vehicle side) ⇄ ``target`` (station side)."""

    name: str
    listen: Address
    target: Address
    forward: Impairment = CLEAN
    back: Impairment = CLEAN
    seed: int = 0
    upstream_port: int = 0  # the port it forwards from (0: any); fixed, a restart keeps it
    stats: dict[str, DirectionStats] = field(default_factory=lambda: {
        "forward": DirectionStats(), "back": DirectionStats()})

    def __post_init__(self) -> None:
        self._rng = {d: random.Random(f"{self.seed}:{self.name}:{d}")
                     for d in ("forward", "back")}
        self._listen: asyncio.DatagramTransport | None = None
        self._upstream: asyncio.DatagramTransport | None = None
        self._peer: Address | None = None
        self._timers: set[asyncio.TimerHandle] = set()
        self._loop: asyncio.AbstractEventLoop | None = None

    async def start(self) -> None:
        """Bind ``listen`` and the upstream socket towards ``target`` (on ``upstream_port``,
        or an ephemeral port)."""
        loop = self._loop = asyncio.get_running_loop()
        self._listen, _ = await loop.create_datagram_endpoint(
            lambda: _Side(self, "forward"), local_addr=self.listen)
        self._upstream, _ = await loop.create_datagram_endpoint(
            lambda: _Side(self, "back"), local_addr=(self.listen[0], self.upstream_port))

    def close(self) -> None:
        for t in self._timers:
            t.cancel()
        self._timers.clear()
        for tr in (self._listen, self._upstream):
            if tr is not None:
                tr.close()

    @property
    def upstream_address(self) -> Address:
        """The address the target sees this link's datagrams come from."""
        assert self._upstream is not None, "not started"
        host, port = self._upstream.get_extra_info("sockname")[:2]
        return (str(host), int(port))

    def set(self, forward: Impairment | None = None, back: Impairment | None = None) -> None:
        """Change one or both directions' impairment (takes effect on the next datagram)."""
        if forward is not None:
            self.forward = forward
        if back is not None:
            self.back = back

    def set_both(self, impairment: Impairment) -> None:
        self.set(impairment, impairment)

    # -- the datagram path ------------------------------------------------------------------
    def _received(self, direction: str, data: bytes, addr: Address) -> None:
        stats = self.stats[direction]
        stats.received += 1
        if direction == "forward":
            self._peer = addr
            imp, dest, out = self.forward, self.target, self._upstream
        elif self._peer is None:
            stats.no_peer += 1
            return
        else:
            imp, dest, out = self.back, self._peer, self._listen
        if imp.cut:
            stats.dropped_cut += 1
            return
        rng = self._rng[direction]
        if imp.loss and rng.random() < imp.loss:
            stats.dropped_loss += 1
            return
        if imp.corrupt and data and rng.random() < imp.corrupt:
            data = corrupt(data, rng)
            stats.corrupted += 1
        copies = 2 if imp.duplicate and rng.random() < imp.duplicate else 1
        if copies == 2:
            stats.duplicated += 1
        for _ in range(copies):
            delay = imp.delay_s
            if imp.jitter_s:
                delay = max(0.0, delay + rng.uniform(-imp.jitter_s, imp.jitter_s))
            if imp.reorder and rng.random() < imp.reorder:
                delay += imp.reorder_delay_s
                stats.reordered += 1
            self._schedule(delay, out, data, dest, stats)

    def _schedule(self, delay_s: float, out: asyncio.DatagramTransport | None, data: bytes,
                  dest: Address, stats: DirectionStats) -> None:
        if out is None:
            return
        if delay_s <= 0.0:
            self._send(out, data, dest, stats)
            return
        assert self._loop is not None
        handle: asyncio.TimerHandle | None = None

        def fire() -> None:
            if handle is not None:
                self._timers.discard(handle)
            self._send(out, data, dest, stats)

        handle = self._loop.call_later(delay_s, fire)
        self._timers.add(handle)

    @staticmethod
    def _send(out: asyncio.DatagramTransport, data: bytes, dest: Address,
              stats: DirectionStats) -> None:
        if out.is_closing():
            return
        try:
            out.sendto(data, dest)
            stats.delivered += 1
        except OSError:
            stats.send_errors += 1

    def summary(self) -> dict[str, Any]:
        return {"listen": list(self.listen), "target": list(self.target),
                "forward": asdict(self.stats["forward"]), "back": asdict(self.stats["back"])}


def corrupt(data: bytes, rng: random.Random) -> bytes:
    """``data`` with 1–3 bytes XOR-ed with a random non-zero value."""
    buf = bytearray(data)
    for _ in range(rng.randint(1, 3)):
        buf[rng.randrange(len(buf))] ^= rng.randint(1, 255)
    return bytes(buf)


class ImpairmentProxy:
    """Several :class:`ProxyLink` (one per vehicle), started and closed together."""

    def __init__(self, links: list[ProxyLink]) -> None:
        self.links = {link.name: link for link in links}

    @classmethod
    def for_vehicles(cls, listen_ports: list[int], target_ports: list[int],
                     impairment: Impairment = CLEAN, seed: int = 0,
                     host: str = "127.0.0.1") -> ImpairmentProxy:
        """Link ``k`` listens on ``listen_ports[k]`` and forwards to ``target_ports[k]``,
        both directions impaired alike (change them per link afterwards)."""
        return cls([ProxyLink(f"v{k}", (host, lp), (host, tp), impairment, impairment, seed)
                    for k, (lp, tp) in enumerate(zip(listen_ports, target_ports, strict=True))])

    async def __aenter__(self) -> ImpairmentProxy:
        try:
            for link in self.links.values():
                await link.start()
        except BaseException:
            self.close()
            raise
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for link in self.links.values():
            link.close()

    def __getitem__(self, name: str) -> ProxyLink:
        return self.links[name]

    def summary(self) -> dict[str, Any]:
        return {name: link.summary() for name, link in self.links.items()}


# -- the command -----------------------------------------------------------------------------
def _link_spec(text: str) -> tuple[int, int, int]:
    try:
        ports = [int(p) for p in text.split(":")]
        if len(ports) not in (2, 3) or not all(0 <= p <= 65535 for p in ports):
            raise ValueError(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(
            f"expected LISTEN_PORT:TARGET_PORT[:FROM_PORT], got {text!r}") from err
    return ports[0], ports[1], ports[2] if len(ports) == 3 else 0


def add_impair_args(parser: argparse.ArgumentParser) -> None:
    """The ``swarmtrack impair`` arguments."""
    parser.add_argument("--link", type=_link_spec, action="append", required=True,
                        metavar="LISTEN:TARGET[:FROM]",
                        help="listen on LISTEN, forward to TARGET from port FROM (default: any; "
                        "a fixed FROM lets a restarted proxy keep both addresses), once per "
                        "vehicle link")
    parser.add_argument("--host", default="127.0.0.1", help="address of every port")
    parser.add_argument("--loss", type=float, default=0.0, help="drop probability")
    parser.add_argument("--delay", type=float, default=0.0, metavar="S", help="one-way delay")
    parser.add_argument("--jitter", type=float, default=0.0, metavar="S",
                        help="uniform ±S added to the delay")
    parser.add_argument("--duplicate", type=float, default=0.0, help="duplication probability")
    parser.add_argument("--reorder", type=float, default=0.0,
                        help="probability of holding a datagram back by --reorder-delay")
    parser.add_argument("--reorder-delay", type=float, default=0.05, metavar="S")
    parser.add_argument("--corrupt", type=float, default=0.0, help="corruption probability")
    parser.add_argument("--direction", choices=["both", "forward", "back"], default="both",
                        help="impair vehicle→target (forward), target→vehicle (back) or both")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--settings", type=Path, default=None, metavar="FILE",
                        help="JSON impairment settings, re-read on SIGHUP (sockets kept)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="wall seconds to run (default: until SIGINT/SIGTERM)")
    parser.add_argument("--json", action="store_true", help="print the counts as one JSON line")


def impair(args: argparse.Namespace) -> int:
    """Run ``swarmtrack impair``; returns the exit status."""
    try:
        imp = Impairment(loss=args.loss, delay_s=args.delay, jitter_s=args.jitter,
                         duplicate=args.duplicate, reorder=args.reorder,
                         reorder_delay_s=args.reorder_delay, corrupt=args.corrupt)
    except ImpairmentError as err:
        output.error("impair", str(err))
        return 2
    fwd = imp if args.direction in ("both", "forward") else CLEAN
    back = imp if args.direction in ("both", "back") else CLEAN
    links = [ProxyLink(f"link{k}", (args.host, lp), (args.host, tp), fwd, back, args.seed,
                       upstream_port=up)
             for k, (lp, tp, up) in enumerate(args.link)]
    proxy = ImpairmentProxy(links)
    if args.settings is not None:
        try:
            apply_settings(proxy, read_settings(args.settings))
        except ImpairmentError as err:
            output.error("impair", str(err))
            return 2
    try:
        asyncio.run(_serve(proxy, args.duration, args.settings))
    except OSError as err:
        output.error("impair", f"cannot open the ports: {err}")
        return 1
    summary = proxy.summary()
    if args.json:
        output.json_line(summary)
    else:
        output.text("\n".join(f"{name} {s['listen'][1]}->{s['target'][1]}: forward "
                              f"{s['forward']}; back {s['back']}" for name, s in summary.items()))
    return 0


SETTING_NAMES = {"loss": "loss", "delay": "delay_s", "jitter": "jitter_s",
                 "duplicate": "duplicate", "reorder": "reorder",
                 "reorder_delay": "reorder_delay_s", "corrupt": "corrupt"}


def _impairments(values: dict[str, Any], where: str) -> tuple[Impairment, Impairment]:
    unknown = set(values) - set(SETTING_NAMES) - {"direction", "links"}
    if unknown:
        raise ImpairmentError(f"{where}: unknown settings {sorted(unknown)}")
    direction = values.get("direction", "both")
    if direction not in ("both", "forward", "back"):
        raise ImpairmentError(f"{where}: direction must be both, forward or back")
    kw: dict[str, Any] = {}
    for name, field_name in SETTING_NAMES.items():
        if name in values:
            v = values[name]
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ImpairmentError(f"{where}: {name} must be a number")
            kw[field_name] = float(v)
    imp = Impairment(**kw)
    return (imp if direction in ("both", "forward") else CLEAN,
            imp if direction in ("both", "back") else CLEAN)


def read_settings(path: Path) -> dict[str, tuple[Impairment, Impairment]]:
    """The file's settings as ``{link name or "*": (forward, back)}`` (validated whole)."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ImpairmentError(f"cannot read settings {path}: {err}") from err
    if not isinstance(data, dict):
        raise ImpairmentError(f"settings {path}: expected a JSON object")
    out = {"*": _impairments(data, str(path))}
    per_link = data.get("links", {})
    if not isinstance(per_link, dict):
        raise ImpairmentError(f"settings {path}: links must be an object")
    for name, values in per_link.items():
        if not isinstance(values, dict):
            raise ImpairmentError(f"settings {path}: links.{name} must be an object")
        out[str(name)] = _impairments({k: v for k, v in data.items() if k != "links"}
                                      | values, f"{path}: links.{name}")
    return out


def apply_settings(proxy: ImpairmentProxy,
                   settings: dict[str, tuple[Impairment, Impairment]]) -> None:
    unknown = set(settings) - set(proxy.links) - {"*"}
    if unknown:
        raise ImpairmentError(f"settings name links this proxy has not: {sorted(unknown)}")
    for name, link in proxy.links.items():
        forward, back = settings.get(name, settings["*"])
        link.set(forward, back)


async def _serve(proxy: ImpairmentProxy, duration_s: float | None,
                 settings_path: Path | None = None) -> None:
    stop = asyncio.Event()

    def reload() -> None:
        assert settings_path is not None
        try:
            apply_settings(proxy, read_settings(settings_path))
        except ImpairmentError as err:
            output.json_line({"event": "settings_error", "error": str(err)})
            return
        output.json_line({"event": "settings", "links": {
            n: {"forward": asdict(link.forward), "back": asdict(link.back)}
            for n, link in proxy.links.items()}})

    loop = asyncio.get_running_loop()
    with on_stop_signals(stop.set):
        async with proxy:
            if settings_path is not None:
                loop.add_signal_handler(signal.SIGHUP, reload)
            output.json_line({"event": "start", "links": {  # listen, target, from
                n: [link.listen[1], link.target[1], link.upstream_address[1]]
                for n, link in proxy.links.items()}})
            try:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), duration_s)
            finally:
                if settings_path is not None:
                    loop.remove_signal_handler(signal.SIGHUP)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="swarmtrack impair",
                                     description=__doc__.splitlines()[0])
    add_impair_args(parser)
    return impair(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["CLEAN", "CUT", "DirectionStats", "Impairment", "ImpairmentError",
           "ImpairmentProxy", "ProxyLink", "corrupt"]
