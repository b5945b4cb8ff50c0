"""The one place the ``swarmtrack`` command writes to the terminal.

stdout carries results, so that a script can read them: one JSON object per line
(:func:`json_line`), an aligned ``name: value`` table (:func:`table`) or text as it is
(:func:`text`). stderr carries what a person reads while the command runs: diagnostics and
notes prefixed with the command (``swarmtrack gcs: cannot open the links: …``,
:func:`error`, :func:`note`) and a progress line redrawn in place (:func:`status`).
Every write is flushed: the parent of a subprocess (``swarmtrack run``, the tests) reads
these lines as they come.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from tqdm import tqdm


def _strict(value: Any) -> Any:
    """``value`` with every non-finite float as ``null`` (JSON has no NaN: a figure over no
    steps, such as the estimation error of a mission that never acquired its target)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_strict(v) for v in value]
    return value


def json_line(record: Mapping[str, Any] | list[Any]) -> None:
    """``record`` as one line of strict JSON on stdout (non-finite figures ``null``)."""
    sys.stdout.write(json.dumps(_strict(record), allow_nan=False) + "\n")
    sys.stdout.flush()


def table(values: Mapping[str, Any], width: int = 28) -> None:
    """``name: value`` lines on stdout, names right-aligned to ``width``."""
    for name, value in values.items():
        sys.stdout.write(f"{name:>{width}}: {value}\n")
    sys.stdout.flush()


def columns(rows: list[Mapping[str, Any]]) -> str:
    """Rows of equal keys as a plain-text table, one header line and one line per row."""
    keys = list(rows[0]) if rows else []
    cells = [[str(r.get(k, "")) for k in keys] for r in rows]
    widths = [max([len(k)] + [len(c[i]) for c in cells]) for i, k in enumerate(keys)]
    lines = ["  ".join(k.rjust(w) for k, w in zip(keys, widths, strict=True))]
    lines += ["  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True)) for row in cells]
    return "\n".join(lines)


def text(content: str) -> None:
    """``content`` on stdout as it is (a newline added if it has none)."""
    sys.stdout.write(content if content.endswith("\n") else content + "\n")
    sys.stdout.flush()


def error(command: str, message: str) -> None:
    """A diagnostic on stderr: ``swarmtrack <command>: <message>``."""
    note(command, message)


def note(command: str, message: str) -> None:
    """Information for the operator on stderr (a token, the dashboard's address)."""
    prefix = "swarmtrack" if not command else f"swarmtrack {command}"
    sys.stderr.write(f"{prefix}: {message}\n")
    sys.stderr.flush()


def interactive() -> bool:
    """Whether a person watches stderr (a terminal): progress is drawn only then."""
    return sys.stderr.isatty()


def progress_bar(total: float, unit: str) -> tqdm[Any]:
    """A tqdm progress bar on stderr."""
    from tqdm import tqdm

    return tqdm(total=total, unit=unit, file=sys.stderr)


def status(line: str, *, redraw: bool) -> None:
    """A progress line on stderr: redrawn in place on a terminal (``\\r``), else one per call."""
    sys.stderr.write(f"\r{line}" if redraw else f"{line}\n")
    sys.stderr.flush()


def end_status() -> None:
    """End a redrawn progress line."""
    sys.stderr.write("\n")
    sys.stderr.flush()
