"""Standoff tracking: coordinated circular orbits about a target too slow for the abeam
formation (docs/design.md#standoff; after Frew, Lawrence and Morris, "Coordinated standoff
tracking of moving targets using Lyapunov guidance vector fields", JGCD 2008, and the
phase-keeping that followed: the UAVs share one orbit, spaced ``2π/I`` in phase).

A fixed wing cannot fly slower than ``V_min``, so an abeam slot cannot be held beside a target
slower than that. Below ``V_min + enter_margin`` (estimated target speed ``V_t``) the swarm
orbits the target estimate counter-clockwise, so the side-looking radar (mounted to the left)
looks inward; once above ``V_min + exit_margin`` for ``EXIT_DWELL_S`` it returns to the
abeam formation. Both ways the speed must stay past its margin for a dwell (``ENTER_DWELL_S``
going in): the estimate of a 12 m/s target, inside the band, crossed the exit margin for a
moment and the swarm left its orbit for slots it then had to assemble to, the target out of
every field of view for 5 s; and it dipped under the entry margin for 0.3 s and the swarm
orbited a moving target for 188 s, an orbit wider than the link (the abeam slots flyable).
An orbit that breaks a constraint is left nearer the entry margin, from ``V_min +
INFEASIBLE_EXIT_MARGIN_MPS`` (:func:`exit_margin_mps`): a dip of 0.5 s after a track's start
still put a swarm on such an orbit about a 12 m/s target, for 196 of 200 s.
UAV ``i`` (slot ``k_i``) at time ``t``:

.. math::
    ψ_i = ψ_0 + Ω (t − t_0) + 2π k_i / I,\\qquad
    p_i = x̂_{xy}(t) + R [\\cos ψ_i, \\sin ψ_i],\\qquad
    v_i = V_t [\\cos θ̂, \\sin θ̂] + Ω R [−\\sin ψ_i, \\cos ψ_i]

with reference heading ``atan2(v_i)``, speed ``|v_i|`` and turn rate its heading's rate. Its
ground speed lies in ``[W − V_t, W + V_t]`` (``W = ΩR``), so ``W ≥ V_min + V_t + margin``
(and ``W + V_t ≤ V_max``); its turn rate peaks on the slow side at ``Ω W / (W − V_t)``, so
``R ≥ W² / (f β̇_max (W − V_t))`` (``f`` = TURN_FRACTION), least at ``W = 2 V_t``: ``W`` is
the larger of the two. A moving target needs a wide orbit (8 m/s with the paper's airframe:
91 m, an even spread's chords 158 m beyond its 100 m link); then the UAVs fly a compact arc
of the orbit instead (below), else the link is the constraint reported broken.
The radius maximises the position Fisher information (the abeam formation's criterion:
range, azimuth and elevation of every UAV about the target, ``log det Σ Hᵀ Σ_n⁻¹ H``) over
the radii that keep every pair within the communication radius (widest chord
``2R sin(π ⌊I/2⌋ / I)``), neighbours ``d_sep + margin`` apart (chord ``2R sin(π/I)``),
at least ``range_min``, the turn-rate bound above, and the whole circle clear of every
obstacle's margin; when none fits, the plan is the nearest one and names what it breaks.
**Compact arcs.** Where no radius the turn bound allows keeps an even spread within the link
``L`` (comm_radius less its margin), the slots close up into an arc whose outer pair is at the
link, ``Δψ = 2 asin(L / 2R) / (I − 1)`` (:func:`arc_spacing`; three UAVs at 100 m: 0.50 rad,
the abeam formation's own shape), the radius the most informative of those whose neighbours
stay ``d_sep + margin`` apart (:func:`plan_orbit`'s ``arc``). The courses crab off the orbit's
tangent by up to ``asin(V_t / W)``, and so do the side-looking radars off the target; on an
arc they crab alike and lose the target together, so an arc is flown only while that crab
stays inside the HFOV's half-width (:func:`arc_keeps_view`: below about 11 m/s with the
paper's airframe; at 12 m/s, ``W = 2 V_t``, the crab is the half-width itself and all three
UAVs lost the target a fifth of every revolution). Each change between the even spread and an
arc re-phases the slots by up to ``2π/I − Δψ``, so the station (``gcs/pipeline.py``) takes one
only on entering the orbit, or after the target's speed has asked for it for
``ARC_DWELL_S`` (a parked target's estimate spiked to 7 m/s for 3 s), never while the fence
holds the swarm, and leaves it once the even spread fits with ``ARC_HYSTERESIS_M`` to spare.
The speed the radius is planned for is the target's recent top speed (a memory decaying over
``SPEED_MEMORY_S``), so a target that stops does not shrink the orbit it will need again
when it drives off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.angles import FloatArray, wrap_angle
from planner.config import AirframeConfig, FormationConfig, ObstacleConfig, RadarConfig
from planner.obstacle_guard import in_the_way

ENTER_MARGIN_MPS = 1.0
EXIT_MARGIN_MPS = 3.0
#: an orbit that breaks a constraint (an even spread wider than the link where no arc keeps
#: the view) is left from ``V_min`` plus this, 0.5 m/s above the entry margin, where the
#: abeam slots are flyable (stress slow_12, seed 7: an estimate under the entry margin for
#: 0.5 s just after the track's start, then 196 s about a 12 m/s target on an orbit beyond
#: the link)
INFEASIBLE_EXIT_MARGIN_MPS = 1.5
ENTER_DWELL_S = 0.5
EXIT_DWELL_S = 3.0
DWELL_TOLERANCE_S = 1e-6  # a sum of steps, e.g. 10 × 0.05 s, may fall short by round-off
SPEED_MARGIN_MPS = 1.0
TURN_FRACTION = 0.9
RADIUS_GRID = 41
PHASE_LEAD_MAX_RAD = 0.35
SPEED_MEMORY_S = 60.0
# an orbit changes from the even spread to a compact arc once the target's speed has asked
# for the arc this long (s), and back once the even spread fits with this much radius to
# spare (m)
ARC_DWELL_S = 10.0
ARC_HYSTERESIS_M = 5.0
# an arc's crab stays this far inside the field of view's half-width (rad)
ARC_VIEW_MARGIN_RAD = 0.01


@dataclass(frozen=True)
class OrbitPlan:
    """One standoff episode: radius, rate, the phase of slot 0 at ``t0_s``, the UAVs' slots."""

    radius_m: float
    rate_radps: float
    phase0_rad: float
    t0_s: float
    slots: tuple[int, ...]  # slot of the UAV at each position of the formation's id order
    feasible: bool
    violations: tuple[str, ...] = ()
    spacing_rad: float | None = None  # Δψ of a compact arc; None: the even spread, 2π / I

    def spacing(self, count: int) -> float:
        """``Δψ`` for ``count`` UAVs."""
        return 2 * math.pi / count if self.spacing_rad is None else self.spacing_rad

    def phases(self, t_s: float, count: int) -> FloatArray:
        """``ψ_i(t)`` ``[count]`` in the formation's id order."""
        k = np.asarray(self.slots, dtype=float)
        step = 2 * math.pi * k / count if self.spacing_rad is None else self.spacing_rad * k
        return wrap_angle(self.phase0_rad + self.rate_radps * (t_s - self.t0_s) + step)

    def retimed(self, t_s: float, other: OrbitPlan) -> OrbitPlan:
        """``other``'s radius, rate, spacing and feasibility from ``t_s`` on, the phases
        continuing this plan's (the slots stay where they are)."""
        phase0 = float(wrap_angle(self.phase0_rad + self.rate_radps * (t_s - self.t0_s)))
        return OrbitPlan(other.radius_m, other.rate_radps, phase0, t_s, self.slots,
                         other.feasible, other.violations, other.spacing_rad)


