"""docker-compose.yml, Dockerfile and .dockerignore checked against the code (no docker engine).

Every service command must parse with the real ``swarmtrack`` parser; one simulator service
flies every vehicle (one world, one clock) in the PX4 layout of :mod:`vehicle_sim.ports`,
sending to the station by service name and binding inside the compose network; the
healthchecks must test something that exists; secrets come from the environment; and the
image must contain the package and the scenario files the commands name. One test runs the
simulator service's command and healthcheck on this host.
"""

from __future__ import annotations

import argparse
import ast
import fnmatch
import json
import os
import re
import shlex
import shutil
import socket
import subprocess
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

import pytest
import yaml

from api.app import create_app
from planner.config import load_scenario
from swarmtrack.sim_command import _ports
from vehicle_sim.ports import PortLayout

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parent.parent
COMPOSE = ROOT / "docker-compose.yml"
DOCKERFILE = ROOT / "Dockerfile"
DOCKERIGNORE = ROOT / ".dockerignore"


@pytest.fixture(scope="module")
def compose() -> dict[str, Any]:
    data = yaml.safe_load(COMPOSE.read_text(encoding="utf-8"))
    assert isinstance(data, dict) and isinstance(data.get("services"), dict)
    return data


@pytest.fixture(scope="module")
def parser() -> argparse.ArgumentParser:
    from swarmtrack.cli import build_parser

    return build_parser()


def _subcommands(parser: argparse.ArgumentParser) -> set[str]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return set(action.choices)
    raise AssertionError("the swarmtrack parser has no subcommands")


def _parse(parser: argparse.ArgumentParser, command: list[str]) -> argparse.Namespace:
    assert command[0] == "swarmtrack", command
    try:
        return parser.parse_args(command[1:])
    except SystemExit as exc:  # argparse reports the error on stderr and exits 2
        raise AssertionError(f"not a valid swarmtrack invocation: {shlex.join(command)}") from exc


def _simulator(compose: dict[str, Any]) -> dict[str, Any]:
    sims = [svc for svc in compose["services"].values()
            if svc["command"][:2] == ["swarmtrack", "sim"]]
    assert len(sims) == 1, "one simulator service: every vehicle in one world, one clock"
    return sims[0]


def _scenario_of(compose: dict[str, Any]) -> Any:
    paths = {svc["command"][2] for svc in compose["services"].values()}
    assert len(paths) == 1, f"every service must fly the same scenario, got {paths}"
    return load_scenario(ROOT / paths.pop())


def _interpolated(text: str) -> str:
    """``${VAR:-default}`` as compose reads it with VAR unset; ``${VAR:?msg}`` must be set."""
    assert "${" not in re.sub(r"\$\{\w+:[-?][^}]*\}", "", text), text
    return re.sub(r"\$\{\w+:-([^}]*)\}", r"\1", text)


def _published_on(svc: dict[str, Any]) -> set[tuple[str, int, int, str]]:
    """(host address, host port, container port, protocol) of each published port."""
    out = set()
    for spec in svc.get("ports", []):
        m = re.fullmatch(r"(?:([\d.]+):)?(\d+):(\d+)(?:/(tcp|udp))?", _interpolated(str(spec)))
        assert m, f"port spec {spec!r}: expected [IP:]HOST:CONTAINER[/proto]"
        out.add((m.group(1) or "0.0.0.0", int(m.group(2)), int(m.group(3)), m.group(4) or "tcp"))
    return out


def _published(svc: dict[str, Any]) -> set[tuple[int, int, str]]:
    return {(h, c, proto) for _ip, h, c, proto in _published_on(svc)}


def test_safe_by_default_loopback_token_and_signing(compose: dict[str, Any],
                                                    parser: argparse.ArgumentParser) -> None:
    """Issue 14, "What broke" 12: the API on 0.0.0.0 with no token and unsigned links. Issue
    18: the token and the signing key come from the environment, required, in no file."""
    services = compose["services"]
    for svc in services.values():
        assert {ip for ip, *_ in _published_on(svc)} <= {"127.0.0.1"}
    token = services["gcs"]["environment"]["SWARMTRACK_API_TOKEN"]
    assert re.fullmatch(r"\$\{SWARMTRACK_API_TOKEN:\?[^}]+\}", token), token
    for name, svc in services.items():
        args = _parse(parser, svc["command"])
        assert args.signing_key is None, name  # no key file: SWARMTRACK_SIGNING_KEY
        key = svc["environment"]["SWARMTRACK_SIGNING_KEY"]
        assert re.fullmatch(r"\$\{SWARMTRACK_SIGNING_KEY:\?[^}]+\}", key), (name, key)
        assert not any("/keys" in str(v) for v in svc.get("volumes", [])), name
    ignored = [line.strip() for line in DOCKERIGNORE.read_text().splitlines()]
    assert "keys" in ignored, "a key must never be baked into the image"


