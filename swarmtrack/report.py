"""``swarmtrack report MISSION_DIR``: the paper's figures and an HTML summary of one mission.

It reads a *mission directory* (``timeseries.npz``, ``metrics.json``, ``scenario.toml``; the
format is documented once, in :mod:`gcs.records.mission_dir`).

:func:`write_report` adds ``figures/<name>.png`` (one per entry of :data:`FIGURES`, the
counterparts of the paper's Figures 9–17) and ``report.html``, which references the images
relatively and needs nothing else. Each figure is built by a function ``Mission -> Figure``
(an Agg-canvas :class:`matplotlib.figure.Figure`, no pyplot state), so tests can read back the
plotted data; each data artist carries a ``gid`` naming what it shows (``"target_true"``,
``"uav0"``, ``"median"``...).
"""

from __future__ import annotations

import argparse
import html
import json
import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from gcs.records.mission_dir import (
    ARRAYS,
    METRICS,
    SCENARIO,
    TIMESERIES,
    Mission,
    MissionError,
    load_mission,
    write_mission_dir,
)
from swarmtrack import output

REPORT = "report.html"
FIGURE_DIR = "figures"

__all__ = ["ARRAYS", "METRICS", "SCENARIO", "TIMESERIES", "Mission", "MissionError",
           "load_mission", "write_mission_dir", "write_report"]

CHI2_2DOF_95 = -2.0 * math.log(0.05)  # 5.991: the 95 % quantile of χ²(2), closed form

# Aims of the project's metrics (docs/measurements.md; docs/design.md#paper-scenario for the
# estimation and tracking maxima): metric -> ("<=" | ">=", value).
AIMS: dict[str, tuple[str, float]] = {
    "estimation_error_rms_m": ("<=", 2.0),
    "estimation_error_max_m": ("<=", 4.0),
    "tracking_error_rms_m": ("<=", 1.5),
    "tracking_error_max_outside_avoidance_m": ("<=", 3.0),
    "hfov_visible_fraction": (">=", 0.95),
    "collisions": ("<=", 0),
    "solve_time_median_ms": ("<=", 2.0),
    "solve_time_p99_ms": ("<=", 5.0),
}


def estimation_error_m(a: Mapping[str, np.ndarray]) -> np.ndarray:
    """Target 2-D position error ``[T]`` (NaN before the track starts)."""
    d = a["target_est"][:, :2] - a["target_true"][:, :2]
    return np.asarray(np.hypot(d[:, 0], d[:, 1]))


def tracking_error_m(a: Mapping[str, np.ndarray]) -> np.ndarray:
    """Per-UAV 3-D tracking error ``[T, I]``: navigation belief against the reference, as in
    :func:`gcs.metrics.compute_metrics`."""
    return np.asarray(np.linalg.norm(a["uav_est"][:, :, :3] - a["reference"][:, :, :3], axis=2))


def final_estimate_index(a: Mapping[str, np.ndarray]) -> int | None:
    """Index of the last step with a finite target estimate and covariance, or ``None``."""
    ok = (np.all(np.isfinite(a["target_est"][:, :2]), axis=1)
          & np.all(np.isfinite(a["target_cov"][:, :2, :2]), axis=(1, 2)))
    idx = np.flatnonzero(ok)
    return int(idx[-1]) if idx.size else None


def confidence_ellipse(mean_xy: np.ndarray, cov_xy: np.ndarray, n: int = 121,
                       chi2: float = CHI2_2DOF_95) -> np.ndarray:
    """Points ``[n, 2]`` of ``{p : (p − m)ᵀ P⁻¹ (p − m) = chi2}`` (the 95 % ellipse)."""
    w, v = np.linalg.eigh(0.5 * (cov_xy + cov_xy.T))
    t = np.linspace(0.0, 2.0 * math.pi, n)
    circle = np.stack([np.cos(t), np.sin(t)])
    axes = np.sqrt(np.maximum(w, 0.0) * chi2)[:, None]
    return np.asarray(mean_xy[:, None] + v @ (axes * circle)).T