def exit_margin_mps(orbit_feasible: bool) -> float:
    """The speed over ``V_min`` from which an orbit is left: ``EXIT_MARGIN_MPS``, or
    ``INFEASIBLE_EXIT_MARGIN_MPS`` for an orbit that breaks a constraint."""
    return EXIT_MARGIN_MPS if orbit_feasible else INFEASIBLE_EXIT_MARGIN_MPS


def standoff_wanted(target_speed_mps: float, active: bool, airframe: AirframeConfig,
                    past_margin_s: float | None = None, orbit_feasible: bool = True) -> bool:
    """Whether to orbit (see the module docstring's hysteresis and dwell): ``active`` whether
    the swarm orbits now, ``past_margin_s`` how long the speed has stayed past the margin
    that would change the mode (:func:`past_margin_for`; None: the dwell has passed),
    ``orbit_feasible`` whether the orbit flown keeps its constraints (:func:`exit_margin_mps`)."""
    v = abs(float(target_speed_mps))
    dwell = ENTER_DWELL_S if not active else EXIT_DWELL_S
    waited = past_margin_s is None or past_margin_s >= dwell - DWELL_TOLERANCE_S
    if not active:
        return v < airframe.speed_min_mps + ENTER_MARGIN_MPS and waited
    return not (v >= airframe.speed_min_mps + exit_margin_mps(orbit_feasible) and waited)


