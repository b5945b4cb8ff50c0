"""End to end: real emulators (``swarmtrack.launch``, lockstep) and a real ground station with
its API in one process (``python -m swarmtrack gcs --api-port``) over
UDP and HTTP; then the dashboard in headless Chromium (chromedriver's W3C WebDriver REST API
through httpx), which must draw the vehicles the API reports, and whose Abort button aborts.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from gcs.outcome import EXIT_ABORTED
from swarmtrack.launch import free_base_port, launch_sim

pytestmark = pytest.mark.integration

TOKEN = "e2e-token-not-secret"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
CHROME_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                "--no-first-run", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage"]


class Station:
    def __init__(self, proc: subprocess.Popen[str], url: str) -> None:
        self.proc = proc
        self.url = url
        self.http = httpx.Client(base_url=url, headers=AUTH, timeout=10.0)

    def get(self, path: str) -> Any:
        r = self.http.get(path)
        assert r.status_code == 200, (path, r.status_code, r.text)
        return r.json()

    def wait(self, predicate: Any, timeout_s: float, what: str) -> Any:
        deadline = time.monotonic() + timeout_s
        last = None
        while time.monotonic() < deadline:
            last = predicate()
            if last:
                return last
            time.sleep(0.1)
        raise AssertionError(f"timed out waiting for {what}: {last!r}")


@pytest.fixture(scope="module")
def station(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Station]:
    base = free_base_port(3)
    mission_dir = tmp_path_factory.mktemp("e2e")
    env = {**os.environ, "SWARMTRACK_API_TOKEN": TOKEN, "PYTHONUNBUFFERED": "1"}
    with launch_sim("paper", base, ["--lockstep", "--lockstep-timeout", "30",
                                    "--duration", "400"]):
        proc = subprocess.Popen(
            [sys.executable, "-m", "swarmtrack", "gcs", "paper", "--base-port", str(base),
             "--duration", "300", "--api-port", "0", "--progress", "--json",
             "--mission-dir", str(mission_dir)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        try:
            assert proc.stdout is not None
            first = json.loads(proc.stdout.readline())
            assert first["event"] == "api", first
            st = Station(proc, first["url"])
            yield st
            st.http.close()
        finally:
            if proc.poll() is None:
                proc.terminate()
                proc.wait(timeout=30)
            _, err = proc.communicate(timeout=10)
            assert TOKEN not in err  # never logged
            for s in (proc.stdout, proc.stderr):
                if s is not None:
                    s.close()


def test_api_over_a_real_station(station: Station) -> None:
    st = station
    r = httpx.get(st.url + "api/v1/vehicles", timeout=30)
    assert r.status_code == 401
    # open, and "degraded" until the target is tracked (issue 15: honest health); the API
    # runs idle, so a mission child compiling on a cold cache may keep it waiting
    assert httpx.get(st.url + "health", timeout=30).json()["status"] in ("ok", "degraded")
    st.wait(lambda: (st.get("/api/v1/missions/1")["mission_time_s"] or 0) > 5.0, 60,
            "5 s of mission")
    health = httpx.get(st.url + "health", timeout=30).json()
    assert health == {"status": "ok", "mission_state": "running"}
    vehicles = st.wait(lambda: [v for v in st.get("/api/v1/vehicles")["items"]
                                if v["in_formation"] and v["mode"] == "OFFBOARD"
                                and v["armed"]], 30, "three tracking vehicles")
    assert [v["system_id"] for v in vehicles] == [1, 2, 3]
    for v in vehicles:
        assert len(v["covariance"]) == 5 and all(len(r) == 5 for r in v["covariance"])
        assert 250 < v["position"]["enu_m"][2] < 350
        assert abs(v["position"]["lat_deg"] - 47.397742) < 0.05
        assert v["link"]["heartbeat_age_s"] is not None and v["link"]["heartbeat_age_s"] < 3
        assert 0.0 <= v["link"]["loss_fraction"] <= 1.0  # the link's own figure, as reported
        assert v["reference_enu_m"] is not None
    one = st.get("/api/v1/vehicles/2")
    assert one["system_id"] == 2
    target = st.get("/api/v1/target")
    assert target["tracking"] and target["ellipse95"]["semi_major_m"] > 0
    assert target["truth"] is not None
    err = math.hypot(target["state"]["x_m"] - target["truth"]["x_m"],
                     target["state"]["y_m"] - target["truth"]["y_m"])
    assert err < 30.0
    page = st.get("/api/v1/target/track?offset=0&limit=5")
    assert page["total"] > 20 and len(page["items"]) == 5
    form = st.get("/api/v1/formation")
    assert form["members"] == [1, 2, 3] and len(form["fim"]) == 2 and form["feasible"]
    # live formation change: Table 2, Case 4 (fixed, R = 50 m)
    r = st.http.patch("/api/v1/formation", json={"case": 4})
    assert r.status_code == 200, r.text
    st.wait(lambda: st.get("/api/v1/formation")["range_m"] == pytest.approx(50.0), 10,
            "fixed Case 4 applied")
    assert st.http.patch("/api/v1/formation", json={"range_min_m": 500}).status_code == 422
    assert st.get("/api/v1/formation")["config"]["range_min_m"] == 30.0
    r = st.http.patch("/api/v1/formation", json={"mode": "optimise"})
    assert r.status_code == 200
    # live obstacle far away (applied to optimiser and controller), then removed
    r = st.http.post("/api/v1/obstacles", json={"center_xy_m": [-5000, -5000],
                                                 "height_m": 500, "radius_m": 100})
    assert r.status_code == 201
    oid = r.json()["id"]
    assert [o["id"] for o in st.get("/api/v1/obstacles")["items"]] == [oid]
    assert st.http.delete(f"/api/v1/obstacles/{oid}").status_code == 204
    # pause: the vehicles loiter; resume: OFFBOARD again
    assert st.http.post("/api/v1/missions/1/pause").json()["state"] == "paused"
    assert st.http.post("/api/v1/missions/1/pause").status_code == 409
    st.wait(lambda: all(v["mode"] == "AUTO.LOITER" for v in st.get("/api/v1/vehicles")["items"]),
            20, "vehicles loitering")
    assert st.http.post("/api/v1/missions/1/resume").json()["state"] == "running"
    st.wait(lambda: all(v["mode"] == "OFFBOARD" for v in st.get("/api/v1/vehicles")["items"]),
            20, "vehicles back in OFFBOARD")
    # one vehicle out (returning to launch) and back in, over MAVLink (issue 18)
    assert st.http.post("/api/v1/vehicles/3/rtl").status_code == 202
    st.wait(lambda: (v := st.get("/api/v1/vehicles/3"))["mode"] == "AUTO.RTL"
            and not v["in_formation"] and v["operator_goal"] == "rtl", 20, "vehicle 3 in RTL")
    assert st.get("/api/v1/formation")["members"] == [1, 2]
    assert st.http.post("/api/v1/vehicles/3/rejoin").status_code == 202
    st.wait(lambda: (v := st.get("/api/v1/vehicles/3"))["mode"] == "OFFBOARD"
            and v["in_formation"], 30, "vehicle 3 back in the formation")
    # the stream: at least 5 events a second
    t0 = time.monotonic()
    with st.http.stream("GET", "/api/v1/stream?rate_hz=10&max_events=20") as resp:
        events = [json.loads(line[6:]) for line in resp.iter_lines() if line.startswith("data: ")]
    rate = (len(events) - 1) / (time.monotonic() - t0)
    assert len(events) == 20 and rate >= 5.0, rate
    assert len(events[-1]["vehicles"]) == 3 and events[-1]["target"]["tracking"]
    metrics = st.http.get("/metrics").text
    assert "swarmtrack_control_steps_total" in metrics
    assert 'swarmtrack_vehicle_heartbeat_age_seconds{system_id="1"}' in metrics
    live = st.get("/api/v1/missions/1/metrics")["metrics"]
    assert live["control_steps"] > 50 and live["estimation_error_rms_m"] is not None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


NEEDS_CHROMIUM = pytest.mark.skipif(
    shutil.which("chromium") is None or shutil.which("chromedriver") is None,
    reason="needs Debian's chromium and chromium-driver (apt-get install -y chromium "
           "chromium-driver)")


class Browser:
    """Headless Chromium through chromedriver's W3C WebDriver REST API."""

    def __init__(self, wd: httpx.Client, session: str) -> None:
        self.wd = wd
        self.session = session

    def js(self, script: str) -> Any:
        r = self.wd.post(f"/session/{self.session}/execute/sync",
                         json={"script": script, "args": []})
        assert r.status_code == 200, r.text
        return r.json()["value"]

    def open(self, url: str) -> None:
        assert self.wd.post(f"/session/{self.session}/url", json={"url": url}).status_code == 200

    def click(self, css: str) -> None:
        r = self.wd.post(f"/session/{self.session}/element",
                         json={"using": "css selector", "value": css})
        element = next(iter(r.json()["value"].values()))
        assert self.wd.post(f"/session/{self.session}/element/{element}/click",
                            json={}).status_code == 200


