"""Stopping a long-running command cleanly on Ctrl-C and SIGTERM."""

from __future__ import annotations

import asyncio
import contextlib
import signal
from collections.abc import Callable, Iterator

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def on_stop_signals(callback: Callable[[], None]) -> Iterator[None]:
    """While inside, SIGINT and SIGTERM call ``callback`` on the running event loop."""
    loop = asyncio.get_running_loop()
    for s in STOP_SIGNALS:
        loop.add_signal_handler(s, callback)
    try:
        yield
    finally:
        for s in STOP_SIGNALS:
            loop.remove_signal_handler(s)
