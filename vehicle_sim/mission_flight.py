"""What a vehicle does with its plans: AUTO.MISSION flying the flight plan, the geofence kept.

AUTO.MISSION (:class:`MissionFlight`) flies the items of the MISSION plan in order, from
``current``; positions are ENU about the scenario's origin (relative-altitude frames: above
home, z = 0; the others above mean sea level):

=========================  ================================================================
item                       flown as
=========================  ================================================================
NAV_WAYPOINT               course to the point at the mission speed, holding its altitude;
                           reached within ``max(param2, NAV_ACC_RAD, 1.5 V / β̇_max)`` (a
                           fixed wing cannot turn tighter)
NAV_TAKEOFF                climb at the pitch limit on the entry heading to its altitude
                           (from the ground too, when armed); reached 5 m below it
NAV_LOITER_UNLIM           to the point, then circles it (radius ``|param3|`` or
                           NAV_LOITER_RAD) for ever; reached on arrival
NAV_LOITER_TIME            the same for ``param1`` seconds, then on
NAV_LAND                   to the point, then AUTO.LAND there (reached when the descent starts)
NAV_RETURN_TO_LAUNCH       AUTO.RTL (reached at once)
DO_CHANGE_SPEED            the mission speed becomes ``param2`` (clipped to the airframe's
                           range); reached at once
=========================  ================================================================

Each item reached is announced (:attr:`MissionFlight.reached`, sent as MISSION_ITEM_REACHED);
after the last the vehicle circles where it is, its mission COMPLETE (PX4's fixed wing does
the same).

Geofence (:class:`Geofence`, from the scenario's ``[envelope] geofence_xy_m`` at start, then
from the FENCE plan when one is uploaded): inclusion and exclusion polygons (vertex
items, ``param1`` = the polygon's vertex count) and circles (``param1`` = radius, m). The
vehicle breaches it when outside every inclusion zone (if there is one) or inside an
exclusion zone; on the breach GF_ACTION applies (1 warning, 2 hold: AUTO.LOITER, 3 return:
AUTO.RTL, 5 land: AUTO.LAND; 0 none), in every mode, once per breach.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from planner.angles import FloatArray
from planner.config import Scenario
from planner.envelope import inside_polygon
from planner.frames import geodetic_to_enu
from swarmlink import swarmtrack as M
from vehicle_sim.mission import RELATIVE_FRAMES, MissionItem

TAKEOFF_REACHED_BELOW_M = 5.0
GEOFENCE_ACTIONS = {0: "none", 1: "warning", 2: "AUTO.LOITER", 3: "AUTO.RTL", 5: "AUTO.LAND"}


def item_enu(item: MissionItem, scenario: Scenario) -> FloatArray:
    """The item's position ``[3]`` (ENU, m) about the scenario's origin."""
    o = scenario.origin
    alt_amsl = item.z + o.alt_m if item.frame in RELATIVE_FRAMES else item.z
    return geodetic_to_enu(item.lat_deg, item.lon_deg, alt_amsl, o.lat_deg, o.lon_deg, o.alt_m)


@dataclass
class MissionFlight:
    """The flight plan being flown (module docstring); the vehicle calls :meth:`guidance`
    for its command and :meth:`advance` after each physics step."""

    scenario: Scenario
    items: list[MissionItem] = field(default_factory=list)
    current: int = 0
    complete: bool = False
    speed_mps: float | None = None  # DO_CHANGE_SPEED; None: the trim speed
    reached: list[int] = field(default_factory=list)  # sequence numbers to announce
    changed: bool = True  # MISSION_CURRENT to send
    _arrived_s: float | None = None
    _targets: list[FloatArray | None] = field(default_factory=list)

    def load(self, items: list[MissionItem]) -> None:
        self.items = list(items)
        self._targets = [None if it.command in (M.MAV_CMD_DO_CHANGE_SPEED,
                                                M.MAV_CMD_NAV_RETURN_TO_LAUNCH)
                         else item_enu(it, self.scenario) for it in self.items]
        self.current, self.complete, self._arrived_s = 0, False, None
        self.changed = True

    def set_current(self, seq: int) -> bool:
        if not 0 <= seq < len(self.items):
            return False
        self.current, self.complete, self._arrived_s = seq, False, None
        self.changed = True
        return True

    def start(self) -> None:
        """Entering AUTO.MISSION: from ``current``, or from the start once complete."""
        if self.complete:
            self.set_current(0)

    @property
    def state(self) -> int:
        if not self.items:
            return int(M.MISSION_STATE_NO_MISSION)
        return int(M.MISSION_STATE_COMPLETE if self.complete else M.MISSION_STATE_ACTIVE)

    def item(self) -> MissionItem | None:
        if self.complete or not self.items:
            return None
        return self.items[self.current]

    def target(self) -> FloatArray | None:
        return None if self.item() is None else self._targets[self.current]

    def _next(self) -> None:
        self.reached.append(self.current)
        self._arrived_s = None
        if self.current + 1 >= len(self.items):
            self.complete = True
        else:
            self.current += 1
        self.changed = True

    def acceptance_m(self, item: MissionItem, speed_mps: float, yaw_rate_max: float,
                     nav_acc_rad_m: float) -> float:
        p2 = item.param2 if math.isfinite(item.param2) and item.param2 > 0 else 0.0
        return max(p2, nav_acc_rad_m, 1.5 * speed_mps / max(yaw_rate_max, 1e-3))

    def advance(self, position_m: FloatArray, t_s: float, speed_mps: float,
                yaw_rate_max: float, nav_acc_rad_m: float, loiter_radius_m: float) -> str | None:
        """Move on past what is done; returns ``"land"`` or ``"rtl"`` when the vehicle must
        leave AUTO.MISSION for that mode, else None."""
        for _ in range(len(self.items) + 1):  # the items done at once, in one step
            item = self.item()
            if item is None:
                return None
            cmd = item.command
            if cmd == M.MAV_CMD_DO_CHANGE_SPEED:
                if math.isfinite(item.param2) and item.param2 > 0:
                    self.speed_mps = float(item.param2)
                self._next()
                continue
            if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                self._next()
                return "rtl"
            target = self._targets[self.current]
            assert target is not None
            if cmd == M.MAV_CMD_NAV_TAKEOFF:
                if float(position_m[2]) >= float(target[2]) - TAKEOFF_REACHED_BELOW_M:
                    self._next()
                    continue
                return None
            dist = float(np.hypot(*(target[:2] - position_m[:2])))
            if cmd in (M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_CMD_NAV_LOITER_TIME):
                radius = self.loiter_radius(item, loiter_radius_m)
                if self._arrived_s is None and dist <= radius * 1.2:
                    self._arrived_s = t_s
                    if cmd == M.MAV_CMD_NAV_LOITER_UNLIM:
                        self.reached.append(self.current)  # reached on arrival, for ever
                if self._arrived_s is not None and cmd == M.MAV_CMD_NAV_LOITER_TIME \
                        and t_s - self._arrived_s >= max(item.param1, 0.0):
                    self._next()
                    continue
                return None
            if dist <= self.acceptance_m(item, speed_mps, yaw_rate_max, nav_acc_rad_m):
                self._next()
                if cmd == M.MAV_CMD_NAV_LAND:
                    return "land"
                continue
            return None
        return None

    @staticmethod
    def loiter_radius(item: MissionItem, default_m: float) -> float:
        r = abs(item.param3) if math.isfinite(item.param3) else 0.0
        return r if r >= 25.0 else default_m


@dataclass
class Geofence:
    """Inclusion / exclusion zones from the FENCE plan (module docstring), ENU."""

    inclusion_polygons: list[FloatArray] = field(default_factory=list)
    exclusion_polygons: list[FloatArray] = field(default_factory=list)
    inclusion_circles: list[tuple[FloatArray, float]] = field(default_factory=list)
    exclusion_circles: list[tuple[FloatArray, float]] = field(default_factory=list)

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> Geofence:
        """The scenario's ``[envelope] geofence_xy_m`` (an inclusion polygon), if any."""
        poly = scenario.envelope.geofence_xy_m
        return cls(inclusion_polygons=[np.array(poly, dtype=float)] if poly else [])

    @classmethod
    def from_items(cls, items: list[MissionItem], scenario: Scenario) -> Geofence:
        fence = cls()
        vertices: list[FloatArray] = []
        kind = None
        for it in items:
            xy = item_enu(it, scenario)[:2]
            if it.command in (M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                              M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION):
                if kind != it.command:
                    vertices, kind = [], it.command
                vertices.append(xy)
                if len(vertices) >= max(3, int(it.param1)):
                    polygons = fence.inclusion_polygons if kind == \
                        M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION else fence.exclusion_polygons
                    polygons.append(np.array(vertices))
                    vertices, kind = [], None
            elif it.command == M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION:
                fence.inclusion_circles.append((xy, float(it.param1)))
            elif it.command == M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION:
                fence.exclusion_circles.append((xy, float(it.param1)))
        return fence

    @property
    def active(self) -> bool:
        return bool(self.inclusion_polygons or self.exclusion_polygons
                    or self.inclusion_circles or self.exclusion_circles)

    def breached(self, xy: FloatArray) -> bool:
        inside_any = any(bool(inside_polygon(xy, p)) for p in self.inclusion_polygons) or any(
            float(np.hypot(*(xy - c))) <= r for c, r in self.inclusion_circles)
        has_inclusion = bool(self.inclusion_polygons or self.inclusion_circles)
        if has_inclusion and not inside_any:
            return True
        return any(bool(inside_polygon(xy, p)) for p in self.exclusion_polygons) or any(
            float(np.hypot(*(xy - c))) < r for c, r in self.exclusion_circles)