# --------------------------------------------------------------------------- services
def test_one_simulator_for_every_vehicle_and_a_ground_station(
        compose: dict[str, Any], parser: argparse.ArgumentParser) -> None:
    """Issue 18: each vehicle ran its own world with its own clock (61 % of radar returns
    stale, 17 m RMS). Now one simulator service flies them all, in real time."""
    scenario = _scenario_of(compose)
    assert scenario.scenario.name == "paper" and len(scenario.uavs) == 3
    assert set(compose["services"]) == {"gcs", "sim"}
    args = _parse(parser, _simulator(compose)["command"])
    assert args.command == "sim" and args.vehicle is None  # all of them
    assert not args.lockstep, "lockstep needs loopback-only timing; compose runs real time"
    assert args.speed == 1.0 and args.out is None
    # relative: resolved in the image's WORKDIR, where the Dockerfile copies scenarios/
    assert not Path(args.scenario).is_absolute() and (ROOT / args.scenario).is_file()


def test_the_simulator_binds_in_the_network_and_sends_to_the_station_by_name(
        compose: dict[str, Any], parser: argparse.ArgumentParser) -> None:
    """Issue 18: the emulators bound 127.0.0.1 inside their containers, so published ports
    could not reach them. Both services are on the compose network; the simulator binds
    0.0.0.0 there and sends to the service name ``gcs``; it starts once the station is
    healthy (listening), so the world's clock starts with a station to hear it."""
    sim, gcs = _simulator(compose), compose["services"]["gcs"]
    assert "swarm" in compose["networks"]
    assert sim["networks"] == ["swarm"] and gcs["networks"] == ["swarm"]
    assert "network_mode" not in sim
    args = _parse(parser, sim["command"])
    assert args.host == "gcs" and args.bind_host == "0.0.0.0"
    assert sim["depends_on"]["gcs"]["condition"] == "service_healthy"
    assert _parse(parser, gcs["command"]).host == "0.0.0.0"


def test_simulator_ports_are_the_px4_layout(compose: dict[str, Any],
                                           parser: argparse.ArgumentParser) -> None:
    n = len(_scenario_of(compose).uavs)
    sim = _simulator(compose)
    layout = _ports(_parse(parser, sim["command"]), "gcs")  # what `swarmtrack sim` will open
    default = PortLayout.from_base(host="gcs", bind_host="0.0.0.0")
    for k in range(n):
        assert layout.api(k) == default.api(k), f"vehicle {k} API link"
        assert layout.gcs(k) == default.gcs(k), f"vehicle {k} GCS link"
    assert layout.sim() == default.sim()
    udp = {(h, c) for h, c, proto in _published(sim) if proto == "udp"}
    assert udp == {(default.gcs(k)[1][1],) * 2 for k in range(n)}  # for QGC on the host
    assert _published(compose["services"]["gcs"]) == {(8000, 8000, "tcp")}


def test_simulator_healthcheck_probes_every_vehicle(compose: dict[str, Any],
                                                   parser: argparse.ArgumentParser) -> None:
    """Issue 18: healthchecks meant "the process exists"; now "every vehicle streams": the
    probe (``swarmtrack probe``) sends a heartbeat to each vehicle's GCS link and waits for
    MAVLink from its system id."""
    sim = _simulator(compose)
    layout = _ports(_parse(parser, sim["command"]), "gcs")
    args = _parse(parser, _probe_command(sim))
    n = len(_scenario_of(compose).uavs)
    assert args.command == "probe"
    assert args.addresses == [("127.0.0.1", layout.gcs(k)[1][1]) for k in range(n)]
    assert args.system == [k + 1 for k in range(n)]


def _healthcheck_code(svc: dict[str, Any]) -> str:
    test = svc["healthcheck"]["test"]
    assert test[:3] == ["CMD", "python", "-c"], test
    return str(test[3])


def _probe_command(svc: dict[str, Any]) -> list[str]:
    test = svc["healthcheck"]["test"]
    assert test[:3] == ["CMD", "swarmtrack", "probe"], test
    return [str(a) for a in test[1:]]


