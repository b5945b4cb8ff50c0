"""The ``swarmtrack`` command: one entry point, a subcommand per job.

This module is the composition root: it only parses arguments and hands each subcommand to
the package that owns it (``vehicle_sim`` for emulators, ``gcs`` for the ground station and the
offline loop, ``api`` for the service); imports are lazy so that ``swarmtrack configure`` does
not load FastAPI or pymavlink.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from collections.abc import Callable, Sequence

# subcommand -> "module:function" taking (argparse.ArgumentParser) to add its arguments, and
# the handler "module:function" taking the parsed Namespace and returning an exit code.
_COMMANDS: dict[str, tuple[str, str, str]] = {
    "configure": ("swarmtrack.commands", "add_configure_args", "configure"),
    "simulate": ("swarmtrack.commands", "add_simulate_args", "simulate"),
    "bench": ("swarmtrack.commands", "add_bench_args", "bench"),
    "sim": ("vehicle_sim.cli", "add_sim_args", "sim"),
    "gcs": ("api.serve", "add_serve_args", "serve"),
    "run": ("swarmtrack.run", "add_run_args", "run"),
    "evaluate": ("swarmtrack.evaluate", "add_evaluate_args", "evaluate"),
    "impair": ("swarmtrack.impair", "add_impair_args", "impair"),
    "report": ("swarmtrack.report", "add_report_args", "report"),
}

_HELP = {
    "configure": "print the formation the optimiser chooses at t = 0",
    "simulate": "run the offline closed loop (truth, estimation, formation, control)",
    "bench": "print speed figures (estimation, control, sim, e2e)",
    "sim": "run the scenario's MAVLink vehicle emulators",
    "gcs": "run the ground station (and with --api-port its REST API) against the vehicles",
    "run": "fly emulators, ground station and API in one command, then write the report",
    "evaluate": "run the paper's comparisons over seeds (process pool or Dask)",
    "impair": "UDP impairment proxy (loss, delay, jitter, duplication, reordering, corruption)",
    "report": "write figures and an HTML summary of a mission directory",
}


def _resolve(module: str, name: str) -> Callable[..., object]:
    fn: Callable[..., object] = getattr(importlib.import_module(module), name)
    return fn


def build_parser(available: dict[str, tuple[str, str, str]] | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="swarmtrack", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, add_args, _handler) in (available or _available()).items():
        p = sub.add_parser(name, help=_HELP.get(name, ""))
        _resolve(module, add_args)(p)
    return parser


def _available() -> dict[str, tuple[str, str, str]]:
    """Subcommands whose modules exist in this checkout."""
    out = {}
    for name, spec in _COMMANDS.items():
        if importlib.util.find_spec(spec[0]) is not None:
            out[name] = spec
    return out


def main(argv: Sequence[str] | None = None) -> int:
    available = _available()
    args = build_parser(available).parse_args(argv)
    module, _add, handler = available[args.command]
    code = _resolve(module, handler)(args)
    return int(code) if isinstance(code, int) else 0


if __name__ == "__main__":
    sys.exit(main())
