"""The ``swarmtrack`` command and the tools around the system.

This package is the composition root: the only one that may import every other
(``tests/test_layering.py``). It holds what is neither numerics, emulator nor ground station:

- :mod:`swarmtrack.cli` — the console command: one subcommand per job.
- :mod:`swarmtrack.output` — every write to the terminal (results on stdout, notes on stderr).
- :mod:`swarmtrack.sim_command`, :mod:`swarmtrack.station_command` — ``swarmtrack sim`` (the
  emulators of :mod:`vehicle_sim`) and ``swarmtrack gcs`` (the station of :mod:`gcs`, with
  :mod:`api` when ``--api-port`` is given).
- :mod:`swarmtrack.commands` — ``configure``, ``simulate`` and ``bench``.
- :mod:`swarmtrack.offline` — the closed loop in one process (truth, estimation, formation,
  control), seeded: what ``simulate`` and the study run.
- :mod:`swarmtrack.evaluate` — the reproduction study over seeds (process pool or Dask).
- :mod:`swarmtrack.run` — emulators, station and API as child processes, then the report.
- :mod:`swarmtrack.report` — figures and ``report.html`` of a mission directory.
- :mod:`swarmtrack.impair` — the UDP impairment proxy (loss, delay, jitter, …).
- :mod:`swarmtrack.launch` — start emulators from Python (tests, benches).
- :mod:`swarmtrack.bench`, :mod:`swarmtrack.bench_sim`, :mod:`swarmtrack.bench_e2e` — the
  speed figures.
"""