# --------------------------------------------------------------------------- figures
def _figure(rows: int = 1, height: float = 4.5, sharex: bool = True) -> tuple[Figure, list[Any]]:
    fig = Figure(figsize=(9.0, height), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=sharex, squeeze=False)[:, 0]
    return fig, list(axes)


_UAV_COLORS = ("C0", "C1", "C2", "C4", "C5", "C6", "C8", "C9")  # red and black mark the target


def _uav_color(i: int) -> str:
    return _UAV_COLORS[i % len(_UAV_COLORS)]


def top_view_figure(m: Mission) -> Figure:
    """Top view: obstacles, target truth and estimate, UAV tracks, the final 95 % ellipse."""
    a = m.arrays
    fig, (ax,) = _figure(height=7.0)
    for j, ob in enumerate(m.scenario.obstacles):
        ax.add_patch(Circle(ob.center_xy_m, ob.radius_m, facecolor="0.8", edgecolor="0.3",
                            gid=f"obstacle{j}", label="obstacle" if j == 0 else None))
        ax.annotate(f"O{j + 1} ({ob.height_m:g} m)", ob.center_xy_m, ha="center", va="center",
                    fontsize=8)
    ax.plot(a["target_true"][:, 0], a["target_true"][:, 1], "k-", lw=1.5, label="target (truth)",
            gid="target_true")
    ax.plot(a["target_est"][:, 0], a["target_est"][:, 1], "C3--", lw=1.0,
            label="target (estimate)", gid="target_est")
    for i in range(m.uav_count):
        ax.plot(a["uav_true"][:, i, 0], a["uav_true"][:, i, 1], color=_uav_color(i), lw=0.9,
                label=f"UAV {i + 1}", gid=f"uav{i}")
    k = final_estimate_index(a)
    if k is not None:
        ell = confidence_ellipse(a["target_est"][k, :2], a["target_cov"][k, :2, :2])
        ax.plot(ell[:, 0], ell[:, 1], "C3-", lw=1.0, label=f"95 % ellipse at t = {a['t_s'][k]:g} s",
                gid="ellipse")
        inset = ax.inset_axes((0.68, 0.04, 0.3, 0.3))
        half = max(20.0, 3.0 * float(np.max(np.abs(ell - a["target_est"][k, :2]))))
        cx, cy = a["target_est"][k, :2]
        inset.plot(a["target_true"][:, 0], a["target_true"][:, 1], "k-", lw=1.2)
        inset.plot(a["target_est"][:, 0], a["target_est"][:, 1], "C3--", lw=1.0)
        inset.plot(ell[:, 0], ell[:, 1], "C3-", lw=1.0, gid="ellipse_inset")
        inset.plot([a["target_true"][k, 0]], [a["target_true"][k, 1]], "ko", ms=3)
        inset.set_xlim(cx - half, cx + half)
        inset.set_ylim(cy - half, cy + half)
        inset.set_aspect("equal")
        inset.tick_params(labelsize=6)
        inset.set_title("final estimate", fontsize=7)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_title(f"{m.scenario.scenario.name}: top view")
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(True, alpha=0.3)
    return fig


def side_view_figure(m: Mission) -> Figure:
    """Side view: altitude of each UAV (truth) and its reference over time."""
    a = m.arrays
    fig, (ax,) = _figure()
    t = a["t_s"]
    for i in range(m.uav_count):
        ax.plot(t, a["uav_true"][:, i, 2], color=_uav_color(i), lw=1.0, label=f"UAV {i + 1}",
                gid=f"uav{i}")
        ax.plot(t, a["reference"][:, i, 2], color=_uav_color(i), lw=0.8, ls="--",
                label=f"UAV {i + 1} reference", gid=f"reference{i}")
    heights = sorted({ob.height_m for ob in m.scenario.obstacles})
    for j, h in enumerate(heights):
        ax.axhline(h, color="0.5", lw=0.8, ls=":", gid=f"obstacle_height{j}",
                   label="obstacle tops" if j == 0 else None)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("z up [m]")
    ax.set_title("side view: altitude")
    ax.legend(fontsize=8, ncols=2)
    ax.grid(True, alpha=0.3)
    return fig