def _port_free(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
    except OSError:
        return False
    finally:
        s.close()
    return True


def _healthy(svc: dict[str, Any]) -> int:
    return subprocess.run([sys.executable, "-m", *_probe_command(svc)], capture_output=True,
                          timeout=20, check=False, cwd=ROOT).returncode


def test_simulator_service_runs_and_reports_healthy(compose: dict[str, Any]) -> None:
    """The simulator's command as compose runs it, with ``--host`` pointed at this host's name
    (``localhost`` for ``gcs``: a name, resolved once) and ``--duration``: it opens its links
    on 0.0.0.0 and the healthcheck turns from 1 (nothing streams) to 0 (every vehicle
    answers); SIGTERM stops it cleanly."""
    sim = _simulator(compose)
    n = len(_scenario_of(compose).uavs)
    ports = [p for k in range(n) for p in (14580 + k, 18570 + k)] + [14521]
    busy = sorted(p for p in ports if not _port_free(p))
    assert not busy, f"the compose simulator's ports {busy} are in use on this host: free them"
    assert _healthy(sim) == 1
    argv = ["localhost" if a == "gcs" else a for a in sim["command"][1:]]
    env = {**os.environ, "SWARMTRACK_SIGNING_KEY": "ab" * 32}
    proc = subprocess.Popen([sys.executable, "-m", "swarmtrack", *argv, "--duration", "30"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line.startswith("swarmtrack sim: paper, 3 vehicle(s)"), \
            (line, proc.stderr.read() if proc.poll() is not None and proc.stderr else "")
        assert "listening on 0.0.0.0" in line
        deadline = time.monotonic() + 10
        while _healthy(sim) != 0:
            assert time.monotonic() < deadline, "the healthcheck never passed"
            time.sleep(0.2)
        assert proc.poll() is None
    finally:
        if proc.poll() is None:
            proc.terminate()
        proc.wait(timeout=20)
        for s in (proc.stdout, proc.stderr):
            if s:
                s.close()
    assert proc.returncode == 0  # SIGTERM is a clean stop


# --------------------------------------------------------------------------- ground station
def test_gcs_command(compose: dict[str, Any], parser: argparse.ArgumentParser) -> None:
    svc = compose["services"]["gcs"]
    command = svc["command"]
    assert command[:2] == ["swarmtrack", "gcs"]
    assert command[command.index("--mission-dir") + 1] == "/missions"
    assert any(str(v).endswith(":/missions") for v in svc["volumes"])
    assert "--lockstep" not in command
    assert "gcs" in _subcommands(parser)
    args = _parse(parser, command)
    assert args.command == "gcs"
    assert args.mission_dir == Path("/missions")
    assert not args.no_sim_channel
    # it listens where the simulator sends: API links and the simulator channel
    from gcs.station import StationConfig

    config = StationConfig.local(len(_scenario_of(compose).uavs), args.base_port, args.host)
    layout = _ports(_parse(parser, _simulator(compose)["command"]), "gcs")
    for k in range(len(config.urls)):
        assert config.urls[k] == f"udpin://0.0.0.0:{layout.api(k)[0][1]}", k
    assert config.sim_url == f"udpin://0.0.0.0:{layout.sim()[0][1]}"
    assert args.api_port == 8000


def test_gcs_healthcheck_hits_health(compose: dict[str, Any]) -> None:
    code = _healthcheck_code(compose["services"]["gcs"])
    ast.parse(code)
    urls = re.findall(r"https?://[^'\"\s]+", code)
    assert urls == ["http://localhost:8000/health"]
    assert (8000, 8000, "tcp") in _published(compose["services"]["gcs"])
    paths = {getattr(r, "path", None) for r in create_app(token="compose-test").routes}
    assert "/health" in paths, sorted(p for p in paths if p)


# --------------------------------------------------------------------------- image
def _instructions() -> list[tuple[str, str]]:
    text = DOCKERFILE.read_text(encoding="utf-8").replace("\\\n", " ")
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            op, _, rest = line.partition(" ")
            out.append((op.upper(), rest.strip()))
    return out


def _copies() -> tuple[list[tuple[str, str]], str, list[tuple[str, str]]]:
    """(source, absolute target path) per copied source; the final WORKDIR; (RUN, WORKDIR)."""
    workdir = "/"
    copies: list[tuple[str, str]] = []
    runs: list[tuple[str, str]] = []
    for op, rest in _instructions():
        if op == "WORKDIR":
            workdir = _norm(rest if rest.startswith("/") else f"{workdir}/{rest}")
        elif op == "COPY":
            *sources, dest = rest.split()
            assert not any(s.startswith("--") for s in sources), "no COPY flags expected"
            target = _norm(dest if dest.startswith("/") else f"{workdir}/{dest}")
            into_dir = len(sources) > 1 or dest.endswith("/") or dest in (".", "./")
            for src in sources:
                copies.append((src.rstrip("/"), f"{target}/{Path(src).name}" if into_dir
                               else target))
        elif op == "RUN":
            runs.append((rest, workdir))
    return copies, workdir, runs


def _norm(path: str) -> str:
    return "/" + "/".join(p for p in path.split("/") if p not in ("", "."))


def test_dockerfile_installs_the_package() -> None:
    ops = _instructions()
    assert ops[0] == ("FROM", "python:3.11-slim")
    copies, _final, runs = _copies()
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    packages = [p.rstrip("*") for p in
                pyproject["tool"]["setuptools"]["packages"]["find"]["include"]]
    readme = pyproject["project"]["readme"]
    install = [w for cmd, w in runs if re.search(r"\bpip install \.(\s|$)", cmd)]
    assert len(install) == 1, runs
    targets = dict((t, s) for s, t in copies)
    for needed in ["pyproject.toml", readme, *packages]:
        assert targets.get(f"{install[0]}/{needed}") == needed, \
            f"{needed} is not copied to {install[0]}, where pip installs"
        assert (ROOT / needed).exists()


def test_image_has_the_scenarios_the_commands_name(compose: dict[str, Any]) -> None:
    copies, final, _runs = _copies()
    assert ("scenarios", f"{final}/scenarios") in copies
    for svc in compose["services"].values():
        path = svc["command"][2]
        assert path.startswith("scenarios/") and (ROOT / path).is_file()


def test_dockerfile_runs_real_commands(parser: argparse.ArgumentParser) -> None:
    """The warm-up RUN (it fills the compiled-CasADi cache) is a real ``swarmtrack`` call,
    run where the scenario files are; the cache variable is the one planner.compiled reads."""
    _copies_, final, runs = _copies()
    calls = [(shlex.split(cmd.split("&&")[0]), w) for cmd, w in runs
             if cmd.startswith("swarmtrack")]
    assert calls
    for argv, workdir in calls:
        args = _parse(parser, argv)
        assert workdir == final and (ROOT / args.scenario).is_file()
    import planner.compiled

    env = " ".join(rest for op, rest in _instructions() if op == "ENV")
    assert "SWARMTRACK_CACHE=" in env
    assert "SWARMTRACK_CACHE" in Path(planner.compiled.__file__).read_text()
    cmd = [rest for op, rest in _instructions() if op == "CMD"]
    assert cmd == ['["swarmtrack", "--help"]']


def test_dockerfile_exposes_the_published_ports(compose: dict[str, Any]) -> None:
    exposed = {tuple(p.split("/")) for op, rest in _instructions() if op == "EXPOSE"
               for p in rest.split()}
    published = {(str(c), proto) for svc in compose["services"].values()
                 for _h, c, proto in _published(svc)}
    assert exposed == published


def _ignored(path: str, patterns: list[str]) -> bool:
    """Docker's .dockerignore rule, close enough for these patterns (``*`` may also cross
    ``/``, which can only make this stricter): a path is out if it or a parent matches."""
    parts = path.split("/")
    prefixes = ["/".join(parts[: i + 1]) for i in range(len(parts))]
    for pat in patterns:
        pat = pat.lstrip("/")
        for prefix in prefixes:
            if fnmatch.fnmatch(prefix, pat):
                return True
            if pat.startswith("**/"):
                tails = prefix.split("/")
                if any(fnmatch.fnmatch("/".join(tails[i:]), pat[3:]) for i in range(len(tails))):
                    return True
    return False


def test_dockerignore_keeps_what_the_dockerfile_copies() -> None:
    patterns = [line.strip() for line in DOCKERIGNORE.read_text().splitlines()
                if line.strip() and not line.startswith("#")]
    assert not any(p.startswith("!") for p in patterns)
    assert _ignored(".venv/bin/python", patterns) and _ignored(".git/HEAD", patterns)
    assert _ignored("planner/__pycache__/config.cpython-311.pyc", patterns)
    tracked = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                             check=True).stdout.split()
    copies, _final, _runs = _copies()
    sources = [src for src, _target in copies]
    needed = [f for f in tracked if any(f == s or f.startswith(f"{s}/") for s in sources)]
    assert len(needed) > 50 and "scenarios/paper.toml" in needed and "pyproject.toml" in needed
    assert [f for f in needed if _ignored(f, patterns)] == []


DOCKER_COMPOSE = shutil.which("docker-compose")


@pytest.mark.skipif(DOCKER_COMPOSE is None, reason="docker-compose not installed "
                    "(.ci/run installs Debian's)")
def test_docker_compose_config_validates_and_needs_the_token(tmp_path: Path) -> None:
    """Issue 18: the compose file validated by ``docker-compose config`` (Debian's package
    parses it without an engine). It refused the top-level ``name:``; and without the token
    or the signing key it must refuse to start, naming the one missing."""
    assert DOCKER_COMPOSE is not None
    secrets = ("SWARMTRACK_API_TOKEN", "SWARMTRACK_SIGNING_KEY")
    env = {k: v for k, v in os.environ.items() if k not in secrets}
    given = {"SWARMTRACK_API_TOKEN": "t0ken", "SWARMTRACK_SIGNING_KEY": "k3y"}
    ok = subprocess.run([DOCKER_COMPOSE, "-f", str(COMPOSE), "config"], cwd=ROOT,
                        env={**env, **given}, capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0, ok.stderr
    rendered = yaml.safe_load(ok.stdout)
    assert set(rendered["services"]) == set(yaml.safe_load(COMPOSE.read_text())["services"])
    assert rendered["services"]["gcs"]["environment"] == given
    assert rendered["services"]["sim"]["environment"] == {"SWARMTRACK_SIGNING_KEY": "k3y"}
    for missing in secrets:
        partial = {k: v for k, v in given.items() if k != missing}
        refused = subprocess.run([DOCKER_COMPOSE, "-f", str(COMPOSE), "config"], cwd=ROOT,
                                 env={**env, **partial}, capture_output=True, text=True,
                                 timeout=120)
        assert refused.returncode != 0 and missing in refused.stderr


def test_the_compose_topology_without_docker_meets_the_paper_tracking_targets(
        tmp_path: Path) -> None:
    """Issue 18: the compose topology, reproduced without Docker with the vehicles started 1 s
    apart, dropped 61 % of the radar returns as stale and tracked at 17 m RMS. Now the same
    topology as the compose file: the station's process first (listening on every address,
    the key and token from the environment), then, 4 s later, the one simulator process
    sending to the station by host name, in real time (x2, to keep the test short). The
    station's own figures must meet the paper's RMS targets; its maxima are bounded at twice
    the paper's (real time at x2 gave 4.2-4.6 m estimation and 2.6-4.2 m tracking maxima,
    against 4 and 3 m in lockstep: docs/measurements.md)."""
    from swarmtrack.launch import free_base_port

    base = free_base_port(3)
    env = {**os.environ, "SWARMTRACK_SIGNING_KEY": "cd" * 32, "SWARMTRACK_API_TOKEN": "t",
           "PYTHONUNBUFFERED": "1"}
    gcs = subprocess.Popen(
        [sys.executable, "-m", "swarmtrack", "gcs", "scenarios/paper.toml", "--host",
         "127.0.0.1", "--base-port", str(base), "--duration", "120", "--discover-timeout",
         "60", "--api-port", "0", "--json", "--progress", "--mission-dir",
         str(tmp_path / "mission")],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sim = None
    try:
        assert gcs.stdout is not None
        assert json.loads(gcs.stdout.readline())["event"] == "api"  # it listens
        time.sleep(4.0)
        sim = subprocess.Popen(
            [sys.executable, "-m", "swarmtrack", "sim", "scenarios/paper.toml", "--host",
             "localhost", "--bind-host", "127.0.0.1", "--base-port", str(base), "--speed", "2",
             "--duration", "130"], cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE, text=True)
        out, err = gcs.communicate(timeout=240)
    finally:
        for proc in (gcs, sim):
            if proc is not None and proc.poll() is None:
                proc.terminate()
                proc.wait(timeout=30)
        if sim is not None and sim.stderr is not None:
            sim.stderr.close()
    assert gcs.returncode == 0, err[-2000:]
    summary = json.loads(out.strip().splitlines()[-1])
    print("compose topology:", {k: summary[k] for k in (
        "estimation_error_rms_m", "estimation_error_max_m", "tracking_error_rms_m",
        "tracking_error_max_m", "hfov_visible_fraction", "radar_stale_dropped", "radar_used")})
    assert summary["outcome"] == "completed" and summary["mode"] == "realtime"
    assert summary["radar_stale_dropped"] <= 0.01 * summary["radar_used"]
    assert summary["estimation_error_rms_m"] <= 2.0
    assert summary["tracking_error_rms_m"] <= 1.5
    assert summary["hfov_visible_fraction"] >= 0.95
    assert summary["estimation_error_max_m"] <= 8.0
    assert summary["tracking_error_max_outside_avoidance_m"] <= 6.0