def past_margin_for(previous_s: float, target_speed_mps: float, active: bool, dt_s: float,
                    airframe: AirframeConfig, step_max_s: float,
                    orbit_feasible: bool = True) -> float:
    """How long the target's speed has been past the margin that would change the mode, this
    step included (below the entry margin in the abeam formation, above the exit margin in an
    orbit, :func:`exit_margin_mps`): ``previous_s + min(dt_s, step_max_s)`` while it is, else
    0. A late step counts as one nominal step (``step_max_s``), so that one estimate after a
    stall is not a dwell. The caller starts again from 0 when the mode changes."""
    v = abs(float(target_speed_mps))
    past = (v >= airframe.speed_min_mps + exit_margin_mps(orbit_feasible) if active
            else v < airframe.speed_min_mps + ENTER_MARGIN_MPS)
    return previous_s + min(dt_s, step_max_s) if past else 0.0


def orbit_fim_logdet(radius_m: float, altitudes_m: FloatArray, radar: RadarConfig,
                     spacing_rad: float | None = None) -> float:
    """``log det`` of the position FIM of ``I`` UAVs on the orbit, ``spacing_rad`` apart in
    phase (None: evenly; any phase of the whole)."""
    spacing = None if spacing_rad is None else np.array([spacing_rad])
    return float(orbit_fim_logdets(np.array([radius_m]), altitudes_m, radar, spacing)[0])


def orbit_fim_logdets(radii_m: FloatArray, altitudes_m: FloatArray, radar: RadarConfig,
                      spacings_rad: FloatArray | None = None) -> FloatArray:
    """:func:`orbit_fim_logdet` for each radius of ``radii_m [G]`` (and spacing of
    ``spacings_rad [G]``; None: even): ``[G]``. UAV ``i`` at phase ``ψ_i`` adds
    ``w_r u uᵀ + w_t n nᵀ`` (``u``, ``n`` its radial and tangential unit vectors; ``w_r`` the
    range and elevation information, ``w_t`` the azimuth's)."""
    alt = np.asarray(altitudes_m, dtype=float)[None, :]
    r = np.asarray(radii_m, dtype=float)[:, None]
    count = alt.shape[1]
    psi = (2 * math.pi * np.arange(count) / count if spacings_rad is None
           else np.asarray(spacings_rad, dtype=float).reshape(-1, 1) * np.arange(count))
    c, s = np.cos(psi), np.sin(psi)
    r2 = r**2 + alt**2
    w_r = (r**2 / r2) / radar.range_var_m2 + (alt**2 / r2**2) / radar.angle_var_rad2  # [G, I]
    w_t = np.broadcast_to(1.0 / (r**2 * radar.angle_var_rad2), w_r.shape)
    fxx = np.sum(w_r * c * c + w_t * s * s, axis=1)
    fyy = np.sum(w_r * s * s + w_t * c * c, axis=1)
    fxy = np.sum((w_r - w_t) * c * s, axis=1)
    return np.asarray(np.log(np.maximum(fxx * fyy - fxy**2, 1e-300)))


def _clear(radius_m: float, centre_xy: FloatArray, obstacles: list[ObstacleConfig],
           margin_m: float, lowest_m: float) -> bool:
    for ob in in_the_way(obstacles, lowest_m, margin_m):
        d = float(np.hypot(*(np.asarray(ob.center_xy_m) - centre_xy)))
        if abs(d - radius_m) < ob.radius_m + margin_m:
            return False
    return True