def estimation_error_figure(m: Mission) -> Figure:
    """Target 2-D position error and the filter's own √tr(P_xy)."""
    a = m.arrays
    fig, (ax,) = _figure()
    t = a["t_s"]
    ax.plot(t, estimation_error_m(a), "C3-", lw=1.0, label="|estimate − truth| (x, y)",
            gid="estimation_error")
    sigma = np.sqrt(a["target_cov"][:, 0, 0] + a["target_cov"][:, 1, 1])
    ax.plot(t, sigma, "0.4", lw=0.8, ls="--", label="filter √tr P_xy", gid="filter_sigma")
    ax.axhline(AIMS["estimation_error_max_m"][1], color="k", lw=0.8, ls=":",
               label="aim (max)", gid="aim")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("error [m]")
    ax.set_title("target position estimation error")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    return fig


def tracking_error_figure(m: Mission) -> Figure:
    """Each UAV's tracking error (navigation belief against its reference)."""
    a = m.arrays
    fig, (ax,) = _figure()
    err = tracking_error_m(a)
    for i in range(m.uav_count):
        ax.plot(a["t_s"], err[:, i], color=_uav_color(i), lw=0.9, label=f"UAV {i + 1}",
                gid=f"uav{i}")
    ax.axhline(AIMS["tracking_error_max_outside_avoidance_m"][1], color="k", lw=0.8, ls=":",
               label="aim (max)", gid="aim")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("‖belief − reference‖ [m]")
    ax.set_title("reference tracking error")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    return fig


def visibility_figure(m: Mission) -> Figure:
    """Target inside each UAV's radar field of view, and in at least two."""
    a = m.arrays
    count = m.uav_count
    fig, axes = _figure(rows=count + 1, height=1.1 * (count + 1) + 1.0)
    vis = a["visible"]
    t = a["t_s"]
    for i in range(count):
        axes[i].step(t, vis[:, i], where="post", color=_uav_color(i), lw=0.9, gid=f"uav{i}")
        axes[i].set_ylabel(f"UAV {i + 1}")
    need = min(2, count)
    enough = (np.sum(vis > 0.5, axis=1) >= need).astype(float)
    axes[count].step(t, enough, where="post", color="k", lw=0.9, gid="at_least_two")
    axes[count].set_ylabel(f"≥ {need} UAVs")
    for ax in axes:
        ax.set_ylim(-0.1, 1.1)
        ax.set_yticks([0, 1])
    axes[0].set_title(f"target in the field of view (≥ {need} UAVs: "
                      f"{100.0 * float(np.mean(enough)):.1f} % of the time)")
    axes[-1].set_xlabel("t [s]")
    return fig


def solve_time_figure(m: Mission) -> Figure:
    """Per-UAV controller solve time per step and the median over all solves."""
    a = m.arrays
    fig, (ax,) = _figure()
    for i in range(m.uav_count):
        ax.plot(a["t_s"], a["solve_ms"][:, i], ".", ms=2, color=_uav_color(i),
                label=f"UAV {i + 1}", gid=f"uav{i}")
    finite = a["solve_ms"][np.isfinite(a["solve_ms"])]
    if finite.size:
        med = float(np.median(finite))
        ax.axhline(med, color="k", lw=1.0, label=f"median {med:.2f} ms", gid="median")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("solve time [ms]")
    ax.set_title("controller solve time per UAV and step")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    return fig


def formation_figure(m: Mission) -> Figure:
    """The formation configuration (α, R, δ) applied over time; infeasible solves marked."""
    a = m.arrays
    fig, axes = _figure(rows=3, height=6.0)
    t = a["t_s"]
    f = a["formation"]
    series = [(np.degrees(f[:, 0]), "α [deg]", "alpha"), (f[:, 1], "R [m]", "range"),
              (np.degrees(f[:, 2]), "δ [deg]", "rotation")]
    bad = f[:, 3] < 0.5
    for ax, (y, label, gid) in zip(axes, series, strict=True):
        ax.plot(t, y, "C0-", lw=1.0, gid=gid)
        if np.any(bad & np.isfinite(f[:, 3])):
            ax.plot(t[bad], y[bad], "rx", ms=3, gid=f"{gid}_infeasible")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].set_title("formation configuration (red ×: optimiser infeasible)")
    axes[-1].set_xlabel("t [s]")
    return fig


