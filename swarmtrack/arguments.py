"""What every subcommand reads from its arguments the same way: the scenario and the signing
key (``--signing-key FILE``, else the SWARMTRACK_SIGNING_KEY environment variable). A bad
one is reported (``swarmtrack <command>: <reason>``) and the caller exits 2."""

from __future__ import annotations

import argparse
import os
from collections.abc import Sequence
from pathlib import Path

from planner.config import (
    Scenario,
    ScenarioError,
    load_scenario,
    resolve_scenario_path,
    with_overrides,
)
from swarmlink.signing import (
    SIGNING_KEY_ENV,
    SecretBytes,
    SigningKeyError,
    key_from_text,
    load_key,
)
from swarmtrack import output


def add_set_arg(parser: argparse.ArgumentParser) -> None:
    """``--set SECTION.FIELD=VALUE`` (repeatable), on every command that takes a scenario."""
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                        help="override a scenario value, e.g. navigation.sigma_pitch_rad=0.0044 "
                             "(repeatable)")


def scenario_from(command: str, name: str,
                  overrides: Sequence[str] = ()) -> tuple[Path, Scenario] | None:
    """The scenario file or shipped name ``name``, read, changed by ``overrides``
    (``--set``) and validated (None: reported)."""
    try:
        path = resolve_scenario_path(name)
        scenario = load_scenario(path)
        return path, with_overrides(scenario, list(overrides)) if overrides else scenario
    except ScenarioError as err:
        output.error(command, str(err))
        return None


def signing_key_from(command: str, path: Path | None) -> tuple[bool, SecretBytes | None]:
    """``(ok, key)``: the key file's key; without a file, SIGNING_KEY_ENV's key if it is set,
    else ``(True, None)``; ``(False, None)`` for a key that cannot be used (reported)."""
    try:
        if path is None:
            text = os.environ.get(SIGNING_KEY_ENV)
            return True, None if text is None else key_from_text(text, SIGNING_KEY_ENV)
        return True, load_key(path)
    except SigningKeyError as err:
        output.error(command, str(err))
        return False, None