def remembered_speed(previous_mps: float, speed_mps: float, dt_s: float) -> float:
    """The recent top speed: ``max(|V_t|, previous · exp(−Δt / SPEED_MEMORY_S))``."""
    return max(abs(float(speed_mps)), previous_mps * math.exp(-dt_s / SPEED_MEMORY_S))


def _orbit_speed(v_t: float, airframe: AirframeConfig) -> float:
    """``W = max(V_min + V_t + margin, 2 V_t)`` (the module docstring)."""
    return max(airframe.speed_min_mps + v_t + SPEED_MARGIN_MPS, 2 * v_t)


def _even_bounds(v_t: float, count: int, airframe: AirframeConfig,
                 formation: FormationConfig) -> tuple[float, float, float]:
    """``(lo_turn, lo, hi)``: the least radius the turn bound and ``range_min`` allow, the
    least an even spread's separation allows too, and the most its link allows."""
    w = _orbit_speed(v_t, airframe)
    lo_turn = max(formation.range_min_m,
                  w**2 / (TURN_FRACTION * airframe.yaw_rate_limit_radps * (w - v_t)))
    lo, hi = lo_turn, formation.range_max_m
    if count >= 2:
        widest = 2 * math.sin(math.pi * (count // 2) / count)
        nearest = 2 * math.sin(math.pi / count)
        hi = min(hi, (formation.comm_radius_m - formation.comm_margin_m) / widest)
        lo = max(lo, formation.planned_separation_m / nearest)
    return lo_turn, lo, hi


def orbit_needs_arc(target_speed_mps: float, count: int, airframe: AirframeConfig,
                    formation: FormationConfig, spare_m: float = 0.0) -> bool:
    """Whether no radius the turn bound allows keeps an even spread of ``count`` UAVs within
    the link, with ``spare_m`` of radius to spare."""
    _, lo, hi = _even_bounds(abs(float(target_speed_mps)), count, airframe, formation)
    return _breaks_link(lo, hi, count, spare_m)


def _breaks_link(lo_m: float, hi_m: float, count: int, spare_m: float) -> bool:
    """No even spread of ``count`` UAVs between ``lo_m`` and ``hi_m`` (with ``spare_m``)."""
    return count >= 2 and hi_m < lo_m + spare_m


def arc_keeps_view(target_speed_mps: float, airframe: AirframeConfig, radar: RadarConfig
                   ) -> bool:
    """Whether the crab ``asin(V_t / W)`` of an orbit about a target at this speed stays
    inside the HFOV's half-width less ``ARC_VIEW_MARGIN_RAD`` (the module docstring)."""
    v_t = abs(float(target_speed_mps))
    crab = math.asin(min(1.0, v_t / _orbit_speed(v_t, airframe)))
    return crab < radar.hfov_rad / 2 - ARC_VIEW_MARGIN_RAD


def arc_spacing(radius_m: float, count: int, link_m: float) -> float:
    """``Δψ`` of the compact arc whose outer pair is ``link_m`` apart on a circle of
    ``radius_m``, ``2 asin(L / 2R) / (I − 1)``, at most ``2π/I``."""
    if count < 2:
        return 2 * math.pi
    return min(2 * math.pi / count,
               2 * math.asin(min(1.0, link_m / (2 * radius_m))) / (count - 1))


def plan_orbit(target_mean: FloatArray, positions_xy: FloatArray, altitudes_m: FloatArray,
               t_s: float, airframe: AirframeConfig, formation: FormationConfig,
               radar: RadarConfig, obstacles: list[ObstacleConfig],
               planned_speed_mps: float | None = None, arc: bool = False,
               arc_spare_m: float = 0.0) -> OrbitPlan:
    """The orbit for the UAVs at ``positions_xy [I, 2]`` (formation id order) about the
    target estimate ``[x, y, θ, V, ω]``: the radius and rate of the module docstring, the
    slots in the order the UAVs already stand around the target, and the phase that puts
    them nearest their slots. ``planned_speed_mps``: the target speed to plan the radius for
    (default: the estimate's). ``arc``: a compact arc may be flown, where the even spread
    breaks the link by more than ``−arc_spare_m`` of radius."""
    count = len(positions_xy)
    centre = np.asarray(target_mean[:2], dtype=float)
    v_t = abs(float(target_mean[3])) if planned_speed_mps is None else planned_speed_mps
    orbit_speed = _orbit_speed(v_t, airframe)
    lo_turn, lo, hi = _even_bounds(v_t, count, airframe, formation)
    violations: list[str] = []
    lowest = float(np.min(altitudes_m))
    margin = formation.obstacle_margin_m
    radius, spacing = lo, None
    found = (_compact_arc(lo_turn, formation, count, altitudes_m, radar, centre, obstacles,
                          lowest) if arc and _breaks_link(lo, hi, count, arc_spare_m) else None)
    if found is not None:
        radius, spacing = found
    else:
        if hi < lo:
            # the link cannot hold an orbit this target's speed needs: fly the one the
            # airframe can (turn rate, separation), and say the link is broken
            violations.append("comm_radius")
            hi = lo
        grid = np.linspace(lo, max(hi, lo), RADIUS_GRID)
        fits = np.array([r for r in grid if _clear(float(r), centre, obstacles, margin,
                                                   lowest)])
        if fits.size:
            radius = float(fits[int(np.argmax(orbit_fim_logdets(fits, altitudes_m, radar)))])
        else:
            violations.append("obstacle")
    rate = orbit_speed / radius
    if rate * radius + v_t > airframe.speed_max_mps:
        violations.append("speed")
    slots, phase0 = fit_slots(np.asarray(positions_xy, dtype=float) - centre, spacing)
    return OrbitPlan(float(radius), float(rate), phase0, float(t_s), slots, not violations,
                     tuple(dict.fromkeys(violations)), spacing)


def _compact_arc(lo_m: float, formation: FormationConfig, count: int,
                 altitudes_m: FloatArray, radar: RadarConfig, centre: FloatArray,
                 obstacles: list[ObstacleConfig], lowest_m: float) -> tuple[float, float] | None:
    """The most informative ``(R, Δψ)`` of the compact arcs (:func:`arc_spacing`) with ``R``
    from ``lo_m`` to ``range_max`` whose neighbours stay ``d_sep + margin`` apart and whose
    circle is clear of the obstacles; None where none is."""
    link_m = formation.comm_radius_m - formation.comm_margin_m
    apart_m = formation.planned_separation_m
    grid = np.linspace(lo_m, max(formation.range_max_m, lo_m), RADIUS_GRID)
    spacing = np.array([arc_spacing(float(r), count, link_m) for r in grid])
    ok = (2 * grid * np.sin(spacing / 2) >= apart_m) & np.array(
        [_clear(float(r), centre, obstacles, formation.obstacle_margin_m, lowest_m)
         for r in grid])
    if not ok.any():
        return None
    best = int(np.argmax(orbit_fim_logdets(grid[ok], altitudes_m, radar, spacing[ok])))
    return float(grid[ok][best]), float(spacing[ok][best])


def fit_slots(rel_xy: FloatArray, spacing_rad: float | None = None
              ) -> tuple[tuple[int, ...], float]:
    """The UAVs' slots, in the order they stand counter-clockwise about the target
    (``rel_xy [I, 2]`` from it), and the phase of slot 0 that puts everyone nearest their
    slot (the circular mean of the offsets), for slots ``spacing_rad`` apart (None: evenly).
    On an arc the order may start at any UAV: the start that leaves the least phase error."""
    count = len(rel_xy)
    angles = np.arctan2(rel_xy[:, 1], rel_xy[:, 0])
    order = np.argsort(angles)
    rank = np.empty(count, dtype=int)
    rank[order] = np.arange(count)
    if spacing_rad is None:
        offsets = angles - 2 * math.pi * rank / count
        phase0 = float(np.arctan2(np.mean(np.sin(offsets)), np.mean(np.cos(offsets))))
        return tuple(int(k) for k in rank), phase0
    best: tuple[float, tuple[int, ...], float] | None = None
    for shift in range(count):
        slots = (rank - shift) % count
        offsets = angles - spacing_rad * slots
        mean = complex(float(np.mean(np.cos(offsets))), float(np.mean(np.sin(offsets))))
        if best is None or 1.0 - abs(mean) < best[0] - 1e-12:
            best = (1.0 - abs(mean), tuple(int(k) for k in slots),
                    math.atan2(mean.imag, mean.real))
    assert best is not None
    return best[1], best[2]


def orbit_references(track: FloatArray, t_s: float, dt_s: float, plan: OrbitPlan,
                     radius_m: float, altitudes_m: FloatArray,
                     positions_xy: FloatArray | None = None,
                     apart_m: float = 0.0) -> tuple[FloatArray, FloatArray]:
    """References over the predicted target ``track [N+1, 5]``: states ``[N+1, I, 5]`` and
    feed-forward inputs ``[N, I, 3]`` (speed, 0, turn rate) on an orbit of ``radius_m``.

    With the UAVs' ``positions_xy [I, 2]``, each reference leads the UAV's own angle about the
    target by its phase error clipped to ``±PHASE_LEAD_MAX_RAD``: a UAV far from its slot
    joins the circle where it is and closes the phase gap at the speed it has to spare,
    instead of chasing a point across the orbit. Those references are then spread
    (:func:`spread_phases`) to chords of at least ``apart_m`` (at most the slots' own
    spacing): two UAVs at one angle about the target but at different distances from it were
    led to one point of the circle (six UAVs, 30 m minimum: references 3.6 m apart, the pair
    29.47 m in truth)."""
    alt = np.asarray(altitudes_m, dtype=float)
    count = len(alt)
    steps = track.shape[0]
    states = np.zeros((steps, count, 5))
    velocity = np.zeros((steps, count, 2))
    lag = np.zeros(count)
    if positions_xy is not None:
        rel = np.asarray(positions_xy, dtype=float) - track[0, :2]
        here = np.arctan2(rel[:, 1], rel[:, 0])
        slots = plan.phases(t_s, count)
        error = wrap_angle(slots - here)
        lag = error - np.clip(error, -PHASE_LEAD_MAX_RAD, PHASE_LEAD_MAX_RAD)
        if apart_m > 0.0 and count > 1 and radius_m > 0.0:
            gap = 2.0 * math.asin(min(1.0, apart_m / (2.0 * radius_m)))
            gap = min(gap, plan.spacing(count))
            lag = slots - spread_phases(slots - lag, gap)
    for j in range(steps):
        psi = plan.phases(t_s + j * dt_s, count) - lag
        x = track[j]
        states[j, :, 0] = x[0] + radius_m * np.cos(psi)
        states[j, :, 1] = x[1] + radius_m * np.sin(psi)
        states[j, :, 2] = alt
        v_t = float(x[3]) * np.array([math.cos(float(x[2])), math.sin(float(x[2]))])
        velocity[j] = v_t + plan.rate_radps * radius_m * np.stack([-np.sin(psi), np.cos(psi)],
                                                                  axis=1)
        states[j, :, 4] = np.arctan2(velocity[j, :, 1], velocity[j, :, 0])
    speed = np.linalg.norm(velocity, axis=2)
    turn = wrap_angle(np.diff(states[:, :, 4], axis=0)) / dt_s if steps > 1 else np.zeros(
        (0, count))
    inputs = np.zeros((steps - 1, count, 3))
    inputs[:, :, 0] = speed[:-1]
    inputs[:, :, 2] = turn
    return states, inputs


def spread_phases(psi_rad: FloatArray, gap_rad: float, sweeps: int = 64) -> FloatArray:
    """Angles ``psi_rad [I]`` moved apart until neighbours about the circle are ``gap_rad``
    apart (``I · gap ≤ 2π``), each short gap opened by moving its two ends half the shortfall
    each, symmetric relaxation for at most ``sweeps`` rounds; angles already ``gap_rad`` apart
    stay as they are (to 1 mrad where the gaps must fill the whole circle: a relaxation)."""
    out = np.asarray(psi_rad, dtype=float).copy()
    count = len(out)
    if count < 2 or gap_rad <= 0.0:
        return out
    gap = min(gap_rad, 2.0 * math.pi / count) * (1.0 - 1e-9)
    for _ in range(sweeps):
        angles = np.mod(out, 2.0 * math.pi)
        order = np.argsort(angles)
        ordered = angles[order]
        gaps = np.diff(np.append(ordered, ordered[0] + 2.0 * math.pi))  # after each, cyclic
        short = np.clip(gap - gaps, 0.0, None)
        if not np.any(short > 1e-9):
            break
        move = np.zeros(count)
        np.add.at(move, order, -0.5 * short)
        np.add.at(move, np.roll(order, -1), 0.5 * short)
        out = out + move
    return out
