"""Frames (ENU⇄NED⇄geodetic, against pymap3d), angle wrapping, and scenario validation."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pymap3d
import pytest

from planner.angles import circular_weighted_mean, wrap_angle
from planner.config import (
    SCENARIO_DIR,
    ScenarioError,
    load_scenario,
    parse_scenario,
    scenario_to_toml,
    with_overrides,
)
from planner.frames import (
    GeodeticOrigin,
    covariance_enu_to_ned,
    enu_to_geodetic,
    enu_to_ned,
    geodetic_to_enu,
    ned_to_enu,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
)
from planner.models import radar_measurement
from planner.target_ukf import MEAS_ANGLE_IDX
from planner.unscented import residuals

pytestmark = pytest.mark.unit


def test_enu_ned_round_trip_and_axes() -> None:
    rng = np.random.default_rng(0)
    v = rng.normal(size=(50, 3)) * 100
    np.testing.assert_allclose(ned_to_enu(enu_to_ned(v)), v, atol=1e-12)
    np.testing.assert_allclose(enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    p = np.diag([1.0, 4.0, 9.0])
    np.testing.assert_allclose(covariance_enu_to_ned(p), np.diag([4.0, 1.0, 9.0]))


def test_yaw_conventions() -> None:
    # east in ENU (0) is 90° clockwise from north in NED; north (π/2 ENU) is 0 in NED
    assert float(yaw_enu_to_ned(0.0)) == pytest.approx(math.pi / 2)
    assert float(yaw_enu_to_ned(math.pi / 2)) == pytest.approx(0.0)
    a = np.linspace(-3.1, 3.1, 41)
    np.testing.assert_allclose(wrap_angle(yaw_ned_to_enu(yaw_enu_to_ned(a)) - a), 0.0, atol=1e-12)


def test_geodetic_origin_equals_pymap3d() -> None:
    """The one-point map of the emulators' GLOBAL_POSITION_INT against pymap3d, within
    200 km of origins from the equator to 80°, below and above the ellipsoid, and at a pole."""
    rng = np.random.default_rng(11)
    for lat0, lon0, h0 in ((0.0, 0.0, 0.0), (47.397742, 8.545594, 488.0), (-33.9, 151.2, 40.0),
                           (80.0, -120.0, 1500.0)):
        origin = GeodeticOrigin(lat0, lon0, h0)
        for enu in rng.uniform([-2e5, -2e5, -600.0], [2e5, 2e5, 5000.0], size=(50, 3)):
            got = origin.to_geodetic(enu)
            expect = pymap3d.enu2geodetic(*enu, lat0, lon0, h0)
            np.testing.assert_allclose(got[:2], expect[:2], rtol=0, atol=1e-11)
            assert got[2] == pytest.approx(float(expect[2]), abs=1e-6)
    for up in (0.0, 300.0):  # on the polar axis itself
        got = GeodeticOrigin(90.0, 0.0, 0.0).to_geodetic([0.0, 0.0, up])
        expect = pymap3d.enu2geodetic(0.0, 0.0, up, 90.0, 0.0, 0.0)
        assert got[0] == pytest.approx(90.0) and got[2] == pytest.approx(float(expect[2]), abs=1e-6)


def test_geodetic_round_trip_against_pymap3d() -> None:
    origin = (47.397742, 8.545594, 488.0)
    enu = np.array([3600.0, 800.0, 300.0])
    lat, lon, alt = enu_to_geodetic(enu, *origin)
    expect = pymap3d.enu2geodetic(*enu, *origin)
    assert (lat, lon, alt) == pytest.approx(tuple(float(x) for x in expect), abs=1e-9)
    np.testing.assert_allclose(geodetic_to_enu(lat, lon, alt, *origin), enu, atol=1e-6)
    # the NED path agrees with pymap3d's own ned2geodetic
    ned = enu_to_ned(enu)
    expect_ned = pymap3d.ned2geodetic(*ned, *origin)
    assert (lat, lon, alt) == pytest.approx(tuple(float(x) for x in expect_ned), abs=1e-9)


def test_wrap_angle_interval() -> None:
    a = np.array([-math.pi, math.pi, 3 * math.pi, -3 * math.pi + 1e-9, 0.0, 7.0])
    w = wrap_angle(a)
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    assert float(wrap_angle(-math.pi)) == pytest.approx(math.pi)


def test_azimuth_residual_across_pi() -> None:
    # a UAV east of the target looks west: azimuth near ±π depending on the noise side
    uav = np.array([100.0, 0.0, 300.0, 0.0, 0.0])
    z_above = radar_measurement(uav, [0.0, 0.5])
    z_below = radar_measurement(uav, [0.0, -0.5])
    assert z_above[1] > 3.1 and z_below[1] < -3.1  # they straddle the ±π cut
    d = residuals(z_above[None, :], z_below, MEAS_ANGLE_IDX)[0]
    assert abs(d[1]) < 0.02
    mean = circular_weighted_mean([z_above[1], z_below[1]], [0.5, 0.5], z_above[1])
    assert abs(abs(mean) - math.pi) < 1e-3


@pytest.mark.parametrize("path", sorted(SCENARIO_DIR.glob("*.toml")), ids=lambda p: p.stem)
def test_every_shipped_scenario_loads(path: Path) -> None:
    s = load_scenario(path)
    assert len(s.uavs) >= 1 and s.scenario.duration_s > 0


def test_shipped_scenarios_cover_the_paper() -> None:
    names = {p.stem for p in SCENARIO_DIR.glob("*.toml")}
    assert {"paper", "paper_obstacles", "case1", "case2", "case3", "case4"} <= names
    assert len(load_scenario(SCENARIO_DIR / "paper_obstacles.toml").obstacles) == 3
    case3 = load_scenario(SCENARIO_DIR / "case3.toml").formation
    assert case3.mode == "fixed" and case3.alpha_rad == pytest.approx(math.pi / 2)


def _paper_dict() -> dict[str, object]:
    import tomllib

    return tomllib.loads((SCENARIO_DIR / "paper.toml").read_text())


@pytest.mark.parametrize(
    ("mutate", "expect"),
    [
        (lambda d: d["radar"].update(hfov_rad=-1.0), "radar.hfov_rad"),
        (lambda d: d["airframe"].update(speed_min_mps=50.0), "airframe"),
        (lambda d: d["formation"].update(mode="spiral"), "formation.mode"),
        (lambda d: d["formation"].update(range_min_m=200.0), "range_min_m"),
        (lambda d: d["radar"].update(rnage_var_m2=1.0), "radar.rnage_var_m2"),
        (lambda d: d.update(uavs=[]), "uavs"),
        (lambda d: d["uavs"][0].update(initial_position_m=[0.0, "x", 1.0]),
         "uavs.0.initial_position_m"),
        (lambda d: d["radar"].update(max_range_m=float("nan")), "radar.max_range_m"),
    ],
    ids=["negative-hfov", "speed-range", "bad-mode", "range-bounds", "typo", "no-uavs",
         "bad-position", "nan"],
)
def test_malformed_scenario_names_the_field(mutate, expect) -> None:  # type: ignore[no-untyped-def]
    d = _paper_dict()
    mutate(d)
    with pytest.raises(ScenarioError) as err:
        parse_scenario(d, "test.toml")
    assert expect in str(err.value)
    assert "test.toml" in str(err.value)


def test_unreadable_and_invalid_toml(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario\nname = 1")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(bad)


def test_overrides_apply_and_are_validated() -> None:
    s = load_scenario(SCENARIO_DIR / "paper.toml")
    t = with_overrides(s, ["navigation.sigma_pitch_rad=0.0044", "formation.mode=fixed",
                           'scenario.name="half"', "radar.max_range_m = 800"])
    assert t.navigation.sigma_pitch_rad == 0.0044 and t.formation.mode == "fixed"
    assert t.scenario.name == "half" and t.radar.max_range_m == 800.0
    assert t.navigation.sigma_yaw_rad == s.navigation.sigma_yaw_rad  # the rest unchanged
    for bad, says in (("navigation.sigma_pitch_rad=-1", "navigation.sigma_pitch_rad"),
                      ("formation.bogus=1", "formation.bogus"), ("nav.x=1", "no section 'nav'"),
                      ("navigation", "section.field=value"), ("formation.mode=diagonal",
                                                               "formation.mode")):
        with pytest.raises(ScenarioError, match=says):
            with_overrides(s, [bad])
    assert s.navigation.sigma_pitch_rad == pytest.approx(math.radians(0.5))  # not modified



@pytest.mark.parametrize("path", sorted(SCENARIO_DIR.glob("*.toml")), ids=lambda p: p.stem)
def test_scenario_written_as_toml_reads_back_equal(path: Path) -> None:
    import tomllib

    s = load_scenario(path)
    assert parse_scenario(tomllib.loads(scenario_to_toml(s))) == s
    # the description is free text (a name is an identifier): quotes must survive the TOML
    changed = with_overrides(s, ["scenario.description=\"a \\\"quoted\\\" text\"",
                                 "radar.max_range_m=750.5"])
    assert parse_scenario(tomllib.loads(scenario_to_toml(changed))) == changed
