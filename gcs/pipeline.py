"""The ground station's decision core: fusion → formation → control, one call per control step.

No sockets, no clock: the caller passes sim time, the radar observations of the step and each
UAV's navigation belief (ENU), and gets back an input ``[V, φ̇, β̇]`` per UAV. The offline loop
(:mod:`swarmtrack.offline`) and the MAVLink ground station both drive this class.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from gcs.phases import Phase, next_phase
from planner.angles import FloatArray, wrap_angle
from planner.assignment import assigned_fit, best_assignment, reassigned
from planner.cilqg import CILQG, ControlResult
from planner.config import Scenario
from planner.envelope import (
    altitude_band,
    clear_of_obstacles,
    fence_slots,
    guard_pitch_rate,
    inside_fence,
)
from planner.formation import (
    FormationOptimizer,
    FormationResult,
    predict_track,
    reference_inputs,
    reference_states,
    smooth_frame,
    stacked_altitudes,
)
from planner.models import clip_input, navigation_covariance
from planner.obstacle_guard import guard_obstacles, in_the_way
from planner.search import (
    FOLLOW_SIGMA_M,
    SearchRegion,
    ground_reach_m,
    search_orbit,
    sweep_centre,
)
from planner.separation import guard_separation, neighbour_slots, predicted_paths
from planner.standoff import (
    ARC_DWELL_S,
    ARC_HYSTERESIS_M,
    TURN_FRACTION,
    OrbitPlan,
    arc_keeps_view,
    orbit_fim_logdet,
    orbit_needs_arc,
    orbit_references,
    past_margin_for,
    plan_orbit,
    remembered_speed,
    standoff_wanted,
)
from planner.target_ukf import RadarObservation, TargetUKF, TrackInitializer
from planner.tracking_problem import FENCE_SLOT, TrackingProblem, obstacle_array
from planner.uav_belief import pack_belief, steady_state_covariance
from planner.unscented import SigmaWeights

# a swarm whose UAVs are within this RMS distance of their slots is flying in formation
JOIN_RESIDUAL_M = 10.0
# the share of its spare speed (V_max − V_target) a UAV closes on its slot with when assembling
ASSEMBLY_SPARE_FRACTION = 0.8
# once the assembly's references are in the slots, the track phase begins within this long
ASSEMBLY_SETTLE_S = 10.0
# the separation guard's margin for navigation error is at most this share of the formation's
# separation margin (planner.separation: slots at the planned spacing are no conflict)
GUARD_MARGIN_SHARE = 0.8
# how much further inside the geofence than the formation needs the target must come before
# the swarm lets go of its hold at the fence (m)
FENCE_HOLD_HYSTERESIS_M = 30.0
# a UAV's heading error counts this much towards its distance from its slot (0.33 rad: 10 m)
SLOT_HEADING_M_PER_RAD = 30.0
# without a track, the swarm holds its course this long after the start or the last return
# (returns being confirmed into a track), then sweeps the cue's region
SEARCH_AFTER_S = 1.0


@dataclass
class _Search:
    """A sweep in progress: when it began and the orbit the swarm flies."""

    started_s: float
    plan: OrbitPlan
    centre_xy_m: FloatArray


@dataclass
class StepOutput:
    """What one control step decided, with its timings (seconds) for the records."""

    commands: dict[int, FloatArray]
    references: dict[int, FloatArray]
    formation: FormationResult | None
    target_mean: FloatArray | None
    target_cov: FloatArray | None
    solve_time_s: dict[int, float] = field(default_factory=dict)
    results: dict[int, ControlResult] = field(default_factory=dict)
    ukf_time_s: float = 0.0
    formation_time_s: float = 0.0
    target_lost: bool = False
    guarded: list[int] = field(default_factory=list)  # UAVs whose pitch rate the envelope set
    separated: list[int] = field(default_factory=list)  # UAVs the separation guard turned
    avoided: list[int] = field(default_factory=list)  # UAVs the obstacle guard turned
    # what the optimiser found this step (``formation`` is what is flown: the last feasible
    # one when this is not feasible)
    formation_solved: FormationResult | None = None
    phase: Phase = Phase.ACQUIRE

    @property
    def formation_row(self) -> list[float]:
        """α, R, δ flown and whether this step's solve was feasible (NaN: no formation)."""
        f, solved = self.formation, self.formation_solved or self.formation
        if f is None or solved is None:
            return [float("nan")] * 4
        return [f.alpha_rad, f.range_m, f.rotation_rad, float(solved.feasible)]


