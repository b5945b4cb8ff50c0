"""What the tests share: the tiers and the fixtures that several modules use.

Tiers (``pyproject.toml`` registers the markers; each test module declares one in
``pytestmark``, and a test may add ``slow``):

==============  ===============================================================  ============
marker          what it may do                                                   run it with
==============  ===============================================================  ============
``unit``        in process: no sockets bound or connected, no subprocesses       ``-m unit``
``integration`` real UDP/TCP on 127.0.0.1, subprocesses, MAVSDK/MAVProxy, a      ``-m integration``
                browser
``slow``        full-length missions and studies (minutes each)                  ``-m slow``
==============  ===============================================================  ============

The rules are enforced here, not only stated: a test with no tier, or ``unit`` together with
``integration`` or ``slow``, is a collection error, and a ``unit`` test that binds or connects
a socket or starts a subprocess fails with :class:`TierViolation`.

Shared helpers live in ``tests/support/`` (imported as modules); reference implementations
used as oracles in ``tests/oracles/``. No test module imports another test module
(``tests/test_layering.py``).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from planner.tracking_problem import TrackingProblem
from tests.support.cilqg_cases import paper_problem

TIERS = ("unit", "integration", "slow")
REPOSITORY = Path(__file__).resolve().parent.parent


class TierViolation(AssertionError):
    """A ``unit`` test reached for the network or a subprocess."""


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    bad: list[str] = []
    for item in items:
        tiers = {t for t in TIERS if item.get_closest_marker(t) is not None}
        if not tiers:
            bad.append(f"{item.nodeid}: no tier marker (one of {', '.join(TIERS)})")
        elif "unit" in tiers and len(tiers) > 1:
            bad.append(f"{item.nodeid}: 'unit' with {sorted(tiers - {'unit'})}")
    if bad:
        raise pytest.UsageError("test tiers:\n  " + "\n  ".join(bad))


def _refuse(what: str) -> Any:
    def refuse(*_args: Any, **_kwargs: Any) -> Any:
        raise TierViolation(f"a unit test may not {what}; mark the module 'integration'")
    return refuse


def _popen_for_the_build_cache_only(original: Any) -> Any:
    # planner.compiled runs the C compiler once per machine to fill its cache: a build step,
    # not part of what a test exercises; any other subprocess is refused.
    def popen(self: subprocess.Popen[Any], *args: Any, **kwargs: Any) -> None:
        frame = sys._getframe(1)
        while frame is not None:
            if frame.f_globals.get("__name__") == "planner.compiled":
                return original(self, *args, **kwargs)
            frame = frame.f_back
        raise TierViolation("a unit test may not start a subprocess; mark the module "
                            "'integration'")
    return popen


@pytest.fixture(autouse=True)
def _unit_tier_is_in_process(request: pytest.FixtureRequest,
                             monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    # socketpair() (asyncio's self-pipe) stays allowed: it neither binds nor connects.
    if request.node.get_closest_marker("unit") is not None:
        for name in ("bind", "connect", "connect_ex"):
            monkeypatch.setattr(socket.socket, name, _refuse(f"socket.{name}"))
        monkeypatch.setattr(subprocess.Popen, "__init__",
                            _popen_for_the_build_cache_only(subprocess.Popen.__init__))
    yield


@pytest.fixture(autouse=True)
def _in_the_repository(request: pytest.FixtureRequest) -> Iterator[None]:
    """Every test starts in the repository's root (the tests name scenario files relative to
    it, so ``pytest`` may be run from anywhere) and must leave the working directory as it
    found it: a test that moves it fails by name, and the next one starts at the root again."""
    if Path.cwd() != REPOSITORY:
        os.chdir(REPOSITORY)
    yield
    try:
        left = Path.cwd()
    except FileNotFoundError:  # the directory it moved to is gone
        left = None
    if left != REPOSITORY:
        os.chdir(REPOSITORY)
        pytest.fail(f"{request.node.nodeid} left the working directory at {left}")


@pytest.fixture(scope="module")
def problem() -> TrackingProblem:
    """The tracking problem of the paper's scenario (CasADi functions built once per module)."""
    return paper_problem()
