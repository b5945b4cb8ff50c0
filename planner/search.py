"""Searching for a target the swarm has no track of: where, and the pattern the beams sweep
(docs/design.md#search).

The region is a disc: centre ``c`` and radius ``r = SEARCH_SIGMAS · σ`` — the cue's (the
operator's or the scenario's ``[target] cue_xy_m``, ``cue_sigma_m``) before a first track,
the lost track's predicted position and its position uncertainty when a track is lost,
``σ = √λ_max(P_xy)``.

The pattern is the standoff orbit of a target at rest at ``c`` (:func:`planner.standoff.
plan_orbit`: the UAVs evenly spaced on one counter-clockwise circle within the link and
separation limits), flown as fast as the airframe can turn on it (:func:`search_orbit`). The
radar looks to the left, into the circle, so over one revolution each beam's wedge
(half-angle ``HFOV/2``, ground reach ``g = √(ρ_max² − h²)``) passes over every point within
``g − R`` of the centre;
with ``I`` UAVs a point waits at most ``2π R / (I W)`` for the next beam. A region wider than
that reach is swept point by point: the orbit's centre steps over a triangular lattice that
covers the disc with discs of ``SEARCH_OVERLAP (g − R)``, from the middle outwards, one
revolution per point, and starts again from the centre once the disc is covered.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from planner.angles import FloatArray
from planner.config import AirframeConfig, FormationConfig, ObstacleConfig, RadarConfig
from planner.standoff import SPEED_MARGIN_MPS, TURN_FRACTION, OrbitPlan, plan_orbit

SEARCH_SIGMAS = 3.0
SEARCH_OVERLAP = 0.9
# a lost track whose predicted position is this certain is followed in formation, not searched
FOLLOW_SIGMA_M = 30.0


@dataclass(frozen=True)
class SearchRegion:
    """Where the target may be: a disc of ``radius_m`` about ``centre_xy_m [2]``."""

    centre_xy_m: FloatArray
    radius_m: float

    @classmethod
    def of(cls, centre_xy_m: FloatArray, sigma_m: float) -> SearchRegion:
        return cls(np.asarray(centre_xy_m, dtype=float).copy(), SEARCH_SIGMAS * float(sigma_m))


def ground_reach_m(radar: RadarConfig, altitude_m: float) -> float:
    """How far from the UAV, on the ground, its radar sees: ``√(ρ_max² − h²)`` (0 above it)."""
    return math.sqrt(max(radar.max_range_m**2 - altitude_m**2, 0.0))


def sweep_centres(region: SearchRegion, orbit_radius_m: float, reach_m: float) -> FloatArray:
    """The orbit centres ``[K, 2]`` that sweep ``region`` (module docstring): the centre
    alone when one orbit reaches the whole disc."""
    cover = max(reach_m - orbit_radius_m, 1.0)
    if region.radius_m <= cover:
        return region.centre_xy_m[None, :].copy()
    # a triangular lattice of spacing a covers the plane with discs of radius a / √3: with
    # a = √3 · SEARCH_OVERLAP · (g − R) every point lies in some orbit's reach
    a = math.sqrt(3.0) * SEARCH_OVERLAP * cover
    n = int(math.ceil((region.radius_m + cover) / a)) + 1
    i, j = np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1))
    lattice = np.stack([a * (i + 0.5 * j), a * (math.sqrt(3.0) / 2) * j], axis=-1).reshape(-1, 2)
    rho = np.hypot(*lattice.T)
    keep = rho < region.radius_m + cover
    # from the middle outwards, each ring counter-clockwise
    order = np.lexsort((np.arctan2(lattice[keep, 1], lattice[keep, 0]), np.round(rho[keep], 3)))
    out: FloatArray = region.centre_xy_m + lattice[keep][order]
    return out


def revolution_s(orbit_radius_m: float, orbit_speed_mps: float) -> float:
    """One revolution of the search orbit."""
    return 2 * math.pi * orbit_radius_m / max(orbit_speed_mps, 1e-6)


def sweep_centre(region: SearchRegion, started_s: float, t_s: float, orbit_radius_m: float,
                 orbit_speed_mps: float, reach_m: float) -> FloatArray:
    """The orbit centre ``[2]`` at ``t_s`` of a sweep of ``region`` begun at ``started_s``:
    one revolution at each of :func:`sweep_centres`, in turn, then again."""
    centres = sweep_centres(region, orbit_radius_m, reach_m)
    k = int((t_s - started_s) // revolution_s(orbit_radius_m, orbit_speed_mps))
    return np.asarray(centres[k % len(centres)], dtype=float).copy()


def search_orbit(centre_xy_m: FloatArray, positions_xy: FloatArray, altitudes_m: FloatArray,
                 t_s: float, airframe: AirframeConfig, formation: FormationConfig,
                 radar: RadarConfig, obstacles: list[ObstacleConfig]) -> OrbitPlan:
    """The search orbit about ``centre_xy_m``: the standoff orbit of a target at rest there,
    flown as fast as its radius lets the airframe turn (``W = f β̇_max R`` within the speed
    limits): the beams sweep at the airframe's limits."""
    at_rest = np.array([centre_xy_m[0], centre_xy_m[1], 0.0, 0.0, 0.0])
    plan = plan_orbit(at_rest, positions_xy, altitudes_m, t_s, airframe, formation, radar,
                      obstacles, 0.0)
    speed = float(np.clip(TURN_FRACTION * airframe.yaw_rate_limit_radps * plan.radius_m,
                          airframe.speed_min_mps + SPEED_MARGIN_MPS, airframe.speed_max_mps))
    return replace(plan, rate_radps=speed / plan.radius_m)
