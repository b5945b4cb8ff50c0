"""docker-compose.yml, Dockerfile and .dockerignore checked against the code (no docker engine).

Every service command must parse with the real ``swarmtrack`` parser, the emulators' ports
must be the PX4 layout of :mod:`vehicle_sim.ports` for the scenario's vehicles, the
healthchecks must test something that exists, and the image must contain the package and the
scenario files the commands name. One test runs the emulator services' commands and
healthchecks on this host, which shares one port space the way the compose services do.
"""

from __future__ import annotations

import argparse
import ast
import fnmatch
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


def _emulators(compose: dict[str, Any]) -> dict[int, dict[str, Any]]:
    out = {}
    for name, svc in compose["services"].items():
        if svc["command"][:2] == ["swarmtrack", "sim"]:
            m = re.fullmatch(r"vehicle(\d+)", name)
            assert m, f"emulator service {name!r} should be named vehicleK"
            out[int(m.group(1))] = svc
    return out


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


KEY_IN_CONTAINER = "/keys/mavlink.key"


def test_safe_by_default_loopback_token_and_signing(compose: dict[str, Any],
                                                    parser: argparse.ArgumentParser) -> None:
    """Issue 14, "What broke" 12: the API on 0.0.0.0 with no token and unsigned links."""
    gcs = compose["services"]["gcs"]
    assert {ip for ip, *_ in _published_on(gcs)} == {"127.0.0.1"}
    token = gcs["environment"]["SWARMTRACK_API_TOKEN"]
    assert re.fullmatch(r"\$\{SWARMTRACK_API_TOKEN:\?[^}]+\}", token), token
    for name, svc in compose["services"].items():
        args = _parse(parser, svc["command"])
        assert args.signing_key == Path(KEY_IN_CONTAINER), name
        mounts = {_interpolated(v).rsplit(":", 1)[1]: _interpolated(v).rsplit(":", 1)[0]
                  for v in svc["volumes"]}
        assert mounts.get("/keys") == "./keys", name  # writable: the emulators' timestamps
    ignored = [line.strip() for line in DOCKERIGNORE.read_text().splitlines()]
    assert "keys" in ignored, "the key must never be baked into the image"


# --------------------------------------------------------------------------- services
def test_one_emulator_per_vehicle_and_a_ground_station(compose: dict[str, Any]) -> None:
    scenario = _scenario_of(compose)
    assert scenario.scenario.name == "paper"
    n = len(scenario.uavs)
    assert n == 3
    assert sorted(_emulators(compose)) == list(range(n))
    assert set(compose["services"]) == {"gcs"} | {f"vehicle{k}" for k in range(n)}


def test_emulator_commands_parse(compose: dict[str, Any], parser: argparse.ArgumentParser) -> None:
    for k, svc in _emulators(compose).items():
        args = _parse(parser, svc["command"])
        assert args.command == "sim" and args.vehicle == k
        assert not args.lockstep, "lockstep needs loopback-only timing; compose runs real time"
        assert args.speed == 1.0
        assert args.out is None
        # relative: resolved in the image's WORKDIR, where the Dockerfile copies scenarios/
        assert not Path(args.scenario).is_absolute() and (ROOT / args.scenario).is_file()


def test_emulators_share_the_ground_station_namespace(compose: dict[str, Any],
                                                     parser: argparse.ArgumentParser) -> None:
    """``--host`` is also the bind address, so the emulators use the station's namespace and
    reach it on loopback; they start after it and publish nothing of their own."""
    gcs = compose["services"]["gcs"]
    assert gcs["networks"] == ["swarm"] and "swarm" in compose["networks"]
    for svc in _emulators(compose).values():
        assert svc["network_mode"] == "service:gcs"
        assert "ports" not in svc and "networks" not in svc
        assert "gcs" in svc["depends_on"]
        assert _parse(parser, svc["command"]).host == "127.0.0.1"


def test_emulator_ports_are_the_px4_layout(compose: dict[str, Any],
                                          parser: argparse.ArgumentParser) -> None:
    default = PortLayout.from_base()
    bound: dict[int, str] = {}
    for k, svc in sorted(_emulators(compose).items()):
        layout = _ports(_parse(parser, svc["command"]))  # what `swarmtrack sim` will open
        assert layout.api(k) == default.api(k), f"vehicle {k} API link"
        assert layout.gcs(k) == default.gcs(k), f"vehicle {k} GCS link"
        assert layout.sim()[0] == default.sim()[0], "truth goes to the one simulator port"
        for link, (_host, port) in (("api", layout.api(k)[1]), ("gcs", layout.gcs(k)[1]),
                                    ("sim", layout.sim()[1])):
            assert port not in bound, f"vehicle {k} {link} port {port} also {bound[port]}"
            bound[port] = f"vehicle {k} {link}"
    published = _published(compose["services"]["gcs"])
    udp = {(h, c) for h, c, proto in published if proto == "udp"}
    assert udp == {(default.gcs(k)[1][1],) * 2 for k in _emulators(compose)}
    assert (8000, 8000, "tcp") in published


