"""The API's process and the bench's load yield the CPU to the control loop
(``swarmtrack/priority.py``); Linux keeps the priority per thread, so each case runs on a
thread of its own and leaves the test's thread as it was."""

from __future__ import annotations

import os
import threading

import pytest

from swarmtrack.priority import lower_priority

pytestmark = pytest.mark.unit


def _on_a_thread(priority: str) -> tuple[str, int, int]:
    out: list[tuple[str, int, int]] = []

    def run() -> None:
        applied = lower_priority(priority)
        out.append((applied, os.sched_getscheduler(0), os.getpriority(os.PRIO_PROCESS, 0)))

    t = threading.Thread(target=run)
    t.start()
    t.join()
    return out[0]


@pytest.mark.skipif(not hasattr(os, "SCHED_IDLE"), reason="no SCHED_IDLE here")
def test_idle_is_sched_idle_on_that_thread_only() -> None:
    before = (os.sched_getscheduler(0), os.getpriority(os.PRIO_PROCESS, 0))
    applied, policy, _ = _on_a_thread("idle")
    assert applied == "idle" and policy == os.SCHED_IDLE
    assert (os.sched_getscheduler(0), os.getpriority(os.PRIO_PROCESS, 0)) == before


def test_nice_and_normal() -> None:
    base = os.getpriority(os.PRIO_PROCESS, 0)
    assert _on_a_thread("nice")[0] == "nice" and _on_a_thread("nice")[2] >= min(base + 10, 19)
    assert _on_a_thread("normal")[1:] == (os.sched_getscheduler(0), base)
    with pytest.raises(ValueError, match="priority must be one of"):
        lower_priority("realtime")
