"""The dependency rule of the layout (README, *Layout*), checked on every import the code makes.

``planner`` and ``swarmlink`` import no project package; ``vehicle_sim`` and ``gcs`` import
those two and never each other; ``api`` adds ``gcs``; ``swarmtrack`` (the command and the tools
around the system) may import them all. An import is an ``import`` statement, or a module path
given as a string that names a project module (``importlib.import_module("gcs.x")``, the
command table of ``swarmtrack.cli``), so lazy imports keep the rule too.
"""

from __future__ import annotations

import ast
import importlib.util
import re
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = {"planner", "swarmlink", "vehicle_sim", "gcs", "api", "swarmtrack"}
ALLOWED = {
    "planner": set(),
    "swarmlink": set(),
    "vehicle_sim": {"planner", "swarmlink"},
    "gcs": {"planner", "swarmlink"},
    "api": {"gcs", "planner", "swarmlink"},
    "swarmtrack": PACKAGES,
}
_MODULE_PATH = re.compile(r"^([a-z_]+)(\.[a-z_0-9]+)+$")


def _is_module(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


def imported_packages(source: str) -> set[str]:
    """The project packages a module's source imports, by statement or by module path."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            m = _MODULE_PATH.match(node.value)
            if m and m.group(1) in PACKAGES and _is_module(node.value):
                out.add(m.group(1))
    return out & PACKAGES


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_package_imports_follow_the_layout(package: str) -> None:
    bad = {}
    for path in (ROOT / package).rglob("*.py"):
        hit = imported_packages(path.read_text(encoding="utf-8")) - ALLOWED[package] - {package}
        if hit:
            bad[str(path.relative_to(ROOT))] = sorted(hit)
    assert not bad, bad


def test_a_lazy_import_by_module_path_counts() -> None:
    source = 'import importlib\nfn = importlib.import_module("vehicle_sim.world")\n'
    assert imported_packages(source) == {"vehicle_sim"}
    table = '_COMMANDS = {"sim": ("swarmtrack.sim_command", "add", "run")}\n'
    assert imported_packages(table) == {"swarmtrack"}
    assert imported_packages('x = "gcs.no_such_module"\n') == set()


def test_no_test_module_imports_another() -> None:
    bad = {}
    for path in (ROOT / "tests").rglob("test_*.py"):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and (
                    node.module.split(".")[-1].startswith("test_")):
                bad[str(path.relative_to(ROOT))] = node.module
    assert not bad, bad
