"""The altitude envelope: a last check on every commanded input, whatever the estimate does;
and the references' clamps into the envelope and out of the obstacles' margins.

Band ``[lo, hi]`` = the scenario's ``[envelope]`` limits, each ``margin_m`` inside. With the
belief's altitude ``z``, pitch ``φ``, the flown speed ``V`` and the commanded pitch rate
``q``, the altitude after ``T`` = ``horizon_s`` if the command were kept is

    φ_T = clip(φ + q T, ±φ_max),    z_T = z + V T sin((φ + φ_T) / 2)

If ``z`` and ``z_T`` are both in the band the command stands. Otherwise the pitch rate is the
one that turns ``φ`` towards

    φ* = asin(clip((z_b − z) / (τ_z V), ±sin φ_max)),    z_b = clip(z, lo, hi)

in ``τ_φ``, within the airframe's pitch-rate limit: inside the band it levels off
(``z_b = z``), outside it flies back in. The speed and the yaw rate are never changed.

The geofence (an inclusion polygon) keeps the references too: a reference outside it, or
nearer its boundary than ``margin_m``, moves to ``q + margin_m · n``, ``q`` the nearest
boundary point and ``n`` the unit vector from the boundary inwards (:func:`inside_fence`).
"""

from __future__ import annotations

import math

import numpy as np

from planner.angles import FloatArray
from planner.config import AirframeConfig, Scenario

HORIZON_S = 3.0
TAU_ALTITUDE_S = 4.0
TAU_PITCH_S = 0.5


def altitude_band(scenario: Scenario) -> tuple[float, float]:
    """``(lo, hi)`` in metres: the envelope's limits, each ``margin_m`` inside."""
    env = scenario.envelope
    alts = [u.initial_position_m[2] for u in scenario.uavs]
    lo = env.altitude_min_m if env.altitude_min_m is not None else min(alts) - env.default_band_m
    hi = env.altitude_max_m if env.altitude_max_m is not None else max(alts) + env.default_band_m
    return lo + env.margin_m, hi - env.margin_m


def guard_pitch_rate(z_m: float, pitch_rad: float, speed_mps: float, pitch_rate_radps: float,
                     band: tuple[float, float], airframe: AirframeConfig) -> float:
    """The commanded pitch rate, or the one that keeps the altitude in ``band`` (see above)."""
    lo, hi = band
    lim = airframe.pitch_limit_rad
    v = max(speed_mps, 1e-3)
    pitch_t = min(max(pitch_rad + pitch_rate_radps * HORIZON_S, -lim), lim)
    z_t = z_m + v * HORIZON_S * math.sin(0.5 * (pitch_rad + pitch_t))
    if lo <= z_m <= hi and lo <= z_t <= hi:
        return pitch_rate_radps
    z_b = min(max(z_m, lo), hi)
    s = (z_b - z_m) / (TAU_ALTITUDE_S * v)
    target = math.asin(min(max(s, -math.sin(lim)), math.sin(lim)))
    rate = (target - pitch_rad) / TAU_PITCH_S
    q_max = airframe.pitch_rate_limit_radps
    return min(max(rate, -q_max), q_max)


def inside_polygon(xy: FloatArray, polygon: FloatArray) -> np.ndarray:
    """Whether each point ``xy [..., 2]`` lies inside ``polygon [N, 2]`` (even-odd rule, a ray
    along +x; NaN points are outside): ``[...]`` bool."""
    p = np.asarray(xy, dtype=float)
    poly = np.asarray(polygon, dtype=float)
    x, y = p[..., 0], p[..., 1]
    inside = np.zeros(x.shape, dtype=bool)
    for (x1, y1), (x2, y2) in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        if y1 == y2:
            continue
        with np.errstate(invalid="ignore"):
            crosses = ((y1 > y) != (y2 > y)) & (x < x1 + (y - y1) * (x2 - x1) / (y2 - y1))
        inside ^= crosses
    return inside