def separation_figure(m: Mission) -> Figure:
    """Pairwise UAV distances against the communication radius, and obstacle clearance."""
    a = m.arrays
    rows = 2 if m.scenario.obstacles else 1
    fig, axes = _figure(rows=rows, height=3.0 * rows + 0.5)
    t = a["t_s"]
    pos = a["uav_true"][:, :, :3]
    ax = axes[0]
    count = m.uav_count
    for i in range(count):
        for j in range(i + 1, count):
            ax.plot(t, np.linalg.norm(pos[:, i] - pos[:, j], axis=1), lw=0.9,
                    label=f"UAV {i + 1}–{j + 1}", gid=f"pair{i}{j}")
    ax.axhline(m.scenario.formation.comm_radius_m, color="k", ls=":", lw=0.8,
               label="communication radius", gid="comm_radius")
    ax.set_ylabel("distance [m]")
    ax.set_title("UAV separation")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    if rows == 2:
        ax = axes[1]
        for i in range(count):
            clear = np.min([np.hypot(pos[:, i, 0] - ob.center_xy_m[0],
                                     pos[:, i, 1] - ob.center_xy_m[1]) - ob.radius_m
                            for ob in m.scenario.obstacles], axis=0)
            ax.plot(t, clear, color=_uav_color(i), lw=0.9, label=f"UAV {i + 1}",
                    gid=f"clearance{i}")
        ax.axhline(0.0, color="k", lw=0.8, gid="obstacle_edge")
        ax.set_ylabel("clearance [m]")
        ax.set_title("horizontal distance to the nearest obstacle's edge")
        ax.legend(fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    return fig


# name -> (builder, caption)
FIGURES: dict[str, tuple[Callable[[Mission], Figure], str]] = {
    "top_view": (top_view_figure, "Top view: obstacles, target truth and estimate, UAV tracks "
                                  "and the 95 % ellipse of the final estimate"),
    "side_view": (side_view_figure, "Side view: UAV altitude and reference over time"),
    "estimation_error": (estimation_error_figure, "Target 2-D position estimation error"),
    "tracking_error": (tracking_error_figure, "Tracking error per UAV (belief vs reference)"),
    "visibility": (visibility_figure, "Target in each UAV's field of view, and in ≥ 2 UAVs'"),
    "solve_time": (solve_time_figure, "Controller solve time per UAV, with the median"),
    "formation": (formation_figure, "Formation configuration α, R, δ over time"),
    "separation": (separation_figure, "UAV separation and obstacle clearance"),
}


def build_figures(mission: Mission) -> dict[str, Figure]:
    """Every figure of :data:`FIGURES` for ``mission``, by name."""
    return {name: build(mission) for name, (build, _caption) in FIGURES.items()}


# --------------------------------------------------------------------------- HTML
def format_metric(value: Any) -> str:
    """How a metric value appears in ``report.html`` (before HTML escaping)."""
    if value is None:
        return "n/a"
    if isinstance(value, str):
        return value
    return json.dumps(value)


def _aim_cell(name: str, value: Any) -> str:
    aim = AIMS.get(name)
    if aim is None:
        return "<td></td><td></td>"
    op, bound = aim
    text = f"{'≤' if op == '<=' else '≥'} {bound:g}"
    if not isinstance(value, int | float) or isinstance(value, bool):
        return f"<td>{text}</td><td></td>"
    ok = value <= bound if op == "<=" else value >= bound
    return f'<td>{text}</td><td class="{"ok" if ok else "miss"}">{"met" if ok else "not met"}</td>'


_CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 60em; color: #222; }
table { border-collapse: collapse; margin: 1em 0; }
td, th { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: left; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
.ok { color: #1a7f37; } .miss { color: #b42318; }
figure { margin: 1.5em 0; } img { max-width: 100%; }
"""


def render_html(mission: Mission, figures: Mapping[str, str]) -> str:
    """``report.html``: scenario facts, the metrics table and ``figures`` (name -> relative
    image path)."""
    s = mission.scenario
    a = mission.arrays
    esc = html.escape
    rows = "\n".join(
        f'<tr><td><code>{esc(str(k))}</code></td><td class="num">{esc(format_metric(v))}</td>'
        f"{_aim_cell(str(k), v)}</tr>"
        for k, v in mission.metrics.items()
    )
    facts = [
        ("scenario", s.scenario.name),
        ("description", s.scenario.description),
        ("recorded", f"{mission.steps} steps, t = {a['t_s'][0]:g} … {a['t_s'][-1]:g} s "
                     f"(scenario: {s.scenario.duration_s:g} s at Δt = {s.scenario.dt_s:g} s)"),
        ("UAVs", str(mission.uav_count)),
        ("obstacles", str(len(s.obstacles))),
        ("formation mode", s.formation.mode),
        ("controller", s.control.controller),
    ]
    fact_rows = "\n".join(f"<tr><th>{esc(k)}</th><td>{esc(v)}</td></tr>" for k, v in facts)
    figs = "\n".join(
        f'<figure><img src="{esc(path)}" alt="{esc(name)}">'
        f"<figcaption>{esc(FIGURES[name][1] if name in FIGURES else name)}</figcaption></figure>"
        for name, path in figures.items()
    )
    title = f"swarmtrack mission report: {s.scenario.name}"
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>{esc(title)}</title>
<style>{_CSS}</style>
</head>
<body>
<h1>{esc(title)}</h1>
<table>
{fact_rows}
</table>
<h2>Metrics</h2>
<table>
<tr><th>metric</th><th>value</th><th>aim</th><th></th></tr>
{rows}
</table>
<h2>Figures</h2>
{figs}
</body>
</html>
"""


def write_report(mission_dir: str | Path, out_dir: str | Path | None = None) -> list[Path]:
    """Write ``figures/*.png`` and ``report.html`` for a mission directory (into ``out_dir``,
    default the mission directory); returns the written paths, PNGs first, HTML last.
    Raises :class:`MissionError` if the directory is not a readable mission."""
    mission = load_mission(mission_dir)
    out = Path(out_dir) if out_dir is not None else mission.directory
    (out / FIGURE_DIR).mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    relative: dict[str, str] = {}
    for name, (build, _caption) in FIGURES.items():
        fig = build(mission)
        path = out / FIGURE_DIR / f"{name}.png"
        fig.savefig(path, dpi=110)
        written.append(path)
        relative[name] = f"{FIGURE_DIR}/{name}.png"
    page = out / REPORT
    page.write_text(render_html(mission, relative), encoding="utf-8")
    written.append(page)
    return written


# --------------------------------------------------------------------------- command line
def add_report_args(parser: argparse.ArgumentParser) -> None:
    """The ``swarmtrack report`` arguments."""
    parser.add_argument("mission_dir", type=Path, metavar="MISSION_DIR",
                        help="directory with timeseries.npz, metrics.json and scenario.toml")
    parser.add_argument("--output", type=Path, default=None, metavar="DIR",
                        help="where to write figures/ and report.html (default: MISSION_DIR)")
    parser.add_argument("--json", action="store_true", help="print the written paths as JSON")


def report(args: argparse.Namespace) -> int:
    """Run ``swarmtrack report``: 0 on success, 2 if MISSION_DIR is not a readable mission."""
    try:
        paths = write_report(args.mission_dir, args.output)
    except MissionError as err:
        output.error("report", str(err))
        return 2
    if args.json:
        output.json_line({"report": str(paths[-1]), "figures": [str(p) for p in paths[:-1]]})
    else:
        output.text("\n".join(str(p) for p in paths))
    return 0
