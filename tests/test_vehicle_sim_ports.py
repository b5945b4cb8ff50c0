"""The emulators' UDP port layout: PX4's for small swarms, spread beyond, never a port twice."""

from __future__ import annotations

import pytest

from vehicle_sim.ports import MAX_SPREAD_VEHICLES, PortLayout

pytestmark = pytest.mark.unit


def test_px4s_layout_is_the_default_and_runs_into_itself_beyond_ten_and_forty() -> None:
    px4 = PortLayout.from_base(14540)
    assert (px4.api(0), px4.gcs(0), px4.sim()) == (
        (("127.0.0.1", 14540), ("127.0.0.1", 14580)),
        (("127.0.0.1", 14550), ("127.0.0.1", 18570)),
        (("127.0.0.1", 14520), ("127.0.0.1", 14521)))
    for n in (1, 3, 10):
        assert len(set(px4.ports(n))) == len(px4.ports(n))
        assert PortLayout.for_swarm(n, 14540) == px4
    assert len(set(px4.ports(11))) < len(px4.ports(11))  # vehicle 10's API port is the GCS port
    assert 14580 in px4.ports(41)[3::3]  # vehicle 40 sends its API link to vehicle 0's end


@pytest.mark.parametrize("n", [11, 40, 41, 48, 96, 128, MAX_SPREAD_VEHICLES])
def test_the_spread_layout_uses_every_port_once(n: int) -> None:
    lay = PortLayout.for_swarm(n, 20000)
    ports = lay.ports(n)
    assert len(set(ports)) == len(ports) == 3 + 3 * n
    assert lay.api_port == 20000 and lay.sim_port == 19980  # vehicle k still on B + k
    assert max(ports) <= 20000 + 4030 + n - 1


def test_the_layout_passes_as_explicit_ports() -> None:
    lay = PortLayout.spread(48, 30000)
    args = lay.arguments()
    given = dict(zip(args[::2], map(int, args[1::2]), strict=True))
    assert given == {"--api-port": 30000, "--api-listen-port": 30050, "--gcs-port": 30100,
                     "--gcs-listen-port": 34030, "--sim-port": 29980, "--sim-listen-port": 29981}
    with pytest.raises(ValueError, match="spread layout holds"):
        PortLayout.spread(MAX_SPREAD_VEHICLES + 1)
