"""The ``swarmtrack`` command: one entry point, a subcommand per job.

This module is the composition root: it only parses arguments and hands each subcommand to
a module of this package (``sim_command`` runs ``vehicle_sim``'s emulators, ``station_command``
the ground station with or without its REST API, ``commands`` the offline loop and the
benchmarks, and one module per tool). Every subcommand writes to the terminal through
:mod:`swarmtrack.output`.
Each subcommand's module is imported only when the parser is built or the command runs, so
that ``swarmtrack configure`` does not load FastAPI or pymavlink; the layering test reads
these module paths as imports.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence

# subcommand -> "module:function" taking (argparse.ArgumentParser) to add its arguments, and
# the handler "module:function" taking the parsed Namespace and returning an exit code.
_COMMANDS: dict[str, tuple[str, str, str]] = {
    "configure": ("swarmtrack.commands", "add_configure_args", "configure"),
    "simulate": ("swarmtrack.commands", "add_simulate_args", "simulate"),
    "bench": ("swarmtrack.commands", "add_bench_args", "bench"),
    "sim": ("swarmtrack.sim_command", "add_sim_args", "sim"),
    "gcs": ("swarmtrack.station_command", "add_gcs_args", "gcs"),
    "run": ("swarmtrack.run", "add_run_args", "run"),
    "evaluate": ("swarmtrack.evaluate", "add_evaluate_args", "evaluate"),
    "impair": ("swarmtrack.impair", "add_impair_args", "impair"),
    "report": ("swarmtrack.report", "add_report_args", "report"),
    "probe": ("swarmtrack.probe", "add_probe_args", "probe"),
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
    "probe": "exit 0 if a vehicle link answers with MAVLink (a healthcheck)",
}


def _resolve(module: str, name: str) -> Callable[..., object]:
    fn: Callable[..., object] = getattr(importlib.import_module(module), name)
    return fn


def build_parser(
        commands: dict[str, tuple[str, str, str]] | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="swarmtrack", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, add_args, _handler) in (commands or _COMMANDS).items():
        p = sub.add_parser(name, help=_HELP.get(name, ""))
        _resolve(module, add_args)(p)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    # the subcommand's own module only: `swarmtrack sim` starts in half a second, not after
    # importing the station, FastAPI and matplotlib for the other subcommands' arguments
    named = next((a for a in argv if not a.startswith("-")), None)
    commands = {named: _COMMANDS[named]} if named in _COMMANDS else _COMMANDS
    args = build_parser(commands).parse_args(argv)
    module, _add, handler = _COMMANDS[args.command]
    code = _resolve(module, handler)(args)
    return int(code) if isinstance(code, int) else 0


if __name__ == "__main__":
    sys.exit(main())
