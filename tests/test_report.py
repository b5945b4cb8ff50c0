"""``swarmtrack report``: mission directories, figures built from the mission's own data, HTML.

One real closed-loop run (``swarmtrack.offline.simulate`` on ``paper_obstacles`` for 20 s) feeds
every
test; the plotted data is read back from the Figure objects and compared with the arrays and
with ``metrics.json``, which ``gcs.metrics`` computed independently from the same run.
"""

from __future__ import annotations

import argparse
import html
import json
import math
import re
import shutil
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import matplotlib.image as mpimg
import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle

from planner.config import load_scenario
from swarmtrack import report as rp

pytestmark = pytest.mark.unit

SCENARIO = Path(__file__).resolve().parent.parent / "scenarios" / "paper_obstacles.toml"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def run() -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    from swarmtrack.offline import simulate

    metrics, rec = simulate(load_scenario(SCENARIO), duration_s=20)
    return metrics, rec.arrays()


@pytest.fixture(scope="module")
def mission_dir(run: tuple[dict[str, Any], dict[str, np.ndarray]],
                tmp_path_factory: pytest.TempPathFactory) -> Path:
    metrics, arrays = run
    return rp.write_mission_dir(tmp_path_factory.mktemp("mission") / "m", SCENARIO, metrics,
                                arrays)


@pytest.fixture(scope="module")
def mission(mission_dir: Path) -> rp.Mission:
    return rp.load_mission(mission_dir)


@pytest.fixture(scope="module")
def figures(mission: rp.Mission) -> dict[str, Figure]:
    return rp.build_figures(mission)


def _artist(fig: Figure, gid: str) -> Any:
    found = fig.findobj(lambda a: a.get_gid() == gid)
    assert len(found) == 1, f"expected one artist with gid {gid!r}, found {len(found)}"
    return found[0]


def _line(fig: Figure, gid: str) -> tuple[np.ndarray, np.ndarray]:
    line = _artist(fig, gid)
    assert isinstance(line, Line2D)
    return np.asarray(line.get_xdata(), dtype=float), np.asarray(line.get_ydata(), dtype=float)


def _same(a: np.ndarray, b: np.ndarray) -> None:
    np.testing.assert_array_equal(np.asarray(a, dtype=float), np.asarray(b, dtype=float))


# --------------------------------------------------------------------------- mission directory
def test_write_mission_dir_round_trip(run: tuple[dict[str, Any], dict[str, np.ndarray]],
                                      mission_dir: Path, mission: rp.Mission) -> None:
    metrics, arrays = run
    assert sorted(p.name for p in mission_dir.iterdir() if p.is_file()) == sorted(
        [rp.METRICS, rp.SCENARIO, rp.TIMESERIES])
    assert (mission_dir / rp.SCENARIO).read_bytes() == SCENARIO.read_bytes()
    assert set(mission.arrays) == set(rp.ARRAYS) | {"phase"}
    for name, value in arrays.items():
        _same(mission.arrays[name], value)
    # strict JSON: no NaN/Infinity literals, every value as written
    strict = json.loads((mission_dir / rp.METRICS).read_text(),
                        parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))
    assert strict == mission.metrics == metrics
    assert mission.scenario.scenario.name == "paper_obstacles"
    assert mission.steps == 200 and mission.uav_count == 3


def test_write_mission_dir_accepts_a_recording_and_nulls_nan(tmp_path: Path) -> None:
    from gcs.records.recording import Recording

    rec = Recording()
    for k in range(2):
        rec.t_s.append(0.1 * (k + 1))
        rec.target_true.append(np.zeros(5))
        rec.target_est.append(np.full(5, np.nan))
        rec.target_cov.append(np.full((5, 5), np.nan))
        rec.uav_true.append(np.zeros((3, 5)))
        rec.uav_est.append(np.zeros((3, 5)))
        rec.reference.append(np.full((3, 5), np.nan))
        rec.inputs.append(np.zeros((3, 3)))
        rec.visible.append([False, True, True])
        rec.solve_ms.append([np.nan] * 3)
        rec.formation.append([np.nan] * 4)
    out = rp.write_mission_dir(tmp_path / "m", "paper", {"a": float("nan"), "b": np.float64(2.5)},
                               rec)
    assert json.loads((out / rp.METRICS).read_text()) == {"a": None, "b": 2.5}
    m = rp.load_mission(out)
    _same(m.arrays["visible"], [[0, 1, 1], [0, 1, 1]])