class TrackingPipeline:
    """Fusion, formation and per-UAV control for a scenario; see the module docstring."""

    def __init__(self, scenario: Scenario, controller: str | None = None) -> None:
        self.scenario = scenario
        self.altitude_band = altitude_band(scenario)
        self.last_solve: FormationResult | None = None
        self.envelope_interventions = 0
        self.separation_interventions = 0
        self.obstacle_interventions = 0
        # the UAVs in slot order (planner.assignment), and how often that order changed
        self.slot_ids: list[int] = []
        self.slot_reassignments = 0
        self.slots_pending = True  # the next formation assigns every slot, not only if better
        self.assign_fresh = False  # ... in any phase (a joined frame found the swarm's order)
        fence = scenario.envelope.geofence_xy_m
        self.fence: FloatArray | None = np.array(fence, dtype=float) if fence else None
        self.geofence_clamps = 0  # UAV-steps whose references the fence moved
        self.fence_hold = False  # the formation held inside the fence (the target outside)
        self.fence_hold_s = 0.0
        self.orbit: OrbitPlan | None = None
        self.orbit_radius_m = 0.0
        self.target_speed_memory_mps = 0.0
        self.arc_need_s = 0.0  # how long the target's speed has asked for a compact arc
        self.mode_change_s = 0.0  # how long the target's speed has asked for the other mode
        self.orbit_by_fence = False  # the orbit flown is the fence's hold (or was, last step)
        a = scenario.airframe
        self.input_cov = np.diag([a.speed_noise_mps**2, a.pitch_rate_noise_radps**2,
                                  a.yaw_rate_noise_radps**2])
        self.nav_cov = navigation_covariance(scenario.navigation)
        self.problem = TrackingProblem(scenario.control, a, self.input_cov, self.nav_cov,
                                       scenario.tracker.ukf_alpha, scenario.tracker.ukf_beta,
                                       scenario.tracker.ukf_kappa, self.altitude_band)
        # orbits and sweeps fly without move suppression: it slowed the orbit's radius
        # corrections (docs/control.md#move-suppression)
        self.free_problem = self.problem.without_move_suppression()
        name = controller or scenario.control.controller
        self.controller_name = name
        self.solver = self._make_solver(name, self.problem)
        # built by prepare (the station's start: its functions cost 0.7 s to build, which
        # the first orbit or sweep step would spend) or when first needed
        self._free_solver = self.solver if self.free_problem is self.problem else None
        self.obstacles = list(scenario.obstacles)
        c = scenario.control
        self.formation = FormationOptimizer(scenario.formation, scenario.radar, c.horizon, c.dt_s,
                                            obstacles=self.obstacles)
        self.altitudes = {i: u.initial_position_m[2] for i, u in enumerate(scenario.uavs)}
        self.ref_cov = steady_state_covariance(
            np.array([scenario.uavs[0].initial_speed_mps, 0.0, 0.0]), c.dt_s, self.input_cov,
            self.nav_cov, SigmaWeights.merwe(5))
        self.ukf: TargetUKF | None = None
        # the reported speeds are the navigation units' at each interval's end, the flown
        # ones unknown between (TargetUKF.predict): the real-time station's case
        self.speeds_at_ends = False
        self.initializer = TrackInitializer(scenario.tracker)
        self.last_seen_s: float | None = None
        self.filter_t_s: float | None = None  # the last fusion instant
        self.fuse_time_s = 0.0  # wall seconds fusing since the last step
        # the target estimate at the last step's time: mean [5], cov [5, 5]
        self.estimate: tuple[FloatArray, FloatArray] | None = None
        self.phase = Phase.ACQUIRE
        self.first_step_s: float | None = None
        self.search: _Search | None = None
        self.assembly: dict[int, FloatArray] = {}  # each UAV's offset from its slot
        self.assembled = False  # every assembly offset has reached the slot and settled
        self.assembly_done_s: float | None = None
        self.stacked_swarms = 0  # times a fresh assignment put the swarm into height layers
        tc = scenario.target
        self.cue = SearchRegion.of(np.array(tc.cue_xy_m or tc.initial_xy_m, dtype=float),
                                   tc.cue_sigma_m)
        self.last_formation: FormationResult | None = None
        self.warm: dict[int, FloatArray] = {}
        # the inputs commanded at the last step, flown until this one
        self.last_commands: dict[int, FloatArray] = {
            i: np.array([u.initial_speed_mps, 0.0, 0.0]) for i, u in enumerate(scenario.uavs)}
        # the separation guard's last changed commands: the escapes it keeps to while they clear
        self.separation_held: dict[int, FloatArray] = {}
        # and the way out its last check counted on, offered again (planner.separation)
        self.separation_planned: dict[int, FloatArray] = {}
        self.frame: FloatArray | None = None
        # when a list, every abeam control problem solved is appended (benchmarks replay
        # them with self.problem)
        self.solve_log: list[tuple[FloatArray, FloatArray, FloatArray, FloatArray]] | None = None

    def _make_solver(self, name: str, problem: TrackingProblem) -> CILQG:
        if name == "cilqg":
            return CILQG(problem)
        if name == "ipopt":
            from planner.ipopt_baseline import IpoptTracker

            return IpoptTracker(problem)  # type: ignore[return-value]
        raise ValueError(f"unknown controller {name!r} (cilqg or ipopt)")

    def forget_uav(self, index: int) -> None:
        """A UAV left the formation: drop its warm start (its navigation states go with the
        next step's fusion)."""
        self.warm.pop(index, None)
        self.separation_held.pop(index, None)
        self.separation_planned.pop(index, None)

    def restore_track(self, mean: FloatArray, cov: FloatArray, t_s: float,
                      formation: FloatArray | None = None) -> None:
        """Resume a track from a stored estimate (a restarted ground station), and the
        formation ``(α, R, δ)`` flown about it if stored: the join's fit and the rate-limited
        formation start from it rather than from the scenario's configured one (the paper's
        swarm flies α ≈ 0.40 rad against the configured 0.52, its outer slots 12 m apart)."""
        self.ukf = TargetUKF(self.scenario.tracker, self.scenario.radar, mean, cov)
        self.last_seen_s = self.filter_t_s = t_s
        self.frame = None
        if formation is not None and np.all(np.isfinite(formation)):
            flown = np.asarray(formation, float)[:3].copy()
            self.formation.previous, self.formation.goal = flown, flown.copy()

    def _join_frame(self, ids: list[int], uav_beliefs: dict[int, tuple[FloatArray, FloatArray]],
                    mean: FloatArray, cov: FloatArray) -> FloatArray | None:
        """The formation frame the swarm already flies, when a track starts (or is restored).

        The frame that puts the current formation's slots nearest the UAVs, in whichever order
        they fly them (:func:`planner.assignment.assigned_fit`; the order found is this step's
        slot assignment), if they are in formation (RMS distance ≤ ``JOIN_RESIDUAL_M``) and
        the frame agrees with the new estimate within its uncertainty; the complementary
        filter then carries it to the estimate over ``reference_smoothing_s``. Without it the
        references would jump by the new track's heading error times the range (0.1 rad ×
        100 m = 10 m) and every UAV would chase the jump. ``None`` (start from the estimate)
        otherwise.
        """
        if not ids or self.scenario.formation.reference_smoothing_s <= 0.0:
            return None
        cfg = self.scenario.formation
        params = self.formation.previous
        if params is None or len(ids) != len(self.scenario.uavs):
            params = np.array([cfg.alpha_rad, min(max(cfg.range_m, cfg.range_min_m),
                                                  cfg.range_max_m), cfg.rotation_rad])
        alt = np.array([self.altitudes.get(i, 300.0 + i) for i in ids])
        offsets = reference_states(np.zeros(5), float(params[0]), float(params[1]),
                                   float(params[2]), alt)[:, :3]
        positions = np.array([uav_beliefs[i][0][:2] for i in ids])
        # in whatever order the swarm flies its slots (a restarted station knows none); one
        # UAV fixes no heading: the estimate's
        order, fit, rms = assigned_fit(positions, alt, offsets, mean[:3],
                                       0.5 * cfg.separation_min_m,
                                       float(mean[2]) if len(ids) < 2 else None)
        sigma_xy = float(np.sqrt(np.max(np.linalg.eigvalsh(cov[:2, :2]))))
        heading_off = abs(float(wrap_angle(fit[2] - mean[2])))
        if (rms > JOIN_RESIDUAL_M or np.hypot(*(fit[:2] - mean[:2])) > 3 * sigma_xy + 10.0
                or heading_off > 3 * float(np.sqrt(cov[2, 2])) + 0.1):
            return None
        if not np.array_equal(order, np.arange(len(ids))):
            self.slots_pending = self.assign_fresh = True  # this step's assignment takes it
        return np.array([fit[0], fit[1], fit[2], mean[3], mean[4]])

    def target_at(self, t_s: float) -> tuple[FloatArray, FloatArray] | None:
        """The target's position ``[2]`` at ``t_s``, moved at constant velocity from the last
        fusion instant, and its covariance ``[2, 2]`` then (the radar gate's prediction;
        None before a track)."""
        if self.ukf is None:
            return None
        m = self.ukf.state
        dt = 0.0 if self.filter_t_s is None else t_s - self.filter_t_s
        xy = m[:2] + m[3] * dt * np.array([np.cos(m[2]), np.sin(m[2])])
        return xy, self.ukf.state_cov[:2, :2].copy()

    def prepare(self, count: int) -> None:
        """Build what a swarm of ``count`` UAVs (and of ``count − 1``, re-formed after a loss)
        will need, before the first step rather than in it: the formation's FIM functions and
        the batched controller's mapped functions (about 0.3 s at 24 UAVs, which the first
        tracked step would otherwise spend)."""
        for k in {count, count - 1}:
            self.formation.prepare(k)
        for solver in {id(s): s for s in (self.solver, self._solver_for(False))}.values():
            if isinstance(solver, CILQG):
                solver.prepare(count)

    def set_obstacles(self, obstacles: list) -> None:  # type: ignore[type-arg]
        self.obstacles = list(obstacles)
        self.formation.obstacles = self.obstacles

    def step(self, t_s: float, observations: list[RadarObservation],
             uav_beliefs: dict[int, tuple[FloatArray, FloatArray]], dt_s: float,
             flown_speeds: dict[int, float] | None = None,
             belief_ages_s: dict[int, float] | None = None) -> StepOutput:
        """A step whose every sample is of ``t_s`` (the offline loop, lockstep): one fusion
        instant (:meth:`fuse`) and the step's commands (:meth:`command`)."""
        self.fuse(t_s, observations, {i: b[0] for i, b in uav_beliefs.items()}, flown_speeds,
                  belief_ages_s)
        return self.command(t_s, uav_beliefs, dt_s)

    def fuse(self, t_s: float, observations: list[RadarObservation],
             beliefs: dict[int, FloatArray], flown_speeds: dict[int, float] | None = None,
             belief_ages_s: dict[int, float] | None = None) -> None:
        """The target filter at one fusion instant ``t_s`` (at or after the last one's):
        predicted from the last instant, then updated with the radar ``observations`` and,
        with UAV motion, the beliefs that are reports of ``t_s`` (``belief_ages_s`` 0, or
        none given: all are).

        ``beliefs``: each member's believed state ``[5]`` at ``t_s``; ``flown_speeds``: the
        speed each UAV flew up to ``t_s`` where its navigation reports one, the others taken
        to have flown the speed commanded at the last step (the filter's UAV motion model,
        :class:`planner.target_ukf.TargetUKF`). Before a track exists the instant goes to
        the track's initialiser."""
        t0 = time.perf_counter()
        if observations:
            self.last_seen_s = t_s if self.last_seen_s is None else max(self.last_seen_s, t_s)
        speeds = {i: float(c[0]) for i, c in self.last_commands.items()}
        speeds.update(flown_speeds or {})
        if self.ukf is None:
            self.initializer.add(t_s, observations, beliefs, speeds, belief_ages_s)
            if self.initializer.ready:
                self.ukf = self.initializer.start_filter(self.scenario.radar,
                                                         self.speeds_at_ends)
                self.filter_t_s = t_s
                if self.search is not None:
                    # found by the sweep's 0.36 rad/s turns, which the UAV-motion states
                    # model badly (see _orbit): errors alone until the swarm is in formation
                    self._refilter(False)
            elif (self.last_seen_s is not None and self.initializer.steps
                  and t_s - self.last_seen_s > self.scenario.tracker.init_window_max_s):
                self.initializer = TrackInitializer(self.scenario.tracker)  # came to nothing
        else:
            last = t_s if self.filter_t_s is None else self.filter_t_s
            if t_s - last > 1e-9:
                self.ukf.predict(t_s - last, speeds, beliefs, self.speeds_at_ends)
            self.filter_t_s = max(t_s, last)
            self.ukf.update(observations, beliefs, belief_ages_s)
        self.fuse_time_s += time.perf_counter() - t0

    def command(self, t_s: float, uav_beliefs: dict[int, tuple[FloatArray, FloatArray]],
                dt_s: float) -> StepOutput:
        """:meth:`plan`, then every command through the altitude envelope
        (:func:`planner.envelope.guard_pitch_rate`), the separation guard
        (:func:`planner.separation.guard_separation`) and the obstacle guard
        (:func:`planner.obstacle_guard.guard_obstacles`): whatever the estimate and the
        solver do, no UAV is commanded out of the band, nor two towards each other inside
        ``formation.separation_min_m``, nor one into an obstacle's keep-out (half its
        margin) while a turn away remains."""
        out = self.plan(t_s, uav_beliefs, dt_s)
        for i, u in out.commands.items():
            if i not in uav_beliefs:
                continue
            mean = uav_beliefs[i][0]
            q = guard_pitch_rate(float(mean[2]), float(mean[3]), float(u[0]), float(u[1]),
                                 self.altitude_band, self.scenario.airframe)
            if q != float(u[1]):
                u = np.array(u, dtype=float)
                u[1] = q
                out.commands[i] = u
                out.guarded.append(i)
        means = {i: uav_beliefs[i][0] for i in out.commands if i in uav_beliefs}
        margin_m = self.scenario.formation.obstacle_margin_m
        lowest = min((float(m[2]) for m in means.values()), default=0.0)
        walls = np.array([(o.center_xy_m[0], o.center_xy_m[1], o.radius_m)
                          for o in in_the_way(self.obstacles, lowest, margin_m)]).reshape(-1, 3)
        plan: dict[int, FloatArray] = {}
        turned = guard_separation(means, {i: out.commands[i] for i in means},
                                  self.scenario.formation.separation_min_m,
                                  self.scenario.airframe, obstacles=walls,
                                  covariances={i: uav_beliefs[i][1] for i in means},
                                  margin_cap_m=GUARD_MARGIN_SHARE
                                  * self.scenario.formation.separation_margin_m,
                                  held=self.separation_held,
                                  altitude_band_m=self.altitude_band,
                                  planned=self.separation_planned, plan_out=plan)
        self.separation_held, self.separation_planned = {}, plan
        for i, u in turned.items():
            out.commands[i] = self.separation_held[i] = clip_input(u, self.scenario.airframe)
            out.separated.append(i)
        if self.obstacles:  # last: no turn of the separation guard's may end in a wall
            away = guard_obstacles(means, {i: out.commands[i] for i in means}, self.obstacles,
                                   self.scenario.airframe, 0.5 * margin_m, margin_m,
                                   {i: uav_beliefs[i][1] for i in means},
                                   self.scenario.formation.separation_min_m)
            for i, u in away.items():
                out.commands[i] = clip_input(u, self.scenario.airframe)
                out.avoided.append(i)
        self.last_commands.update(out.commands)
        self.envelope_interventions += len(out.guarded)
        self.separation_interventions += len(out.separated)
        self.obstacle_interventions += len(out.avoided)
        return out

    def plan(self, t_s: float, uav_beliefs: dict[int, tuple[FloatArray, FloatArray]],
             dt_s: float) -> StepOutput:
        """Formation and control at sim time ``t_s`` for the UAVs in ``uav_beliefs`` (the
        formation; each belief at ``t_s``), from the target estimate predicted from the last
        fusion instant to ``t_s``; ``dt_s`` is the time since the last step."""
        t1 = time.perf_counter()
        ids = self._in_slot_order(sorted(uav_beliefs))
        out = StepOutput({}, {}, None, None, None)
        alt = np.array([self.altitudes.get(i, 300.0 + i) for i in ids])
        n = self.problem.horizon
        if self.first_step_s is None:
            self.first_step_s = t_s
        region: SearchRegion | None = None
        if self.ukf is not None:
            for gone in [s for s in self.ukf.sensors if s not in uav_beliefs]:
                self.ukf.drop_sensor(gone)
            lost_after = self.scenario.tracker.lost_after_s
            out.target_lost = self.last_seen_s is None or t_s - self.last_seen_s > lost_after
            ahead = 0.0 if self.filter_t_s is None else t_s - self.filter_t_s
            mean, cov = self.estimate = self.ukf.predicted(ahead)
            out.target_mean, out.target_cov = mean, cov
            sigma_xy = float(np.sqrt(max(np.max(np.linalg.eigvalsh(cov[:2, :2])), 0.0)))
            if out.target_lost and sigma_xy > FOLLOW_SIGMA_M:
                region = SearchRegion.of(mean[:2], sigma_xy)
        else:
            region = self._acquire_region(t_s)
        if not ids:
            region = None  # nobody to sweep with (every vehicle silent or released)
        t2 = time.perf_counter()
        out.ukf_time_s, self.fuse_time_s = self.fuse_time_s + t2 - t1, 0.0
        if region is None and self.ukf is None:
            # returns are being confirmed into a track (or the mission just began): keep
            # flying as initialised, straight and level at the start speed
            for i in ids:
                uavs = self.scenario.uavs
                u0 = uavs[i].initial_speed_mps if i < len(uavs) else 20.0
                out.commands[i] = clip_input(np.array([u0, 0.0, 0.0]), self.scenario.airframe)
            self.last_commands.update(out.commands)
            out.phase = self.phase = next_phase(self.phase, False, False, None)
            return out
        if region is not None:
            self.mode_change_s = 0.0  # what the speed did before the loss is no dwell now
            form, refs, urefs, target_xy = self._search(t_s, ids, uav_beliefs, alt, region)
            out.formation_solved = form
            self.formation.unsolved()
        else:
            self.search = None
            form, refs, urefs, target_xy = self._formation_references(t_s, dt_s, ids,
                                                                      uav_beliefs, alt, out)
        out.formation = form
        # references never lead out of the altitude envelope (the guard is the last check),
        # nor into an obstacle's margin (a formation that does not fit leaves slots there)
        margin_m = self.scenario.formation.obstacle_margin_m
        in_way = [(o.center_xy_m[0], o.center_xy_m[1], o.radius_m)
                  for o in in_the_way(self.obstacles, float(np.min(alt)), margin_m)]
        self._keep_in(refs, in_way, margin_m, count=True)
        if region is None and self.orbit is None and (
                self.slots_pending or self.phase not in (Phase.TRACK, Phase.HOLD)):
            # a swarm changed while tracking re-forms with the hysteresis too (its UAVs
            # may already stand in the new slots)
            fresh = self.assign_fresh or (self.slots_pending and self.phase is not Phase.TRACK)
            ids = self._assign_slots(ids, uav_beliefs, refs, alt, fresh)
            self.slots_pending = self.assign_fresh = False
            if fresh:
                self._stack(ids, alt, refs)
        t3 = time.perf_counter()
        out.formation_time_s = t3 - t2
        self._note_phase(ids, uav_beliefs, refs, region is not None, out)
        if region is None:
            self._assemble(t_s, ids, uav_beliefs, refs, dt_s, out)
            self._keep_in(refs, in_way, margin_m, count=False)  # the offsets' too
        ref_cov_packed = pack_belief(np.zeros(5), self.ref_cov)[5:]
        obstacles = obstacle_array(in_way, target_xy)
        held = region is None and self.orbit is None  # abeam: with move suppression
        problem = self.problem if held else self.free_problem
        problems = []
        for slot, i in enumerate(ids):
            mean, cov = uav_beliefs[i]
            b0 = pack_belief(mean, cov)
            b_ref = np.concatenate([refs[:, slot, :], np.tile(ref_cov_packed, (n + 1, 1))], axis=1)
            u_ref = problem.input_reference(urefs[:, slot, :], self.last_commands.get(i))
            if self.solve_log is not None and held:
                self.solve_log.append((b0, b_ref, u_ref, obstacles))
            problems.append((b0, b_ref, u_ref, self.warm.get(i)))
        results, times = self._solve(problems, obstacles, held)
        for slot, i in enumerate(ids):
            res = results[slot]
            out.solve_time_s[i] = times[slot]
            out.results[i] = res
            self.warm[i] = np.concatenate([res.inputs[1:], res.inputs[-1:]])
            u = clip_input(res.inputs[0], self.scenario.airframe)
            if region is not None:
                u[0] = min(u[0], self._join_speed(uav_beliefs[i][0], target_xy))
            out.commands[i] = u
            out.references[i] = refs[0, slot, :]
        self.last_commands.update(out.commands)
        return out

    def _in_slot_order(self, members: list[int]) -> list[int]:
        """The ``members`` in the order of the slots they fly; a changed swarm keeps its
        members' order, newcomers after them, and its slots are assigned at the next
        formation (:meth:`_assign_slots`)."""
        if sorted(self.slot_ids) != sorted(members):
            kept = [i for i in self.slot_ids if i in members]
            self.slot_ids = kept + [i for i in sorted(members) if i not in kept]
            self.slots_pending = True
        return list(self.slot_ids)

    def _assign_slots(self, ids: list[int],
                      uav_beliefs: dict[int, tuple[FloatArray, FloatArray]], refs: FloatArray,
                      alt: FloatArray, fresh: bool) -> list[int]:
        """The UAVs ``ids`` in slot order for the slots of ``refs [N+1, I, 5]``
        (:mod:`planner.assignment`): the least-squares assignment within height layers,
        taken for a new swarm, or while assembling when clearly better than the one flown.
        A UAV given another slot starts its assembly afresh from where it is, and each
        slot's references are put at its new UAV's height."""
        positions = np.array([uav_beliefs[i][0][:3] for i in ids])
        layer_m = 0.5 * self.scenario.formation.separation_min_m
        order = (best_assignment(positions, refs[0, :, :3], alt, layer_m)[0] if fresh
                 else reassigned(positions, refs[0, :, :3], alt, layer_m))
        if order is None or np.array_equal(order, np.arange(len(ids))):
            return ids
        new = [ids[int(j)] for j in order]
        refs[..., 2] = np.clip(refs[..., 2] + (alt[order] - alt)[None, :], *self.altitude_band)
        for slot, (old, i) in enumerate(zip(ids, new, strict=True)):
            if old != i:
                # from where it stands, in any phase (a new slot is no reference jump), and
                # without its plan towards the old slot (its neighbours' prediction of it)
                self.assembly[i] = positions[int(order[slot])] - refs[0, slot, :3]
                self.warm.pop(i, None)
        self.slot_ids = new
        self.slot_reassignments += 1
        return new

    def _stack(self, ids: list[int], alt: FloatArray, refs: FloatArray) -> None:
        """A swarm too large for its slots to keep the separation at its heights flies in
        height layers (:func:`planner.formation.stacked_altitudes`) from its fresh slot
        assignment on: ``alt [I]`` and the references ``refs [N+1, I, 5]`` in place, the UAVs'
        heights kept in :attr:`altitudes` (each UAV keeps its layer when slots are traded)."""
        heights = stacked_altitudes(alt, self.scenario.formation, self.scenario.radar,
                                    self.altitude_band)
        if heights is None:
            return
        refs[..., 2] += (heights - alt)[None, :]
        alt[:] = heights
        for slot, i in enumerate(ids):
            self.altitudes[i] = float(heights[slot])
        self.stacked_swarms += 1

    def _keep_in(self, refs: FloatArray, in_the_way: list[tuple[float, float, float]],
                 margin_m: float, count: bool) -> None:
        """``refs [N+1, I, 5]`` in place: into the altitude band, out of the obstacles' margins
        and ``geofence_margin_m`` inside the geofence; ``count``: the UAVs whose references
        the fence moved add to :attr:`geofence_clamps`."""
        refs[..., 2] = np.clip(refs[..., 2], *self.altitude_band)
        refs[..., :2] = clear_of_obstacles(refs[..., :2], in_the_way, margin_m)
        if self.fence is not None:
            refs[..., :2], moved = inside_fence(refs[..., :2], self.fence,
                                                self.scenario.envelope.geofence_margin_m)
            if count:
                self.geofence_clamps += int(np.count_nonzero(moved.any(axis=0)))

    def set_cue(self, centre_xy_m: FloatArray, sigma_m: float) -> None:
        """Where to look for the target until a track is confirmed (the operator's cue); a
        sweep in progress starts again about it."""
        self.cue = SearchRegion.of(np.asarray(centre_xy_m, dtype=float), sigma_m)
        if self.ukf is None:
            self.search = None

    def _acquire_region(self, t_s: float) -> SearchRegion | None:
        """The region to sweep without a track: the cue's once ``SEARCH_AFTER_S`` passed
        since the start or the last return (None: hold course meanwhile)."""
        if self.search is not None:
            return self.cue
        last = self.last_seen_s if self.last_seen_s is not None else self.first_step_s
        if last is not None and t_s - last < SEARCH_AFTER_S:
            return None
        return self.cue

    def _search(self, t_s: float, ids: list[int],
                uav_beliefs: dict[int, tuple[FloatArray, FloatArray]], alt: FloatArray,
                region: SearchRegion) -> tuple[FormationResult, FloatArray, FloatArray, FloatArray]:
        """The sweep of ``region`` (:mod:`planner.search`): the orbit planned when the sweep
        begins (again when the swarm's size changes), its centre stepping over the region one
        revolution at a time; returns the formation flown, its references, inputs, and the
        orbit's centre ``[2]``."""
        sc = self.scenario
        positions = np.array([uav_beliefs[i][0][:2] for i in ids])
        if self.search is None or len(self.search.plan.slots) != len(ids):
            plan = search_orbit(region.centre_xy_m, positions, alt, t_s, sc.airframe,
                                sc.formation, sc.radar, self.obstacles)
            started = t_s if self.search is None else self.search.started_s
            self.search = _Search(started, plan, region.centre_xy_m)
        plan = self.search.plan
        reach = ground_reach_m(sc.radar, float(np.max(alt)))
        centre = sweep_centre(region, self.search.started_s, t_s, plan.radius_m,
                              plan.rate_radps * plan.radius_m, reach)
        self.search.centre_xy_m = centre
        track = np.tile(np.array([centre[0], centre[1], 0.0, 0.0, 0.0]),
                        (self.problem.horizon + 1, 1))
        refs, urefs = orbit_references(track, t_s, self.problem.dt_s, plan, plan.radius_m, alt,
                                       positions)
        phases = plan.phases(t_s, len(ids))
        form = FormationResult(plan.spacing(len(ids)), plan.radius_m, float(phases[0]),
                               phases, orbit_fim_logdet(plan.radius_m, alt, sc.radar,
                                                        plan.spacing_rad),
                               plan.feasible, plan.violations, 0, "search")
        return form, refs, urefs, centre

    def _join_speed(self, belief: FloatArray, centre_xy: FloatArray) -> float:
        """The fastest a UAV may fly towards the search orbit: a turn radius no wider than
        its distance to the circle, ``V ≤ f β̇_max max(R, d − R)``. Faster, it circled the
        sweep's 30 m orbit at 112 m for a minute, chasing its slot (never in view, cue
        500 m off: tests/test_phases.py)."""
        a = self.scenario.airframe
        assert self.search is not None
        r = self.search.plan.radius_m
        d = float(np.hypot(*(np.asarray(belief[:2], dtype=float) - centre_xy)))
        return max(TURN_FRACTION * a.yaw_rate_limit_radps * max(r, d - r), a.speed_min_mps)

    def _assemble(self, t_s: float, ids: list[int],
                  uav_beliefs: dict[int, tuple[FloatArray, FloatArray]], refs: FloatArray,
                  dt_s: float, out: StepOutput) -> None:
        """In the ``assemble`` phase each UAV's references ``refs [N+1, I, 5]`` start where
        it is and reach its slot at a closing speed the airframe can fly: 0.8 of the speed
        it has to spare over the target's, at least ``formation.range_rate_max_mps`` (half
        of it lost a target found by the sweep while the swarm flew to its slots). Each
        UAV's offset from its slot is taken when the phase begins (or the UAV joins); the
        longest shrinks by that speed per second and every other by the same fraction, along
        the horizon too, into the track phase until they are gone (the phase changes at
        10 m: clearing them then would jump the references). Without an assembly the
        references jumped 30 m at a real-time start and CILQG flew the gap at 45 and 10 m/s
        by turns for 15 s (tight turns, seed 11). In step, the references move on straight
        lines and arrive together, which over the least-squares assignment keeps them apart
        (Turpin, Michael & Kumar's concurrent assignment and planning, 2014); each shrunk at
        the speed, the short ones arrived first and references crossed (six UAVs joining a
        parked target's orbit, 30 m minimum: 2.5 m apart, the pair 27.9 m in truth;
        tests/test_assembly.py)."""
        if out.phase not in (Phase.ASSEMBLE, Phase.TRACK):
            self.assembly.clear()
            self.assembled, self.assembly_done_s = False, None
            return
        a, f = self.scenario.airframe, self.scenario.formation
        v_t = 0.0 if out.target_mean is None else abs(float(out.target_mean[3]))
        rate = max(f.range_rate_max_mps, ASSEMBLY_SPARE_FRACTION * (a.speed_max_mps - v_t))
        steps = np.arange(refs.shape[0])[:, None] * self.problem.dt_s * rate  # [N+1, 1]
        flying = [i for i in ids if i in self.assembly]
        longest = max((float(np.linalg.norm(self.assembly[i])) for i in flying), default=0.0)
        if longest > 0.0:
            kept = max(longest - rate * dt_s, 0.0) / longest
            for i in flying:
                self.assembly[i] = self.assembly[i] * kept
        if out.phase is Phase.ASSEMBLE:
            for slot, i in enumerate(ids):
                if i not in self.assembly:
                    here = np.asarray(uav_beliefs[i][0][:3], dtype=float)
                    self.assembly[i] = here - refs[0, slot, :3]
        longest = max((float(np.linalg.norm(self.assembly[i])) for i in ids
                       if i in self.assembly), default=0.0)
        if longest > 0.0:
            left = np.clip(longest - steps, 0.0, None) / longest  # [N+1, 1]
            for slot, i in enumerate(ids):
                if i in self.assembly:
                    refs[:, slot, :3] += left * self.assembly[i][None, :]
        # every member's references in its slot for ASSEMBLY_SETTLE_S: the assembly is over,
        # what error is left is tracking error (the UAVs that can close it have by then)
        done = out.phase is Phase.ASSEMBLE and all(
            i in self.assembly and not np.any(self.assembly[i]) for i in ids)
        if not done:
            self.assembly_done_s = None
        elif self.assembly_done_s is None:
            self.assembly_done_s = t_s
        self.assembled = done and t_s - (self.assembly_done_s or t_s) >= ASSEMBLY_SETTLE_S
        if out.phase is Phase.TRACK:  # in its slot: the track phase's references from here on
            self.assembly = {i: o for i, o in self.assembly.items() if np.any(o)}

    def _note_phase(self, ids: list[int], uav_beliefs: dict[int, tuple[FloatArray, FloatArray]],
                    refs: FloatArray, searching: bool, out: StepOutput) -> None:
        """The step's phase (:func:`gcs.phases.next_phase`) from the members' distance to
        their slots; entering ``track`` the filter gets back the UAV-motion states a sweep's
        start had left out (never in a standoff orbit)."""
        errors = None
        if not searching and ids:
            here = np.array([uav_beliefs[i][0] for i in ids])
            # height counts, and heading: a UAV crossing its slot on another course is not
            # in it (it overshot by 25 m after a real-time start, still in the track phase)
            heading = np.abs(wrap_angle(here[:, 4] - refs[0, :, 4]))
            errors = (np.linalg.norm(here[:, :3] - refs[0, :, :3], axis=1)
                      + SLOT_HEADING_M_PER_RAD * heading).tolist()
        was = self.phase
        self.phase = out.phase = next_phase(was, self.ukf is not None, out.target_lost, errors,
                                            self.assembled)
        if self.phase is Phase.TRACK and was is not Phase.TRACK and self.orbit is None:
            self._refilter(self.scenario.tracker.uav_motion_coupling)

    def _formation_references(self, t_s: float, dt_s: float, ids: list[int],
                              uav_beliefs: dict[int, tuple[FloatArray, FloatArray]],
                              alt: FloatArray, out: StepOutput,
                              ) -> tuple[FormationResult, FloatArray, FloatArray, FloatArray]:
        """The formation flown about the target estimate (``out.target_mean``, ``_cov``):
        the frame carried to the estimate, then the standoff orbit or the abeam formation
        the optimiser picks; its references ``[N+1, I, 5]``, inputs ``[N, I, 3]`` and the
        frame's position ``[2]`` this step (leaving the orbit clears ``self.frame`` for the
        next step's fit, not this one's)."""
        assert out.target_mean is not None and out.target_cov is not None
        mean, cov = out.target_mean, out.target_cov
        joined = self._join_frame(ids, uav_beliefs, mean, cov) if self.frame is None else None
        if joined is not None:
            self.frame = joined  # fitted at t_s: already where the swarm is now
        else:
            form_cfg = self.scenario.formation
            self.frame = smooth_frame(self.frame, mean, dt_s,
                                      form_cfg.reference_smoothing_s,
                                      float(np.sqrt(max(cov[2, 2], 0.0))),
                                      form_cfg.reference_heading_sigma_rad,
                                      form_cfg.reference_heading_rate_max_radps)
        target = self.frame
        n = self.problem.horizon
        track = self._held_in_fence(predict_track(target, self.problem.dt_s, n), dt_s)
        orbit = self._orbit(t_s, dt_s, ids, uav_beliefs, track, alt)
        if orbit is not None:
            self.assign_fresh = False  # an orbit phases its UAVs by their positions itself
            form, refs, urefs = orbit
            out.formation_solved = self.last_solve = form
            self.formation.unsolved()
            return form, refs, urefs, target[:2].copy()
        form = self.formation.solve(target, alt)
        out.formation_solved = self.last_solve = form
        if not form.feasible and self.last_formation is not None and len(
                self.last_formation.angles_rad) == len(ids):
            form = self.last_formation  # keep the last valid formation; the report says why
        else:
            self.last_formation = form
        refs = np.stack([reference_states(x, form.alpha_rad, form.range_m,
                                          form.rotation_rad, alt)
                         for x in track])  # [N+1, I, 5]
        urefs = np.stack([reference_inputs(x, form.alpha_rad, form.range_m,
                                           form.rotation_rad, len(ids))
                          for x in track[:n]])  # [N, I, 3]
        return form, refs, urefs, target[:2].copy()

    def _held_in_fence(self, track: FloatArray, dt_s: float) -> FloatArray:
        """The predicted ``track [N+1, 5]``, or, while the target is nearer the geofence's
        boundary than the formation fits (``geofence_margin_m`` plus the orbit's radius, or
        the abeam formation's range), a parked target at the nearest point where it fits
        (:func:`planner.envelope.inside_fence`): the swarm orbits there (speed 0 is a
        standoff), phase-spaced, instead of piling its slots onto the fence. It lets go
        ``FENCE_HOLD_HYSTERESIS_M`` further inside."""
        if self.fence is None:
            return track
        if self.orbit is not None:
            extent = max(self.orbit.radius_m, self.orbit_radius_m)
        else:
            extent = (self.last_formation.range_m if self.last_formation is not None
                      else self.scenario.formation.range_min_m)
        room = self.scenario.envelope.geofence_margin_m + extent
        if self.fence_hold:
            room += FENCE_HOLD_HYSTERESIS_M
        centre, moved = inside_fence(track[0, :2], self.fence, room)
        self.fence_hold = bool(moved[()])
        if not self.fence_hold:
            return track
        self.fence_hold_s += dt_s
        parked = np.array([centre[0], centre[1], track[0, 2], 0.0, 0.0])
        return predict_track(parked, self.problem.dt_s, self.problem.horizon)

    def _orbit(self, t_s: float, dt_s: float, ids: list[int],
               uav_beliefs: dict[int, tuple[FloatArray, FloatArray]], track: FloatArray,
               alt: FloatArray) -> tuple[FormationResult, FloatArray, FloatArray] | None:
        """Standoff orbits (:mod:`planner.standoff`) about the predicted ``track`` (the
        frame's) while the target is too slow for the abeam formation: slots and phase are
        set on entry (and again when the formation's size changes), radius and rate follow
        the target's speed each step with the phases continuing, the radius flown reached at
        ``formation.range_rate_max_mps`` from where the UAVs stand; ``None`` in the abeam
        formation."""
        sc = self.scenario
        target = track[0]
        self.target_speed_memory_mps = remembered_speed(self.target_speed_memory_mps,
                                                        float(target[3]), dt_s)
        active = self.orbit is not None
        flyable = self.orbit is None or self.orbit.feasible
        self.mode_change_s = past_margin_for(self.mode_change_s, float(target[3]), active,
                                             dt_s, sc.airframe, sc.control.dt_s, flyable)
        # a hold by the fence (a parked track) is an orbit by place, not by a speed estimate
        # near a margin: no dwell in, none out on the first step after it lets go
        by_place = self.fence_hold or self.orbit_by_fence
        wanted = standoff_wanted(float(target[3]), active, sc.airframe,
                                 None if by_place else self.mode_change_s, flyable)
        if wanted != active:
            self.mode_change_s = 0.0
        self.orbit_by_fence = wanted and self.fence_hold
        if not wanted:
            self.arc_need_s = 0.0
            if self.orbit is not None:
                self.orbit = None
                self.frame = None  # back to abeam: the next step fits the frame afresh
                self._refilter(sc.tracker.uav_motion_coupling)
            return None
        if self.orbit is None:
            # the UAV-motion states model the abeam formation's gentle turns: at an orbit's
            # 0.4 rad/s they biased the track by tens of metres, so orbits run errors-alone
            self._refilter(False, orbiting=True)
        positions = np.array([uav_beliefs[i][0][:2] for i in ids])
        entering = self.orbit is None or len(self.orbit.slots) != len(ids)
        arc, spare = self._arc_allowed(float(target[3]), len(ids), dt_s, entering)
        plan = plan_orbit(target, positions, alt, t_s, sc.airframe, sc.formation, sc.radar,
                          self.obstacles, self.target_speed_memory_mps, arc, spare)
        if entering or self.orbit is None:
            self.orbit = plan
            self.orbit_radius_m = float(np.mean(np.hypot(*(positions - target[:2]).T)))
        elif (plan.spacing_rad is None) != (self.orbit.spacing_rad is None):
            self.orbit = plan  # to an arc or back: slots and phase fitted to where UAVs are
        else:  # the radius and rate follow the target's speed; the phases continue
            self.orbit = self.orbit.retimed(t_s, plan)
        step = sc.formation.range_rate_max_mps * dt_s
        self.orbit_radius_m += float(np.clip(self.orbit.radius_m - self.orbit_radius_m,
                                             -step, step))
        refs, urefs = orbit_references(track, t_s, self.problem.dt_s, self.orbit,
                                       self.orbit_radius_m, alt, positions,
                                       sc.formation.planned_separation_m)
        phases = self.orbit.phases(t_s, len(ids))
        form = FormationResult(self.orbit.spacing(len(ids)), self.orbit_radius_m,
                               float(phases[0]), phases,
                               orbit_fim_logdet(self.orbit_radius_m, alt, sc.radar,
                                                self.orbit.spacing_rad),
                               self.orbit.feasible, self.orbit.violations, 0, "standoff")
        return form, refs, urefs

    def _arc_allowed(self, speed_mps: float, count: int, dt_s: float,
                     entering: bool) -> tuple[bool, float]:
        """Whether the orbit may be a compact arc (:mod:`planner.standoff`), and the radius
        to spare the even spread must have to be kept: on entering, where the target's
        speed needs one; from the even spread, once it has needed one for ``ARC_DWELL_S``;
        on an arc, until the even spread fits with ``ARC_HYSTERESIS_M`` to spare; never
        while the fence holds the swarm, nor where the arc would crab the target out of
        every field of view at once."""
        sc = self.scenario
        needs = orbit_needs_arc(speed_mps, count, sc.airframe, sc.formation)
        self.arc_need_s = self.arc_need_s + min(dt_s, sc.control.dt_s) if needs else 0.0
        if self.fence_hold or not arc_keeps_view(self.target_speed_memory_mps, sc.airframe,
                                                 sc.radar):
            return False, 0.0
        if entering:
            return needs, 0.0
        assert self.orbit is not None
        if self.orbit.spacing_rad is not None:
            return True, ARC_HYSTERESIS_M
        return self.arc_need_s >= ARC_DWELL_S - 1e-9, 0.0

    def _refilter(self, uav_motion: bool, orbiting: bool = False) -> None:
        """The target filter restarted from its own estimate, with or without the UAV-motion
        states (the navigation-error states come back with the next observations), with the
        speed walk of the mode: ``tracker.standoff_accel_std_mps2`` while the swarm orbits (a
        slow target, or the fence's hold: tests/test_fence_hold.py's target turning about at
        the fence, 2.09 m RMS against 2.80 with the abeam walk), else
        ``tracker.accel_std_mps2``."""
        sc = self.scenario.tracker
        accel = sc.standoff_accel_std_mps2 if orbiting else sc.accel_std_mps2
        if self.ukf is None or (self.ukf.tracker.uav_motion_coupling == uav_motion
                                and self.ukf.tracker.accel_std_mps2 == accel):
            return
        tracker = sc.model_copy(update={"uav_motion_coupling": uav_motion,
                                        "accel_std_mps2": accel})
        reported = self.ukf.reported_speeds
        self.ukf = TargetUKF(tracker, self.scenario.radar, self.ukf.mean, self.ukf.cov)
        self.ukf.reported_speeds = reported

    def _solver_for(self, held: bool) -> CILQG:
        if held:
            return self.solver
        if self._free_solver is None:
            self._free_solver = self._make_solver(self.controller_name, self.free_problem)
        return self._free_solver

    def _solve(self, problems: list[tuple[FloatArray, FloatArray, FloatArray, FloatArray | None]],
               obstacles: FloatArray, held: bool = True,
               ) -> tuple[list[ControlResult], list[float]]:
        """Every UAV's tracking problem (``held``: :attr:`problem`'s, with move suppression,
        else :attr:`free_problem`'s), each with the others' paths under their warm starts
        as its neighbours (:func:`planner.separation.neighbour_slots`) and, with a geofence,
        the fence's tangent along its own path (:func:`planner.envelope.fence_slots`); each
        solve time is the batch's share per UAV."""
        if not problems:
            return [], []
        solver = self._solver_for(held)
        ts = time.perf_counter()
        lo, hi = self.problem.input_bounds
        warm = np.clip(np.stack([w if w is not None else u for _, _, u, w in problems]), lo, hi)
        means = np.stack([p[0][:5] for p in problems])
        paths = predicted_paths(means, warm, self.problem.dt_s)
        neighbours = neighbour_slots(means, warm, self.problem.dt_s,
                                     self.scenario.formation.separation_min_m, paths)
        if self.fence is not None:
            neighbours[:, :, FENCE_SLOT] = fence_slots(paths, self.fence,
                                                       self.scenario.envelope.geofence_clearance_m)
        if not isinstance(solver, CILQG):
            results, times = [], []
            for slot, (b0, b_ref, u_ref, _) in enumerate(problems):
                results.append(solver.solve(b0, b_ref, u_ref, obstacles, warm[slot],
                                            neighbours[slot]))
                times.append(time.perf_counter() - ts)
                ts = time.perf_counter()
            return results, times
        # CILQG solves every UAV's problem in one vectorised pass (same result per UAV)
        results = solver.solve_many(
            np.stack([p[0] for p in problems]), np.stack([p[1] for p in problems]),
            np.stack([p[2] for p in problems]), np.tile(obstacles, (len(problems), 1, 1)), warm,
            neighbours)
        share = (time.perf_counter() - ts) / len(problems)
        return results, [share] * len(problems)

