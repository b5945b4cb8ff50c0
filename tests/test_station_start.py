"""The station's start (gcs/station.py: GroundStation.run): what blocks the event loop is done
before any link opens, so no frame waits for it (docs/station.md#start)."""

from __future__ import annotations

import asyncio
from typing import Any

import pytest

from gcs.pipeline import TrackingPipeline
from gcs.station import GroundStation, StationConfig
from tests.support.station import scenario

pytestmark = pytest.mark.unit


class _Stop(Exception):
    pass


def test_the_functions_are_built_before_any_link_opens(monkeypatch: pytest.MonkeyPatch) -> None:
    """Built after the discovery, on the loop, the 0.6 s of CasADi construction held every
    frame that arrived meanwhile; through a jittering proxy on the same loop the ones sent
    after overtook them past the 0.5 s replay window (tests/test_faults_loss.py: up to 49
    frames refused as replays at the start in five runs)."""
    seen: list[tuple[Any, ...]] = []
    monkeypatch.setattr(TrackingPipeline, "prepare",
                        lambda self, count: seen.append(("prepare", count)))

    async def open_(self: GroundStation) -> None:
        seen.append(("open",))
        raise _Stop

    monkeypatch.setattr(GroundStation, "open", open_)
    sc = scenario()
    station = GroundStation(sc, StationConfig.local(len(sc.uavs), 45000, duration_s=1.0))
    with pytest.raises(_Stop):
        asyncio.run(station.run())
    assert seen == [("prepare", len(sc.uavs)), ("open",)]