def clear_of_obstacles(xy: FloatArray, obstacles: list[tuple[float, float, float]],
                       clearance_m: float) -> FloatArray:
    """``xy [..., 2]`` with each point inside an obstacle's disk of radius ``r + clearance_m``
    moved radially out to its edge (``obstacles``: ``(x, y, r)``; twice over, so that a point
    pushed from one disk into a second's usually comes out of both — not guaranteed where
    margins overlap or chain; the barrier and the guard remain). Only ``x, y`` move.

    The references' clamp: a formation that does not fit (the stress gap) leaves a slot in an
    obstacle's margin, and CILQG's barrier at ``r + obstacle_clearance_m`` is soft — a
    reference 20 m inside pulls against it with ``w d²`` and wins by 1–2 m (clearance 4.4 m
    with the 10 m margin, issue 16 allows 5). Out of the margin, the pull and the barrier
    agree."""
    out = np.array(xy, dtype=float, copy=True)
    for _ in range(2):
        for ox, oy, r in obstacles:
            d = out - np.array([ox, oy])
            dist = np.hypot(d[..., 0], d[..., 1])
            edge = r + clearance_m
            inside = dist < edge
            if not np.any(inside):
                continue
            unit = np.where(dist[..., None] > 1e-9, d / np.maximum(dist, 1e-9)[..., None],
                            np.array([1.0, 0.0]))
            out[inside] = np.array([ox, oy]) + unit[inside] * edge
    return out



