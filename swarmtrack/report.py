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

from gcs.phases import phase_spans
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


def rolling_quantiles(t_s: np.ndarray, x: np.ndarray, window_s: float,
                      qs: tuple[float, ...] = (0.1, 0.5, 0.9)) -> np.ndarray:
    """Quantiles ``[len(qs), T]`` of ``x [T]`` over the ``window_s`` centred on each step
    (NaN where the window holds no finite value)."""
    out = np.full((len(qs), len(t_s)), np.nan)
    half = 0.5 * window_s + 1e-9  # both ends inclusive, whatever the rounding of t
    lo = np.searchsorted(t_s, t_s - half, side="left")
    hi = np.searchsorted(t_s, t_s + half, side="right")
    for k in range(len(t_s)):
        w = x[lo[k]:hi[k]]
        w = w[np.isfinite(w)]
        if w.size:
            out[:, k] = np.quantile(w, qs)
    return out


TRACKING_WINDOW_S = 5.0


def tracking_error_figure(m: Mission) -> Figure:
    """Each UAV's tracking error (navigation belief against its reference), one panel per UAV:
    the error at each step (thin), its median over a 5 s window and the 10–90 % band."""
    a = m.arrays
    count = m.uav_count
    fig, axes = _figure(rows=count, height=1.6 * count + 1.2)
    err = tracking_error_m(a)
    t = a["t_s"]
    aim = AIMS["tracking_error_max_outside_avoidance_m"][1]
    top = float(np.nanpercentile(err, 99.5)) if np.any(np.isfinite(err)) else aim
    for i, ax in enumerate(axes):
        q10, q50, q90 = rolling_quantiles(t, err[:, i], TRACKING_WINDOW_S)
        c = _uav_color(i)
        ax.plot(t, err[:, i], color=c, lw=0.4, alpha=0.35, gid=f"uav{i}")
        ax.fill_between(t, q10, q90, color=c, alpha=0.25, lw=0, gid=f"uav{i}_band",
                        label="10–90 %")
        ax.plot(t, q50, color=c, lw=1.3, gid=f"uav{i}_median", label="median (5 s)")
        ax.axhline(aim, color="k", lw=0.8, ls=":", gid="aim" if i == 0 else f"aim{i}",
                   label="aim (max)")
        ax.set_ylim(0.0, max(top, aim) * 1.1)
        ax.set_ylabel(f"UAV {i + 1} [m]")
        ax.grid(True, alpha=0.3)
    axes[0].set_title("reference tracking error ‖belief − reference‖")
    axes[0].legend(fontsize=7, loc="upper right", ncol=3)
    axes[-1].set_xlabel("t [s]")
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
    """Controller solve time per step and the median over all solves. A batched solve (one
    call for the swarm) records its time divided among the UAVs, the same for each: it is
    drawn once, as the batch's time per UAV; different times are drawn per UAV."""
    a = m.arrays
    fig, (ax,) = _figure()
    solve = a["solve_ms"]
    finite_rows = np.isfinite(solve)
    hi = np.where(finite_rows, solve, -np.inf).max(axis=1) if solve.size else np.zeros(0)
    lo = np.where(finite_rows, solve, np.inf).min(axis=1) if solve.size else np.zeros(0)
    some = finite_rows.any(axis=1) if solve.size else np.zeros(0, bool)
    batched = bool(some.any()) and bool(np.all(hi[some] - lo[some] <= 1e-9))
    if batched:
        per_step = np.where(some, hi, np.nan)
        ax.plot(a["t_s"], per_step, ".", ms=2, color="C0", gid="batch",
                label=f"batch of {m.uav_count}: time per UAV")
    else:
        for i in range(m.uav_count):
            ax.plot(a["t_s"], solve[:, i], ".", ms=2, color=_uav_color(i),
                    label=f"UAV {i + 1}", gid=f"uav{i}")
    finite = solve[np.isfinite(solve)]
    if finite.size:
        med = float(np.median(finite))
        ax.axhline(med, color="k", lw=1.0, label=f"median {med:.2f} ms", gid="median")
        # the first solve (code warming up) would set the scale: clip it, and say so
        top = 1.5 * float(np.percentile(finite, 99.5))
        above = finite[finite > top]
        if above.size:
            ax.set_ylim(0.0, top)
            ax.annotate(f"{above.size} solve(s) above, up to {float(above.max()):.0f} ms",
                        (0.01, 0.97), xycoords="axes fraction", va="top", fontsize=8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("solve time per UAV [ms]")
    ax.set_title("controller solve time" + (" (one batched solve per step)" if batched
                                            else " per UAV and step"))
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    return fig


def formation_view_figure(m: Mission) -> Figure:
    """The formation in the target's frame (target at the origin, its estimated heading up):
    each UAV's slot (its reference) and where it flew, over the last ``FORMATION_VIEW_S``,
    and at the last step its radar wedge (field of view and range)."""
    a = m.arrays
    fig = Figure(figsize=(6.5, 6.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    t = a["t_s"]
    est = a["target_est"]
    ok = np.flatnonzero(np.isfinite(est[:, 0]))
    if not ok.size:
        ax.set_title("formation in the target's frame: no track")
        return fig
    last = int(ok[-1])
    recent = ok[t[ok] >= t[last] - FORMATION_VIEW_S]
    radar = m.scenario.radar

    def to_frame(xy: np.ndarray, k: np.ndarray) -> np.ndarray:
        d = xy - est[k, None, :2] if xy.ndim == 3 else xy - est[k, :2]
        th = est[k, 2] - np.pi / 2  # heading → up
        c, s_ = np.cos(th), np.sin(th)
        if xy.ndim == 3:
            c, s_ = c[:, None], s_[:, None]
        return np.stack([c * d[..., 0] + s_ * d[..., 1], -s_ * d[..., 0] + c * d[..., 1]], -1)

    uav = to_frame(a["uav_true"][recent][:, :, :2], recent)
    ref = to_frame(a["reference"][recent][:, :, :2], recent)
    for i in range(m.uav_count):
        c = _uav_color(i)
        ax.plot(uav[:, i, 0], uav[:, i, 1], color=c, lw=0.8, alpha=0.7, gid=f"uav{i}_track")
        ax.plot(ref[-1, i, 0], ref[-1, i, 1], "s", mfc="none", mec=c, ms=9, gid=f"slot{i}",
                label="slot (reference)" if i == 0 else None)
        ax.plot(uav[-1, i, 0], uav[-1, i, 1], "o", color=c, ms=5, gid=f"uav{i}",
                label=f"UAV {i + 1}")
        # the radar wedge at the last step: mount yaw about the UAV's heading, ± HFOV / 2
        heading = a["uav_true"][last, i, 4] - (est[last, 2] - np.pi / 2)
        centre = heading + radar.mount_yaw_rad
        arc = np.linspace(centre - radar.hfov_rad / 2, centre + radar.hfov_rad / 2, 25)
        reach = min(radar.max_range_m, 1.5 * float(np.max(np.hypot(*uav[-1].T))) + 50.0)
        wedge = np.vstack([uav[-1, i], uav[-1, i] + reach * np.c_[np.cos(arc), np.sin(arc)],
                           uav[-1, i]])
        ax.fill(wedge[:, 0], wedge[:, 1], color=c, alpha=0.08, gid=f"wedge{i}")
    ax.plot([0.0], [0.0], "k^", ms=9, label="target (estimate)", gid="target")
    true_rel = to_frame(a["target_true"][last, :2], np.array(last))
    if np.all(np.isfinite(true_rel)):
        ax.plot([true_rel[0]], [true_rel[1]], "kx", ms=7, label="target (truth)")
    span = 1.3 * float(np.nanmax(np.abs(np.concatenate([uav[-1], ref[-1]])))) + 20.0
    ax.set_xlim(-span, span)
    ax.set_ylim(-span, span)
    ax.set_aspect("equal")
    ax.set_xlabel("right of the target [m]")
    ax.set_ylabel("ahead of the target [m]")
    ax.set_title(f"formation in the target's frame, t = {t[last]:g} s "
                 f"(tracks: the last {FORMATION_VIEW_S:g} s)")
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(True, alpha=0.3)
    return fig


FORMATION_VIEW_S = 30.0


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
    "formation_view": (formation_view_figure, "The formation in the target's frame: slots, "
                                              "UAVs and their radar wedges at the last step"),
    "side_view": (side_view_figure, "Side view: UAV altitude and reference over time"),
    "estimation_error": (estimation_error_figure, "Target 2-D position estimation error"),
    "tracking_error": (tracking_error_figure, "Tracking error per UAV (belief vs reference): "
                                              "median over 5 s and the 10–90 % band"),
    "visibility": (visibility_figure, "Target in each UAV's field of view, and in ≥ 2 UAVs'"),
    "solve_time": (solve_time_figure, "Controller solve time per UAV (a batched solve: the "
                                      "batch's time per UAV), with the median"),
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
    if "phase" in a and len(a["phase"]) == len(a["t_s"]):
        facts.append(("phases", ", ".join(f"{p} {t0:g}–{t1:g} s" for p, t0, t1
                                          in phase_spans(a["t_s"].tolist(), a["phase"].tolist()))))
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