def test_write_mission_dir_rejects_bad_recordings(run: tuple[dict[str, Any], dict[str, np.ndarray]],
                                                  tmp_path: Path) -> None:
    metrics, arrays = run
    short = {k: v for k, v in arrays.items() if k != "solve_ms"}
    with pytest.raises(rp.MissionError, match="missing arrays solve_ms"):
        rp.write_mission_dir(tmp_path / "a", SCENARIO, metrics, short)
    two_uavs = {**arrays, "visible": arrays["visible"][:, :2]}
    with pytest.raises(rp.MissionError, match=r"visible has shape \(200, 2\), expected \(200, 3\)"):
        rp.write_mission_dir(tmp_path / "b", SCENARIO, metrics, two_uavs)
    with pytest.raises(rp.MissionError, match="no shipped scenario"):
        rp.write_mission_dir(tmp_path / "c", "no_such_scenario", metrics, arrays)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


# --------------------------------------------------------------------------- files
def test_write_report_writes_valid_pngs_and_html(mission_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    paths = rp.write_report(mission_dir, out)
    assert paths[-1] == out / rp.REPORT
    assert [p.name for p in paths[:-1]] == [f"{n}.png" for n in rp.FIGURES]
    for p in paths[:-1]:
        data = p.read_bytes()
        assert data.startswith(PNG_MAGIC), p
        image = mpimg.imread(p)  # decodes the whole file
        assert image.ndim == 3 and image.shape[0] > 200 and image.shape[1] > 400, p
        assert float(np.std(image[..., :3])) > 0.01, f"{p} is blank"
    assert not (mission_dir / rp.REPORT).exists()  # --output leaves the mission untouched


def test_figures_are_one_per_name(figures: dict[str, Figure]) -> None:
    assert list(figures) == list(rp.FIGURES)
    assert all(isinstance(f, Figure) for f in figures.values())


# --------------------------------------------------------------------------- plotted data
def test_top_view_plots_the_mission(figures: dict[str, Figure], mission: rp.Mission) -> None:
    fig, a = figures["top_view"], mission.arrays
    for gid, key in (("target_true", "target_true"), ("target_est", "target_est")):
        x, y = _line(fig, gid)
        _same(x, a[key][:, 0])
        _same(y, a[key][:, 1])
    for i in range(3):
        x, y = _line(fig, f"uav{i}")
        _same(x, a["uav_true"][:, i, 0])
        _same(y, a["uav_true"][:, i, 1])
    for j, ob in enumerate(mission.scenario.obstacles):
        circle = _artist(fig, f"obstacle{j}")
        assert isinstance(circle, Circle)
        assert tuple(circle.center) == ob.center_xy_m and circle.radius == ob.radius_m
    # the ellipse is the 95 % contour of the last finite estimate's position covariance
    k = int(np.flatnonzero(np.isfinite(a["target_est"][:, 0]))[-1])
    x, y = _line(fig, "ellipse")
    d = np.stack([x, y], axis=1) - a["target_est"][k, :2]
    m2 = np.einsum("ni,ij,nj->n", d, np.linalg.inv(a["target_cov"][k, :2, :2]), d)
    np.testing.assert_allclose(m2, 5.991464547, rtol=1e-6)


def test_side_view_plots_altitudes(figures: dict[str, Figure], mission: rp.Mission) -> None:
    fig, a = figures["side_view"], mission.arrays
    for i in range(3):
        t, z = _line(fig, f"uav{i}")
        _same(t, a["t_s"])
        _same(z, a["uav_true"][:, i, 2])
        _same(_line(fig, f"reference{i}")[1], a["reference"][:, i, 2])
    heights = sorted(_line(fig, f"obstacle_height{j}")[1][0] for j in range(3))
    assert heights == [320.0, 321.0, 322.0]


def test_estimation_error_is_the_metrics_error(figures: dict[str, Figure],
                                               mission: rp.Mission) -> None:
    fig, a = figures["estimation_error"], mission.arrays
    t, err = _line(fig, "estimation_error")
    _same(t, a["t_s"])
    expected = np.sqrt((a["target_est"][:, 0] - a["target_true"][:, 0]) ** 2
                       + (a["target_est"][:, 1] - a["target_true"][:, 1]) ** 2)
    np.testing.assert_allclose(err, expected, rtol=1e-12, equal_nan=True)
    finite = err[np.isfinite(err)]
    assert 0 < finite.size < err.size  # NaN before the track starts
    assert round(float(np.sqrt(np.mean(finite**2))), 4) == mission.metrics["estimation_error_rms_m"]
    assert round(float(finite.max()), 4) == mission.metrics["estimation_error_max_m"]
    sigma = _line(fig, "filter_sigma")[1]
    np.testing.assert_allclose(sigma, np.sqrt(a["target_cov"][:, 0, 0] + a["target_cov"][:, 1, 1]),
                               equal_nan=True)


def test_tracking_error_is_the_metrics_error(figures: dict[str, Figure],
                                             mission: rp.Mission) -> None:
    fig, a = figures["tracking_error"], mission.arrays
    per_uav = np.stack([_line(fig, f"uav{i}")[1] for i in range(3)], axis=1)
    expected = np.linalg.norm(a["uav_est"][:, :, :3] - a["reference"][:, :, :3], axis=2)
    np.testing.assert_allclose(per_uav, expected, rtol=1e-12, equal_nan=True)
    finite = per_uav[np.isfinite(per_uav)]
    assert round(float(np.sqrt(np.mean(finite**2))), 4) == mission.metrics["tracking_error_rms_m"]
    assert round(float(finite.max()), 4) == mission.metrics["tracking_error_max_m"]


def test_visibility_is_the_mission_visibility(figures: dict[str, Figure],
                                             mission: rp.Mission) -> None:
    fig, a = figures["visibility"], mission.arrays
    for i in range(3):
        t, v = _line(fig, f"uav{i}")
        _same(t, a["t_s"])
        _same(v, a["visible"][:, i])
    both = _line(fig, "at_least_two")[1]
    _same(both, (a["visible"].sum(axis=1) >= 2).astype(float))
    assert round(float(both.mean()), 4) == mission.metrics["hfov_visible_fraction_run"]


def test_solve_time_median_is_the_metrics_median(figures: dict[str, Figure],
                                                 mission: rp.Mission) -> None:
    """Issue 18: the plot showed one series for three UAVs (the batch's time ÷ 3) as if it
    were three; a batched solve is now drawn once and named for what it is."""
    fig, a = figures["solve_time"], mission.arrays
    solve = a["solve_ms"]
    assert np.allclose(solve, solve[:, :1], equal_nan=True)  # the batched CILQG
    _same(_line(fig, "batch")[1], solve[:, 0])
    assert "batch of 3" in _artist(fig, "batch").get_label()
    median = _line(fig, "median")[1]
    assert median[0] == median[1]
    assert round(float(median[0]), 4) == mission.metrics["solve_time_median_ms"]
    apart = solve.copy()
    apart[:, 1] *= 2.0  # times that differ by UAV are drawn per UAV
    other = rp.Mission(**{**mission.__dict__, "arrays": {**a, "solve_ms": apart}})
    fig = rp.solve_time_figure(other)
    _same(_line(fig, "uav1")[1], apart[:, 1])


def test_tracking_error_panels_have_a_median_and_band(figures: dict[str, Figure],
                                                      mission: rp.Mission) -> None:
    """Issue 18: three noisy lines over each other; now a panel per UAV with the median over
    5 s and the 10–90 % band, checked against a direct computation."""
    fig, a = figures["tracking_error"], mission.arrays
    err = np.linalg.norm(a["uav_est"][:, :, :3] - a["reference"][:, :, :3], axis=2)
    t = a["t_s"]
    for i in range(3):
        med = _line(fig, f"uav{i}_median")[1]
        k = len(t) // 2
        window = err[np.abs(t - t[k]) <= rp.TRACKING_WINDOW_S / 2 + 1e-9, i]
        assert med[k] == pytest.approx(float(np.median(window[np.isfinite(window)])))
    assert len(fig.axes) == 3


def test_the_formation_view_is_in_the_target_frame(figures: dict[str, Figure],
                                                   mission: rp.Mission) -> None:
    """Issue 18: the 7 km top view hid the formation. In the target's frame each UAV sits by
    its slot (tracking error small) at the distance of the formation's range."""
    fig, a = figures["formation_view"], mission.arrays
    k = int(np.flatnonzero(np.isfinite(a["target_est"][:, 0]))[-1])
    for i in range(3):
        ux, uy = _line(fig, f"uav{i}")
        sx, sy = _line(fig, f"slot{i}")
        rel = a["uav_true"][k, i, :2] - a["target_est"][k, :2]
        assert math.hypot(ux[0], uy[0]) == pytest.approx(float(np.hypot(*rel)), rel=1e-9)
        assert math.hypot(ux[0] - sx[0], uy[0] - sy[0]) < 20.0


def test_formation_and_separation(figures: dict[str, Figure], mission: rp.Mission) -> None:
    a = mission.arrays
    fig = figures["formation"]
    _same(_line(fig, "alpha")[1], np.degrees(a["formation"][:, 0]))
    _same(_line(fig, "range")[1], a["formation"][:, 1])
    _same(_line(fig, "rotation")[1], np.degrees(a["formation"][:, 2]))
    fig = figures["separation"]
    pos = a["uav_true"][:, :, :3]
    pairs = {(i, j): _line(fig, f"pair{i}{j}")[1] for i in range(3) for j in range(i + 1, 3)}
    for (i, j), d in pairs.items():
        np.testing.assert_allclose(d, np.linalg.norm(pos[:, i] - pos[:, j], axis=1))
    assert round(float(min(d.min() for d in pairs.values())), 3) == \
        mission.metrics["min_pair_distance_m"]
    assert _line(fig, "comm_radius")[1][0] == mission.scenario.formation.comm_radius_m
    clearance = min(float(np.min(_line(fig, f"clearance{i}")[1])) for i in range(3))
    assert round(clearance, 3) == mission.metrics["min_obstacle_clearance_m"]


# --------------------------------------------------------------------------- HTML
class _Page(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.images: list[str] = []
        self.links: list[str] = []
        self.cells: list[str] = []
        self._in_cell = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        d = dict(attrs)
        if tag == "img":
            self.images.append(d["src"] or "")
        if tag in ("link", "script", "a") and (d.get("href") or d.get("src")):
            self.links.append(d.get("href") or d.get("src") or "")
        if tag in ("td", "th"):
            self._in_cell = True

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "th"):
            self._in_cell = False

    def handle_data(self, data: str) -> None:
        if self._in_cell and data.strip():
            self.cells.append(data.strip())


def test_html_has_every_metric_and_relative_images(mission_dir: Path, tmp_path: Path) -> None:
    root = tmp_path / "copy"
    shutil.copytree(mission_dir, root)
    rp.write_report(root)
    text = (root / rp.REPORT).read_text(encoding="utf-8")
    page = _Page()
    page.feed(text)
    metrics = json.loads((root / rp.METRICS).read_text())
    assert len(metrics) >= 15
    for key, value in metrics.items():
        i = page.cells.index(key)
        assert page.cells[i + 1] == rp.format_metric(value), key
    assert "paper_obstacles" in text and html.escape("The paper scenario") in text
    assert page.images == [f"figures/{n}.png" for n in rp.FIGURES]
    for src in page.images:
        assert not Path(src).is_absolute() and (root / src).is_file()
    assert page.links == []  # self-contained: no stylesheet, script or link to fetch
    # the report moves with its directory
    moved = tmp_path / "moved"
    shutil.move(root, moved)
    assert all((moved / src).is_file() for src in page.images)


def test_html_marks_aims() -> None:
    assert rp.format_metric(None) == "n/a" and rp.format_metric(0.5) == "0.5"
    assert 'class="ok"' in rp._aim_cell("collisions", 0)
    assert 'class="miss"' in rp._aim_cell("hfov_visible_fraction", 0.5)
    assert rp._aim_cell("steps", 10) == "<td></td><td></td>"


# --------------------------------------------------------------------------- edge cases
def test_report_without_obstacles_or_track(run: tuple[dict[str, Any], dict[str, np.ndarray]],
                                           tmp_path: Path) -> None:
    """No obstacles, a track that never started and no solves: still a complete report."""
    metrics, arrays = run
    blank = {**arrays, "target_est": np.full_like(arrays["target_est"], np.nan),
             "target_cov": np.full_like(arrays["target_cov"], np.nan),
             "reference": np.full_like(arrays["reference"], np.nan),
             "solve_ms": np.full_like(arrays["solve_ms"], np.nan)}
    d = rp.write_mission_dir(tmp_path / "m", "paper", metrics, blank)
    paths = rp.write_report(d)
    assert len(paths) == len(rp.FIGURES) + 1
    figs = rp.build_figures(rp.load_mission(d))
    assert not figs["top_view"].findobj(lambda a: a.get_gid() in ("ellipse", "obstacle0"))
    assert not figs["solve_time"].findobj(lambda a: a.get_gid() == "median")
    assert len(figs["separation"].axes) == 1


def test_confidence_ellipse_axes() -> None:
    pts = rp.confidence_ellipse(np.array([10.0, -5.0]), np.diag([4.0, 1.0]), n=5)
    np.testing.assert_allclose(np.abs(pts - [10.0, -5.0]).max(axis=0),
                               [2.0 * math.sqrt(rp.CHI2_2DOF_95), math.sqrt(rp.CHI2_2DOF_95)])


# --------------------------------------------------------------------------- command line
def _parser() -> argparse.ArgumentParser:
    from swarmtrack.cli import build_parser

    return build_parser({"report": ("swarmtrack.report", "add_report_args", "report")})


def _run_cli(argv: list[str]) -> int:
    from swarmtrack import cli

    if "report" in cli._COMMANDS:  # registered: go through the real entry point
        return cli.main(argv)
    args = _parser().parse_args(argv)
    return rp.report(args)


def test_cli_writes_the_report(mission_dir: Path, tmp_path: Path,
                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "r"
    assert _run_cli(["report", str(mission_dir), "--output", str(out), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["report"] == str(out / rp.REPORT)
    assert all(Path(p).is_file() for p in printed["figures"])


def _corrupt(kind: str, good: Path, d: Path) -> Path:
    if kind == "missing_dir":
        return d / "nope"
    shutil.copytree(good, d / "m")
    m = d / "m"
    if kind == "missing_file":
        (m / rp.TIMESERIES).unlink()
    elif kind == "bad_npz":
        (m / rp.TIMESERIES).write_bytes(b"not a zip")
    elif kind == "bad_json":
        (m / rp.METRICS).write_text("{")
    elif kind == "json_list":
        (m / rp.METRICS).write_text("[1, 2]")
    elif kind == "bad_scenario":
        (m / rp.SCENARIO).write_text("[radar]\nhfov_rad = -1\n")
    elif kind == "wrong_uavs":
        text = (m / rp.SCENARIO).read_text()  # drop the last UAV: 2 in the scenario, 3 recorded
        cut = text.rfind("[[uavs]]")
        (m / rp.SCENARIO).write_text(text[:cut] + text[text.find("[[obstacles]]", cut):])
    return m


@pytest.mark.parametrize("kind, message", [
    ("missing_dir", "no such directory"),
    ("missing_file", "missing timeseries.npz"),
    ("bad_npz", "not a readable .npz file"),
    ("bad_json", "not valid JSON"),
    ("json_list", "expected a JSON object"),
    ("bad_scenario", "radar.hfov_rad"),
    ("wrong_uavs", r"expected \(200, 2, 5\)"),
])
def test_cli_bad_mission_dir_exits_2(kind: str, message: str, mission_dir: Path, tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    bad = _corrupt(kind, mission_dir, tmp_path)
    assert _run_cli(["report", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("swarmtrack report: ")
    assert re.search(message, err), err
    assert "Traceback" not in err
    assert not (bad / rp.REPORT).exists()