@contextlib.contextmanager
def chromium() -> Iterator[Browser]:
    port = _free_port()
    driver = subprocess.Popen(["chromedriver", f"--port={port}"], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    profile = tempfile.mkdtemp(prefix="swarmtrack-chrome-")
    wd = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60.0)
    session = None
    try:
        deadline = time.monotonic() + 20
        while True:
            try:
                if wd.get("/status").json()["value"]["ready"]:
                    break
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline, "chromedriver did not start"
            time.sleep(0.1)
        caps = {"capabilities": {"alwaysMatch": {"browserName": "chrome", "goog:chromeOptions": {
            "binary": shutil.which("chromium"),
            "args": [*CHROME_FLAGS, f"--user-data-dir={profile}"]}}}}
        r = wd.post("/session", json=caps)
        assert r.status_code == 200, r.text
        session = r.json()["value"]["sessionId"]
        yield Browser(wd, session)
    finally:
        if session is not None:
            wd.delete(f"/session/{session}")
        wd.close()
        driver.terminate()
        driver.wait(timeout=10)
        shutil.rmtree(profile, ignore_errors=True)


@NEEDS_CHROMIUM
def test_swagger_ui_and_redoc_render_offline(station: Station) -> None:
    """Issue 18: /docs was blank offline and /redoc missing. Both render the schema in
    Chromium with every resource from the station itself (background networking off)."""
    st = station
    base = st.url.rstrip("/")
    with chromium() as b:
        b.open(f"{base}/docs")
        ops = st.wait(lambda: b.js("return document.querySelectorAll('.opblock').length"),
                      30, "Swagger UI's operations")
        assert ops >= 10
        assert "swarmtrack ground station" in b.js(
            "return document.querySelector('.swagger-ui .info .title').textContent")
        loaded = b.js("return performance.getEntriesByType('resource').map(e => e.name)")
        assert loaded and all(u.startswith(st.url) for u in loaded), loaded
        b.open(f"{base}/redoc")
        sections = st.wait(lambda: b.js(
            "return document.querySelectorAll('[data-section-id]').length"), 30, "ReDoc")
        assert sections >= 10
        assert "swarmtrack ground station" in b.js("return document.querySelector('h1')"
                                                   ".textContent")
        loaded = b.js("return performance.getEntriesByType('resource').map(e => e.name)")
        assert loaded and all(u.startswith(st.url) for u in loaded), loaded


