"""A swarm too large for its slots to keep the separation at one height flies in height
layers (planner.formation.stacked_altitudes, gcs.pipeline.TrackingPipeline._stack)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.config import load_scenario
from planner.formation import LAYER_SPACING, slot_offsets, stacked_altitudes

pytestmark = pytest.mark.unit

SC = load_scenario("scenarios/paper.toml")
BAND = (240.0, 360.0)


def _chord_m(count: int, k: int) -> float:
    """Two slots ``k`` places apart on the paper's widest arc (α at the HFOV margin, R = 100 m)."""
    f, r = SC.formation, SC.radar
    alpha = min(0.5 * r.hfov_rad - f.hfov_margin_rad,
                math.asin(0.5 * (f.comm_radius_m - f.comm_margin_m) / f.range_max_m))
    return 2 * f.range_max_m * math.sin(k * alpha / (count - 1))


def test_six_uavs_at_one_height_fly_two_layers() -> None:
    """Six on the paper's arc stand 16.1 m apart (d_req = 20 m): two layers 25 m apart about
    the swarm's height, neighbours along the arc in different layers, one layer's neighbours
    (two places apart, 31.9 m) ≥ 1.25 d_req apart; every pair then ≥ d_req apart in 3-D."""
    f = SC.formation
    d_req = f.separation_min_m + f.separation_margin_m
    assert _chord_m(6, 1) == pytest.approx(16.1, abs=0.05) and _chord_m(6, 1) < d_req
    assert _chord_m(6, 2) >= LAYER_SPACING * d_req
    heights = stacked_altitudes(np.full(6, 300.0), f, SC.radar, BAND)
    assert heights is not None
    assert sorted(set(heights.tolist())) == [287.5, 312.5]
    place = np.rint((slot_offsets(6) + 1.0) * 5 / 2).astype(int)
    by_place = heights[np.argsort(place)]
    np.testing.assert_allclose(np.abs(np.diff(by_place)), LAYER_SPACING * d_req)
    for i in range(6):
        for j in range(i + 1, 6):
            chord = _chord_m(6, abs(int(place[i] - place[j])))
            assert math.hypot(chord, heights[i] - heights[j]) >= d_req


def test_a_swarm_that_fits_or_is_stacked_already_keeps_its_heights() -> None:
    """The paper's three (40 m apart on the widest arc), four at one height (26.8 m), and six
    already in two layers: None. A band too narrow for the stack: None (the optimiser's
    infeasibility stays reported); a stack near the band's top is moved down into it."""
    f = SC.formation
    assert stacked_altitudes(np.array([300.0, 301.0, 302.0]), f, SC.radar, BAND) is None
    assert stacked_altitudes(np.full(4, 300.0), f, SC.radar, BAND) is None
    two = stacked_altitudes(np.full(6, 300.0), f, SC.radar, BAND)
    assert two is not None and stacked_altitudes(two, f, SC.radar, BAND) is None
    assert stacked_altitudes(np.full(6, 300.0), f, SC.radar, (290.0, 310.0)) is None
    high = stacked_altitudes(np.full(6, 355.0), f, SC.radar, BAND)
    assert high is not None and float(np.max(high)) == 360.0 and float(np.min(high)) == 335.0
