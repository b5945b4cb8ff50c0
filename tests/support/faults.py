"""Helpers of the fault tests: emulators ⇄ impairment proxy ⇄ ground station, over real UDP.

Layout for base port ``B`` (:func:`swarmtrack.launch.free_base_port`): the emulators run in
real time with their API send ports moved to ``B + 20 + k`` (the proxy's listen ports); the
proxy forwards to the station's ``udpin`` ports ``B + k``; the station's replies go back
through the proxy to the emulators' listen ports ``B + 40 + k``. The simulator channel (truth,
used only for the metrics) goes straight from the emulators to the station (``B − 20``).
"""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from gcs.station import GroundStation
from swarmtrack.impair import Impairment, ImpairmentProxy
from swarmtrack.launch import SimProcess, free_base_port, launch_sim
from tests.support.station import run_station

PROXY_OFFSET = 20
N_VEHICLES = 3


def _free(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def proxied_base_port() -> int:
    """A base port whose emulator/station layout and proxy ports are all free."""
    for _ in range(50):
        base = free_base_port(N_VEHICLES)
        if all(_free(base + PROXY_OFFSET + k) for k in range(N_VEHICLES)):
            return base
    raise RuntimeError("no free port range for the proxy")


def launch_proxied_sim(base: int, extra: list[str] | None = None) -> Any:
    """The paper swarm in real time, its API links aimed at the proxy."""
    return launch_sim("paper", base, ["--duration", "0", "--api-port",
                                      str(base + PROXY_OFFSET), *(extra or [])])


def run_impaired(base: int, impairment: Impairment, duration_s: float,
                 mission_dir: Path | None = None, seed: int = 7,
                 side: Callable[[GroundStation, ImpairmentProxy], Awaitable[None]] | None = None,
                 **kw: Any) -> tuple[GroundStation, dict[str, Any], ImpairmentProxy]:
    """Run a station for ``duration_s`` (sim) behind a proxy impairing every link alike;
    ``side(station, proxy)`` runs alongside (e.g. cuts one link)."""
    proxy = ImpairmentProxy.for_vehicles(
        [base + PROXY_OFFSET + k for k in range(N_VEHICLES)],
        [base + k for k in range(N_VEHICLES)], impairment, seed)

    async def with_proxy(station: GroundStation) -> None:
        async with proxy:
            if side is not None:
                await side(station, proxy)
            await asyncio.Event().wait()  # until the station ends (the task is cancelled)

    station, summary = run_station(base, duration_s, mission_dir, side=with_proxy,
                                   discover_timeout_s=20.0, **kw)
    return station, summary, proxy


def statustexts(sim: SimProcess) -> list[dict[str, Any]]:
    """Every STATUSTEXT event the emulators printed so far."""
    out = []
    while not sim.events.empty():
        ev = sim.events.get_nowait()
        if ev.get("event") == "statustext":
            out.append(ev)
    return out