@NEEDS_CHROMIUM
def test_dashboard_draws_the_api_vehicles_and_aborts(station: Station) -> None:
    st = station
    with chromium() as b:
        js = b.js
        b.open(f"{st.url}?token={TOKEN}")
        assert "token=" not in js("return location.href")  # dropped from the address bar
        drawn = st.wait(lambda: (d := js("return window.swarmtrackDrawn || null")) and len(
            d["vehicles"]) == 3 and d["target"] and d, 30, "three drawn vehicles")
        api = {v["system_id"]: v for v in st.get("/api/v1/vehicles")["items"]}
        assert sorted(v["system_id"] for v in drawn["vehicles"]) == sorted(api)
        for v in drawn["vehicles"]:
            a = api[v["system_id"]]
            dt_s = abs(a["t_s"] - drawn["t_s"])
            gap = math.hypot(v["x_m"] - a["position"]["enu_m"][0],
                             v["y_m"] - a["position"]["enu_m"][1])
            assert gap <= 40.0 * dt_s + 2.0, (v, a["position"], dt_s)
            # radar boresight 90° left of the nose, HFOV π/3
            assert v["fov_boresight_rad"] == pytest.approx(v["yaw_rad"] + math.pi / 2)
            assert v["fov_half_rad"] == pytest.approx(math.pi / 6)
            assert 0 <= v["px"][0] <= 900 and 0 <= v["px"][1] <= 700
        # the attribute carries the same state
        attr = json.loads(js("return document.getElementById('top').dataset.drawn"))
        assert len(attr["vehicles"]) == 3
        # "running", or "running (target not tracked)" before the track is confirmed
        assert js("return document.getElementById('mission-state').textContent").startswith(
            "running")
        rows = js("return document.querySelectorAll('#vehicles tbody tr').length")
        assert rows == 3
        b.click("#btn-abort")
        st.wait(lambda: st.get("/api/v1/missions/1")["state"] == "aborted", 15, "abort")
        st.wait(lambda: js("return document.getElementById('mission-state').textContent")
                == "aborted", 15, "the page showing aborted")
    # the station ends its mission (vehicles to hold) and the process exits with its summary
    out, _ = st.proc.communicate(timeout=60)
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["mission_state"] == "aborted" and summary["end_reason"] == "aborted"
    assert summary["outcome"] == "aborted"
    assert st.proc.returncode == EXIT_ABORTED  # an aborted mission did not complete (exit 5)


def test_the_station_command_refuses_bad_api_settings_by_name() -> None:
    env = {**os.environ, "SWARMTRACK_API_STATION_CPUS": "4096"}
    r = subprocess.run([sys.executable, "-m", "swarmtrack", "gcs", "paper", "--api-port", "0",
                        "--duration", "1"], env=env, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2, r
    assert "SWARMTRACK_API_STATION_CPUS" in r.stderr and "Traceback" not in r.stderr, r.stderr
