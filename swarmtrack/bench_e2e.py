"""``swarmtrack bench e2e``: the ground station against emulators over UDP on 127.0.0.1.

- Lockstep throughput (sim seconds per wall second) for swarms of 3, 6, 12, 24 and 48 UAVs
  (beyond 10 on the spread port layout, :meth:`vehicle_sim.ports.PortLayout.for_swarm`): the
  paper's scenario with its UAVs replaced by ``I`` UAVs spread evenly on the formation arc
  and stacked in height layers where the arc is too short for the separation
  (:func:`swarm_scenario_text`), emulators in a separate process, ``sim_s`` of sim time each. It is
  the rate of the control steps, from the first step's setpoints to the last's
  (``sim_s_per_wall_s``); ``run_sim_s_per_wall_s`` divides the sim time by the whole run's
  wall time instead (``wall_s``: sockets, discovery, the functions built for the swarm, the
  end's hold commands; the figure of earlier versions), and ``startup_s`` is the wall time to
  the first step's setpoints.
- The per-step wall-time split of the 3-UAV run (``step_*``) and of the 24-UAV run
  (``step_24_uavs_*``; and of the largest, given more ``sizes``): ``decode`` (the station's
  handling of the step's messages after the link decoded them: frame swap, fusion), ``ukf``,
  ``formation``, ``cilqg`` (all UAVs), ``encode`` (setpoint conversion, packing, sending).
- In real time (speed 1), for 3 UAVs (``realtime_*``), 24 (``realtime_24_uavs_*``) and the
  largest of ``sizes``: latency from a radar message's arrival to the step's last
  setpoint leaving (p50, p99), the control ticks skipped because a step ran late, and the
  control steps run.
- Accuracy, real time beside lockstep (``accuracy_*``): the 3-UAV swarm flown for the same
  ``realtime_s`` of the same seed both ways, estimation RMS / max and tracking RMS over the
  track phase, and the real-time estimation RMS as a ratio of lockstep's.
Wall-clock times here are figures only; the station decides on sim time.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import tempfile
import time
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from gcs.station import GroundStation, StationConfig
from planner.config import Scenario, load_scenario, resolve_scenario_path
from planner.formation import LAYER_SPACING, layer_count, slot_offsets, widest_spread_rad

#: beyond 10 the emulators fly on the spread layout (vehicle_sim.ports: PortLayout.for_swarm)
SWARM_SIZES = (3, 6, 12, 24, 48)
#: the swarms also flown in real time (those of SWARM_SIZES present, and the largest)
REALTIME_SIZES = (3, 24)
#: a stacked swarm's lowest layer (m): 96 UAVs need 30 layers
LOWEST_LAYER_M = 100.0
#: a stacked swarm's link spans its widest pair, the margin and this for the flying error (m)
LINK_SPARE_M = 5.0


def swarm_scenario_text(count: int, base: str = "paper") -> str:
    """The scenario file ``base`` with ``count`` UAVs on the formation arc (TOML text).

    The arc is as wide as the base scenario allows (the outer pair inside the HFOV margin and
    the communication radius), so beyond a few UAVs neighbours along it stand closer than the
    base's separation (3.5 m at 24 UAVs on the paper's 100 m arc). The swarm is then stacked:
    ``L`` layers ``1.25 d_req`` apart in height (``d_req = separation_min_m +
    separation_margin_m``), the UAV at arc place ``p`` in layer ``p mod L``, with ``L`` the
    fewest that put one layer's neighbours ``1.25 d_req`` apart on the widest arc (the
    formation's separation is 3-D, :func:`planner.formation.separation_gaps`), so the base's
    separation holds at every size. The layers are centred on 300 m, the lowest no lower than
    ``LOWEST_LAYER_M``. A stack is taller than the base's link allows (24 UAVs: 175 m of
    height), and the link is 3-D too (:func:`planner.formation.link_gaps`): ``comm_radius_m``
    becomes the stack's widest pair (on the widest arc, or the start's if wider) plus
    ``comm_margin_m`` and ``LINK_SPARE_M`` where that is more than the base's. One layer:
    altitudes ``300 + i`` m, as the paper's, and the base's link."""
    raw = tomllib.loads(resolve_scenario_path(base).read_text(encoding="utf-8"))
    form = raw["formation"]
    spread = float(form["alpha_rad"])
    r = float(form["range_m"])
    base_sc = load_scenario(resolve_scenario_path(base))
    layers = layer_count(count, base_sc.formation, base_sc.radar)
    step = LAYER_SPACING * base_sc.formation.planned_separation_m
    offsets = slot_offsets(count)
    places = np.rint((offsets + 1.0) * (count - 1) / 2) if count > 1 else np.zeros(1)
    heights = (300.0 + np.arange(count) if layers == 1 else
               max(300.0 - step * (layers // 2), LOWEST_LAYER_M) + step * (places % layers))
    lines = [ln for ln in resolve_scenario_path(base).read_text(encoding="utf-8").splitlines()]
    if layers > 1:
        # the widest arc the formation may fly, or the scenario's start if that is wider
        a = offsets * max(widest_spread_rad(base_sc.formation, base_sc.radar), spread)
        rng = max(float(form["range_max_m"]), r)
        slots = np.stack([rng * np.sin(a), -rng * np.cos(a), heights], axis=1)
        widest_pair = float(np.max(np.linalg.norm(slots[:, None] - slots[None], axis=2)))
        link = widest_pair + float(form.get("comm_margin_m", 0.0)) + LINK_SPARE_M
        if link > float(form["comm_radius_m"]):
            lines = [f"comm_radius_m = {math.ceil(link):.1f}"
                     if ln.startswith("comm_radius_m") else ln for ln in lines]
    cut = next(i for i, ln in enumerate(lines) if ln.strip() == "[[uavs]]")
    head = [ln for ln in lines[:cut] if not ln.startswith("name = ")]
    head.insert(next(i for i, ln in enumerate(head) if ln.strip() == "[scenario]") + 1,
                f'name = "swarm{count}"')
    out = head
    for i, offset in enumerate(offsets):  # UAV i in formation slot i
        a_i = float(offset) * spread
        x, y = r * math.sin(a_i), -r * math.cos(a_i)
        out += ["[[uavs]]", f"initial_position_m = [{x:.3f}, {y:.3f}, {float(heights[i]):.1f}]",
                "initial_speed_mps = 20.0"]
    return "\n".join(out) + "\n"


@contextlib.contextmanager
def _swarm_file(count: int) -> Iterator[Path]:
    with tempfile.TemporaryDirectory(prefix="swarmtrack-bench-") as d:
        path = Path(d) / f"swarm{count}.toml"
        path.write_text(swarm_scenario_text(count), encoding="utf-8")
        yield path


def _run(scenario: Scenario, scenario_path: Path, count: int, sim_s: float,
         lockstep: bool) -> tuple[GroundStation, dict[str, Any], float]:
    from swarmtrack.launch import free_base_port, launch_sim
    from vehicle_sim.ports import PortLayout

    base = free_base_port(count)
    extra = ["--duration", str(sim_s + 5)]
    extra += ["--lockstep", "--lockstep-timeout", "30"] if lockstep else ["--speed", "1"]
    config = StationConfig.local(count, base, duration_s=sim_s, discover_timeout_s=20.0)
    station = GroundStation(scenario, config)
    with launch_sim(str(scenario_path), base, extra, ports=PortLayout.for_swarm(count, base)):
        wall0 = time.perf_counter()
        summary = asyncio.run(station.run())
        wall = time.perf_counter() - wall0
    return station, summary, wall


def _throughput(station: GroundStation, wall: float, prefix: str) -> dict[str, Any]:
    t = station.control.timings
    if len(t) < 2:
        return {f"{prefix}_sim_s_per_wall_s": None}
    rate = (t[-1].t_s - t[0].t_s) / (t[-1].wall_s - t[0].wall_s)
    return {f"{prefix}_sim_s_per_wall_s": round(rate, 3),
            f"{prefix}_run_sim_s_per_wall_s": round(len(t) * station.dt_s / wall, 3),
            f"{prefix}_startup_s": round(t[0].wall_s - station.run_wall_s, 3),
            f"{prefix}_wall_s": round(wall, 3)}


def _split(station: GroundStation, prefix: str = "step") -> dict[str, float]:
    t = station.control.timings[5:] or station.control.timings
    def med(name: str) -> float:
        return round(float(np.median([getattr(s, name) for s in t])) * 1e3, 3)
    return {f"{prefix}_{k}_median_ms": med(f"{k}_s")
            for k in ("decode", "ukf", "formation", "cilqg", "encode")}


def _latency(station: GroundStation, summary: dict[str, Any], prefix: str) -> dict[str, Any]:
    lat = np.asarray(station.control.latencies_s) * 1e3
    def pct(q: float) -> float | None:
        return round(float(np.percentile(lat, q)), 3) if lat.size else None
    return {f"{prefix}_radar_to_setpoint_p50_ms": pct(50),
            f"{prefix}_radar_to_setpoint_p99_ms": pct(99),
            f"{prefix}_skipped_ticks": summary.get("skipped_ticks"),
            f"{prefix}_control_steps": summary.get("control_steps")}


def bench_e2e(sim_s: float = 20.0, sizes: tuple[int, ...] = SWARM_SIZES,
              realtime_s: float = 30.0) -> dict[str, Any]:
    """Throughput per swarm size, the step split of the smallest and largest swarm, and the
    real-time latency and skipped control ticks of the paper's swarm and the largest (30 s
    each: a p99 over 10 s, about 300 radar messages, is the third-worst one and varies by half
    from run to run)."""
    out: dict[str, Any] = {"sim_s_per_run": sim_s}
    for count in sizes:
        with _swarm_file(count) as path:
            sc = load_scenario(path)
            station, summary, wall = _run(sc, path, count, sim_s, lockstep=True)
        out.update(_throughput(station, wall, f"lockstep_{count}_uavs"))
        out[f"lockstep_{count}_uavs_estimation_error_rms_m"] = summary.get(
            "estimation_error_rms_m")
        if count == sizes[0]:
            out.update(_split(station))
        elif count in REALTIME_SIZES or count == sizes[-1]:
            out.update(_split(station, f"step_{count}_uavs"))
    # real time (10 Hz of sim time per wall second): the paper's swarm, 24 UAVs, the largest
    realtime = sorted({3, sizes[-1], *(c for c in REALTIME_SIZES if c in sizes)})
    for count in realtime:
        prefix = "realtime" if count == 3 else f"realtime_{count}_uavs"
        with _swarm_file(count) as path:
            sc = load_scenario(path)
            station, summary, _ = _run(sc, path, count, realtime_s, lockstep=False)
            if count == 3:
                _, locked, _ = _run(sc, path, count, realtime_s, lockstep=True)
                out.update(_accuracy(summary, locked))
        out.update(_latency(station, summary, prefix))
    return out


ACCURACY = ("estimation_error_rms_m", "estimation_error_max_m", "tracking_error_rms_m",
            "acquisition_s")


def _accuracy(realtime: dict[str, Any], lockstep: dict[str, Any]) -> dict[str, Any]:
    """The same mission in real time and in lockstep, side by side (``accuracy_*``)."""
    out: dict[str, Any] = {}
    for name in ACCURACY:
        out[f"accuracy_realtime_{name}"] = realtime.get(name)
        out[f"accuracy_lockstep_{name}"] = lockstep.get(name)
    rt, ls = realtime.get("estimation_error_rms_m"), lockstep.get("estimation_error_rms_m")
    out["accuracy_estimation_rms_realtime_over_lockstep"] = (
        round(rt / ls, 3) if rt is not None and ls else None)
    return out
