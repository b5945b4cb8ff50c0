"""House rules that are not code: CI, the pre-commit hook and the README agree, and the
product's packages write to the terminal only through :mod:`swarmtrack.output`."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest
import yaml

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("planner", "swarmlink", "vehicle_sim", "gcs", "api", "swarmtrack")


def test_pre_commit_runs_what_ci_runs() -> None:
    hooks = [h for repo in yaml.safe_load((ROOT / ".pre-commit-config.yaml").read_text())["repos"]
             for h in repo["hooks"]]
    assert [h["entry"] for h in hooks] == [".ci/lint"]
    ci = (ROOT / ".ci" / "run").read_text()
    assert re.search(r"^\.ci/lint$", ci, re.M)
    lint = (ROOT / ".ci" / "lint").read_text()
    assert "ruff check ." in lint
    checked = {p for line in lint.splitlines() if line.startswith("mypy ")
               for p in line.split()[1:]}
    assert checked == set(PACKAGES)


def test_ci_runs_the_readmes_test_command() -> None:
    readme = (ROOT / "README.md").read_text()
    block = readme.split("## Quick start", 1)[1].split("```", 2)[1]
    commands = [line for line in block.splitlines() if line.strip() and "bash" not in line]
    assert len(commands) == 2, commands
    test_cmd = commands[1].split("&&")[-1].strip().replace(".venv/bin/", "")
    assert test_cmd == "python -m pytest -q"
    assert "python -m pytest -q" in (ROOT / ".ci" / "run").read_text()


def _terminal_writes(source: str) -> list[int]:
    lines = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) \
                and node.func.id == "print":
            lines.append(node.lineno)
        if isinstance(node, ast.Attribute) and node.attr in ("stdout", "stderr") \
                and isinstance(node.value, ast.Name) and node.value.id == "sys":
            lines.append(node.lineno)
    return lines


def test_only_the_output_helper_writes_to_the_terminal() -> None:
    bad = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            rel = path.relative_to(ROOT).as_posix()
            if rel in ("swarmtrack/output.py", "swarmlink/swarmtrack.py"):  # helper; generated
                continue
            hits = _terminal_writes(path.read_text(encoding="utf-8"))
            if hits:
                bad[rel] = hits
    assert not bad, bad


def test_the_check_sees_a_dodge() -> None:
    assert _terminal_writes("import sys\nsys.stdout.write('x')\n") == [2]
    assert _terminal_writes("print('x')  # noqa: T201\n") == [1]
