"""Giving the control loop the CPU first: lower the calling thread's scheduling priority.

``idle`` — Linux's ``SCHED_IDLE``: the thread runs only on CPU time no normal thread wants,
and a waking normal thread (the station's control step) preempts it at once; it still gets
every idle cycle, so an API at ``idle`` serves as much as before on a machine with CPU to
spare (``docs/measurements.md#api-load``). ``nice`` — niceness 10 (also where ``SCHED_IDLE``
does not exist). ``normal`` — unchanged.

Linux keeps both per thread: the threads the caller starts afterwards inherit them, the
ones that run already do not. So a process lowers itself after starting what must keep the
normal priority (the API's fork server, from which every mission's station is forked).
"""

from __future__ import annotations

import os

PRIORITIES = ("idle", "nice", "normal")
NICENESS = 10


def lower_priority(priority: str) -> str:
    """Apply ``priority`` (one of :data:`PRIORITIES`) to the calling thread; returns what was
    applied (``idle`` falls back to ``nice`` where the system has no ``SCHED_IDLE``)."""
    if priority not in PRIORITIES:
        raise ValueError(f"priority must be one of {PRIORITIES}, not {priority!r}")
    if priority == "normal":
        return "normal"
    if priority == "idle" and hasattr(os, "SCHED_IDLE"):
        try:
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
            return "idle"
        except OSError:
            pass
    os.nice(NICENESS)
    return "nice"
