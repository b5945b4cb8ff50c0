"""What every subcommand reads from its arguments the same way: the scenario and the signing
key. A bad one is reported (``swarmtrack <command>: <reason>``) and the caller exits 2."""

from __future__ import annotations

from pathlib import Path

from planner.config import Scenario, ScenarioError, load_scenario, resolve_scenario_path
from swarmlink.signing import SecretBytes, SigningKeyError, load_key
from swarmtrack import output


def scenario_from(command: str, name: str) -> tuple[Path, Scenario] | None:
    """The scenario file or shipped name ``name``, read and validated (None: reported)."""
    try:
        path = resolve_scenario_path(name)
        return path, load_scenario(path)
    except ScenarioError as err:
        output.error(command, str(err))
        return None


def signing_key_from(command: str, path: Path | None) -> tuple[bool, SecretBytes | None]:
    """``(ok, key)``: the key file's key, ``(True, None)`` without a file, ``(False, None)``
    for a file that cannot be used (reported)."""
    if path is None:
        return True, None
    try:
        return True, load_key(path)
    except SigningKeyError as err:
        output.error(command, str(err))
        return False, None