def _edges(polygon: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``(a, ab, inward)``, each ``[E, 2]``: the edges' starts, vectors and inward unit
    normals (the interior is on the left of a counter-clockwise polygon)."""
    a = polygon
    ab = np.roll(polygon, -1, axis=0) - a
    length = np.maximum(np.hypot(ab[:, 0], ab[:, 1]), 1e-12)
    left = np.stack([-ab[:, 1], ab[:, 0]], axis=1) / length[:, None]
    area2 = float(np.sum(a[:, 0] * np.roll(a[:, 1], -1) - np.roll(a[:, 0], -1) * a[:, 1]))
    return a, ab, left if area2 > 0.0 else -left


def _nearest_boundary(p: FloatArray, polygon: FloatArray) -> tuple[FloatArray, FloatArray,
                                                                     np.ndarray]:
    """Each point's ``p [K, 2]`` nearest boundary point of ``polygon [E, 2]`` ``[K, 2]``, its
    distance ``[K]`` and the edge it lies on ``[K]``."""
    a, ab, _ = _edges(polygon)
    length2 = np.maximum(np.sum(ab * ab, axis=1), 1e-24)
    t = np.clip(np.einsum("ked,ed->ke", p[:, None, :] - a[None], ab) / length2, 0.0, 1.0)
    q = a[None] + t[..., None] * ab[None]  # [K, E, 2]
    d2 = np.sum((p[:, None, :] - q) ** 2, axis=2)
    e = np.argmin(d2, axis=1)
    rows = np.arange(len(p))
    return q[rows, e], np.sqrt(d2[rows, e]), e


def boundary_distance(p: FloatArray, polygon: FloatArray) -> FloatArray:
    """Each point's ``p [K, 2]`` distance to the boundary of ``polygon [E, 2]``: ``[K]``."""
    return _nearest_boundary(p, polygon)[1]


def inside_fence(xy: FloatArray, polygon: FloatArray, margin_m: float) -> tuple[FloatArray,
                                                                               np.ndarray]:
    """``xy [..., 2]`` moved to the nearest point at least ``margin_m`` inside the inclusion
    ``polygon [E, 2]`` where it is not already there, and which points moved ``[...]``.

    The nearest such point lies on the boundary of the shrunk fence: an edge moved
    ``margin_m`` inwards (the foot of the point on it), a corner where two moved edges meet,
    or an arc of radius ``margin_m`` about a reflex vertex. Every such candidate is tried and
    the nearest that is inside and ``margin_m`` from every edge kept; a fence with no room
    (narrower than ``2 margin_m`` everywhere near) leaves the point where it is: the
    emulators' fence stays the last line."""
    pts = np.array(xy, dtype=float, copy=True)
    shape = pts.shape
    p = pts.reshape(-1, 2)
    poly = np.asarray(polygon, dtype=float)
    finite = np.all(np.isfinite(p), axis=1)
    bad = np.zeros(len(p), dtype=bool)
    bad[finite] = ~inside_polygon(p[finite], poly) | (boundary_distance(p[finite], poly)
                                                      < margin_m - 1e-9)
    if not bad.any():
        return pts, bad.reshape(shape[:-1])
    x = p[bad]
    a, ab, inward = _edges(poly)
    a_in = a + margin_m * inward  # the moved edges: a_in + t ab, t in [0, 1] (and beyond)
    length2 = np.maximum(np.sum(ab * ab, axis=1), 1e-24)
    t = np.einsum("ked,ed->ke", x[:, None, :] - a_in[None], ab) / length2
    feet = a_in[None] + t[..., None] * ab[None]  # [K, E, 2]
    # where the moved edge e-1 meets the moved edge e: a_in[e] + s ab[e]
    prev_a, prev_ab = np.roll(a_in, 1, axis=0), np.roll(ab, 1, axis=0)
    cross = prev_ab[:, 0] * ab[:, 1] - prev_ab[:, 1] * ab[:, 0]
    w = a_in - prev_a
    s = np.where(np.abs(cross) > 1e-12,
                 (w[:, 0] * prev_ab[:, 1] - w[:, 1] * prev_ab[:, 0])
                 / np.where(np.abs(cross) > 1e-12, cross, 1.0), 0.0)
    corners = np.broadcast_to(a_in + s[:, None] * ab, (len(x), len(a), 2))
    away = x[:, None, :] - a[None]
    norm = np.maximum(np.hypot(away[..., 0], away[..., 1]), 1e-12)[..., None]
    arcs = a[None] + margin_m * away / norm
    cand = np.concatenate([feet, corners, arcs], axis=1)  # [K, 3E, 2]
    flat = cand.reshape(-1, 2)
    ok = (inside_polygon(flat, poly)
          & (boundary_distance(flat, poly) >= margin_m * (1.0 - 1e-9) - 1e-9))
    ok = ok.reshape(cand.shape[:2])
    dist2 = np.where(ok, np.sum((cand - x[:, None, :]) ** 2, axis=2), np.inf)
    best = np.argmin(dist2, axis=1)
    has = np.isfinite(dist2[np.arange(len(x)), best])
    x[has] = cand[np.arange(len(x)), best][has]
    p[np.flatnonzero(bad)] = x
    bad[np.flatnonzero(bad)[~has]] = False
    return p.reshape(shape), bad.reshape(shape[:-1])


#: the geofence slot's point lies this far outside the fence (m): the row is the tangent
#: half-plane to |Δ|² / 2D, 0.0125 m at 50 m along the boundary
FENCE_FAR_M = 1.0e5
#: an unused slot's point, planner.tracking_problem.FAR_AWAY_M (not imported: the emulators
#: import this module, and the problem brings CasADi)
UNUSED_SLOT_M = 1.0e7


def fence_slots(positions: FloatArray, polygon: FloatArray, clearance_m: float) -> FloatArray:
    """CILQG's geofence slot for each position ``positions [..., 3]`` (the UAVs' predicted
    paths on the solver's grid): ``[..., 4]``, a point and the distance to keep from it.

    With ``q`` the position's nearest boundary point of ``polygon [E, 2]`` and ``n`` the unit
    normal into the fence there (from ``q`` to an inside position, from an outside one to
    ``q``; on the boundary, the edge's), the point ``q − D n`` at the position's height and
    the distance ``D + clearance_m`` (``D`` = ``FENCE_FAR_M``). The tracking problem's row
    ``D + c − ‖p − (q − D n)‖ ≤ 0`` (:mod:`planner.tracking_problem`) is then
    ``c − nᵀ(p − q) ≤ 0`` to ``|Δ|² / 2D`` for ``p`` moved ``Δ`` along the tangent: the
    half-plane ``c`` inside the fence's tangent at ``q``, taken afresh at every stage and step
    (at a reflex vertex the tangent is the one square to the way from it). A position that is
    not finite gets an unused slot (far away, distance 0), as a missing neighbour does."""
    pos = np.asarray(positions, dtype=float)
    p = pos.reshape(-1, pos.shape[-1])
    finite = np.all(np.isfinite(p[:, :3]), axis=1)
    xy = np.where(finite[:, None], p[:, :2], 0.0)
    poly = np.asarray(polygon, dtype=float)
    inward = _edges(poly)[2]
    foot, dist, e = _nearest_boundary(xy, poly)
    away = xy - foot
    sign = np.where(inside_polygon(xy, polygon), 1.0, -1.0)
    normal = np.where((dist > 1e-6)[:, None],
                      sign[:, None] * away / np.maximum(dist, 1e-12)[:, None], inward[e])
    out = np.empty((len(p), 4))
    out[:, :2] = foot - FENCE_FAR_M * normal
    out[:, 2] = p[:, 2]
    out[:, 3] = FENCE_FAR_M + clearance_m
    out[~finite] = (UNUSED_SLOT_M, UNUSED_SLOT_M, UNUSED_SLOT_M, 0.0)
    return out.reshape(*pos.shape[:-1], 4)