def test_emulator_healthchecks_probe_their_own_vehicle(compose: dict[str, Any],
                                                       parser: argparse.ArgumentParser) -> None:
    """Issue 18: healthchecks meant "the process exists"; now "it streams": the probe
    (``swarmtrack probe``) sends a heartbeat to the vehicle's GCS link and waits for MAVLink
    from its system id."""
    for k, svc in _emulators(compose).items():
        layout = _ports(_parse(parser, svc["command"]))
        args = _parse(parser, _probe_command(svc))
        assert args.command == "probe"
        assert args.address == ("127.0.0.1", layout.gcs(k)[1][1]) and args.system == k + 1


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


def test_emulator_services_run_side_by_side_and_report_healthy(compose: dict[str, Any],
                                                              tmp_path: Path) -> None:
    """The three emulator commands, as compose runs them in one namespace, plus ``--duration``:
    they all open their links (no port clash) and each healthcheck turns from 1 (nothing
    streams) to 0 (its vehicle answers)."""
    emulators = _emulators(compose)
    ports = [p for k in emulators for p in (14580 + k, 18570 + k, 14521 + k)]
    busy = sorted(p for p in ports if not _port_free(p))
    assert not busy, f"the compose emulators' ports {busy} are in use on this host: free them"
    for svc in emulators.values():
        assert _healthy(svc) == 1
    key = tmp_path / "mavlink.key"  # the mounted key directory
    key.write_text("ab" * 32)
    procs = []
    try:
        for svc in emulators.values():
            argv = [str(key) if a == KEY_IN_CONTAINER else a for a in svc["command"][1:]]
            cmd = [sys.executable, "-m", "swarmtrack", *argv, "--duration", "30"]
            procs.append(subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE,
                                          stderr=subprocess.PIPE, text=True))
        for p in procs:
            assert p.stdout is not None
            line = p.stdout.readline()
            assert line.startswith("swarmtrack sim: paper, 1 vehicle(s)"), \
                (line, p.stderr.read() if p.poll() is not None and p.stderr else "")
        deadline = time.monotonic() + 10
        codes = [_healthy(svc) for svc in emulators.values()]
        while codes != [0] * len(codes) and time.monotonic() < deadline:
            time.sleep(0.2)
            codes = [_healthy(svc) for svc in emulators.values()]
        assert codes == [0] * len(emulators)
        assert all(p.poll() is None for p in procs)
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            p.wait(timeout=20)
            if p.stdout:
                p.stdout.close()
            if p.stderr:
                p.stderr.close()
    assert [p.returncode for p in procs] == [0] * len(procs)  # SIGTERM is a clean stop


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
    # it listens where every emulator sends: API links and the simulator channel
    from gcs.station import StationConfig

    config = StationConfig.local(len(_scenario_of(compose).uavs), args.base_port, args.host)
    for k, emu in _emulators(compose).items():
        layout = _ports(_parse(parser, emu["command"]))
        assert config.urls[k] == "udpin://{}:{}".format(*layout.api(k)[0]), f"vehicle {k}"
        assert config.sim_url == "udpin://{}:{}".format(*layout.sim()[0])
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
    published = {(str(c), proto) for _h, c, proto in _published(compose["services"]["gcs"])}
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
    it must refuse to start, naming it."""
    assert DOCKER_COMPOSE is not None
    env = {k: v for k, v in os.environ.items() if k != "SWARMTRACK_API_TOKEN"}
    ok = subprocess.run([DOCKER_COMPOSE, "-f", str(COMPOSE), "config"], cwd=ROOT,
                        env={**env, "SWARMTRACK_API_TOKEN": "t0ken"}, capture_output=True,
                        text=True, timeout=120)
    assert ok.returncode == 0, ok.stderr
    rendered = yaml.safe_load(ok.stdout)
    assert set(rendered["services"]) == set(yaml.safe_load(COMPOSE.read_text())["services"])
    assert rendered["services"]["gcs"]["environment"]["SWARMTRACK_API_TOKEN"] == "t0ken"
    refused = subprocess.run([DOCKER_COMPOSE, "-f", str(COMPOSE), "config"], cwd=ROOT, env=env,
                             capture_output=True, text=True, timeout=120)
    assert refused.returncode != 0 and "SWARMTRACK_API_TOKEN" in refused.stderr
