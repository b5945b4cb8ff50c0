"""The impairment proxy on its own, over loopback UDP: each impairment does what it says,
per direction, and the same seed gives the same drops."""

from __future__ import annotations

import asyncio
import socket
from typing import Any

import pytest

from swarmtrack.impair import CUT, Impairment, ImpairmentError, ProxyLink, main

pytestmark = pytest.mark.integration


def _port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = int(s.getsockname()[1])
    s.close()
    return port


class _Sink(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.got: list[bytes] = []
        self.transport: Any = None

    def connection_made(self, transport: Any) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.got.append(data)
        self.transport.sendto(b"re:" + data, addr)  # the "station" answers


async def _exchange(forward: Impairment, back: Impairment, n: int = 400,
                    seed: int = 3) -> tuple[list[bytes], list[bytes], ProxyLink]:
    loop = asyncio.get_running_loop()
    station = _Sink()
    st, _ = await loop.create_datagram_endpoint(lambda: station, local_addr=("127.0.0.1", 0))
    target = st.get_extra_info("sockname")[:2]
    link = ProxyLink("v0", ("127.0.0.1", _port()), target, forward, back, seed)
    await link.start()
    answers: list[bytes] = []

    class _Vehicle(asyncio.DatagramProtocol):  # keeps the station's answers
        def datagram_received(self, data: bytes, addr: Any) -> None:
            answers.append(data)

    vt, _ = await loop.create_datagram_endpoint(_Vehicle, local_addr=("127.0.0.1", 0))
    for i in range(n):
        vt.sendto(b"%05d" % i, link.listen)
        await asyncio.sleep(0.0005)
    await asyncio.sleep(0.3)
    link.close()
    vt.close()
    st.close()
    return station.got, answers, link


def test_loss_per_direction_and_seeded() -> None:
    got, back, link = asyncio.run(_exchange(Impairment(loss=0.25), Impairment()))
    assert 0.18 < 1 - len(got) / 400 < 0.32
    assert len(back) == len(got)  # the way back is clean
    assert link.stats["forward"].dropped_loss == 400 - len(got)
    again, _, _ = asyncio.run(_exchange(Impairment(loss=0.25), Impairment()))
    assert again == got  # same seed, same drops
    other, _, _ = asyncio.run(_exchange(Impairment(loss=0.25), Impairment(), seed=4))
    assert other != got


def test_delay_jitter_reorder_duplicate_corrupt() -> None:
    imp = Impairment(delay_s=0.02, jitter_s=0.02, duplicate=0.1, reorder=0.1, corrupt=0.1)
    got, back, link = asyncio.run(_exchange(imp, Impairment(loss=1.0)))
    fwd = link.stats["forward"]
    assert back == [] and link.stats["back"].dropped_loss == len(got)
    assert len(got) == 400 + fwd.duplicated and 20 < fwd.duplicated < 60
    assert got != sorted(got)  # reordered
    assert 20 < fwd.corrupted < 60 and 20 < fwd.reordered < 60
    clean = {b"%05d" % i for i in range(400)}
    assert 0 < sum(g not in clean for g in got) <= 2 * fwd.corrupted


def test_cut_drops_everything() -> None:
    got, back, link = asyncio.run(_exchange(CUT, CUT, n=50))
    assert got == [] and back == [] and link.stats["forward"].dropped_cut == 50


def test_bad_values_and_cli() -> None:
    with pytest.raises(ImpairmentError, match="loss"):
        Impairment(loss=1.5)
    with pytest.raises(ImpairmentError, match="jitter_s"):
        Impairment(jitter_s=-1)
    assert main(["--link", f"{_port()}:{_port()}", "--loss", "2"]) == 2
    assert main(["--link", f"{_port()}:{_port()}", "--loss", "0.1", "--duration", "0.2",
                 "--json"]) == 0


def test_settings_change_on_sighup_and_the_sockets_stay(tmp_path: Any) -> None:
    """Issue 14, "What broke" 4: a proxy restarted to change its settings came back on new
    ports, and every vehicle was dropped as a link conflict."""
    import json
    import signal
    import subprocess
    import sys

    listen, target = _port(), _port()
    settings = tmp_path / "impair.json"
    settings.write_text(json.dumps({"loss": 0.0}))
    station = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    station.bind(("127.0.0.1", target))
    station.settimeout(0.3)
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    proc = subprocess.Popen([sys.executable, "-m", "swarmtrack", "impair", "--link",
                             f"{listen}:{target}", "--settings", str(settings), "--json"],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None

    def through(n: int) -> tuple[int, set[Any]]:
        got, sources = 0, set()
        for k in range(n):
            vehicle.sendto(b"hb%d" % k, ("127.0.0.1", listen))
        for _ in range(n):
            try:
                _data, addr = station.recvfrom(100)
            except TimeoutError:
                break
            got += 1
            sources.add(addr)
        return got, sources

    try:
        assert json.loads(proc.stdout.readline())["event"] == "start"
        got, before = through(20)
        assert got == 20 and len(before) == 1
        settings.write_text(json.dumps({"loss": 1.0, "links": {"link0": {"delay": 0.01}}}))
        proc.send_signal(signal.SIGHUP)
        event = json.loads(proc.stdout.readline())
        assert event["event"] == "settings"
        assert event["links"]["link0"]["forward"]["loss"] == 1.0
        assert through(20)[0] == 0
        settings.write_text('{"loss": 2.0}')  # invalid: reported, nothing changes
        proc.send_signal(signal.SIGHUP)
        assert json.loads(proc.stdout.readline())["event"] == "settings_error"
        settings.write_text(json.dumps({"loss": 0.0}))
        proc.send_signal(signal.SIGHUP)
        assert json.loads(proc.stdout.readline())["event"] == "settings"
        got, after = through(20)
        assert got == 20 and after == before  # the station sees the same address throughout
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        proc.stdout.close()
        station.close()
        vehicle.close()


def test_a_restarted_proxy_keeps_both_addresses() -> None:
    """Issue 14, item 7: "the proxy restarted on the same address". With its forwarding
    port fixed (``--link LISTEN:TARGET:FROM``) a new proxy on the same ports is, to the
    station, the same peer: no address change, no re-binding."""
    from swarmtrack.impair import _link_spec

    assert _link_spec("1:2:3") == (1, 2, 3) and _link_spec("1:2") == (1, 2, 0)
    with pytest.raises(Exception, match="LISTEN_PORT:TARGET_PORT"):
        _link_spec("1:2:3:4")

    async def main_() -> list[Any]:
        loop = asyncio.get_running_loop()
        seen: list[Any] = []

        class Station(asyncio.DatagramProtocol):
            def datagram_received(self, data: bytes, addr: Any) -> None:
                seen.append(addr)

        station, _ = await loop.create_datagram_endpoint(Station, local_addr=("127.0.0.1", 0))
        vehicle, _ = await loop.create_datagram_endpoint(asyncio.DatagramProtocol,
                                                         local_addr=("127.0.0.1", 0))
        listen, upstream = _port(), _port()
        target = station.get_extra_info("sockname")[:2]
        for _ in range(2):  # the proxy, then a new one on the same ports
            link = ProxyLink("v0", ("127.0.0.1", listen), target, upstream_port=upstream)
            await link.start()
            assert link.upstream_address == ("127.0.0.1", upstream)
            want = len(seen) + 1
            vehicle.sendto(b"hello", ("127.0.0.1", listen))
            for _ in range(100):
                if len(seen) >= want:
                    break
                await asyncio.sleep(0.01)
            link.close()
            await asyncio.sleep(0.05)
        station.close()
        vehicle.close()
        return seen

    seen = asyncio.run(main_())
    assert len(seen) == 2 and seen[0] == seen[1], seen
