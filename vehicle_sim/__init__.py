"""SITL-style MAVLink emulators of the scenario's UAVs (they look like PX4 on the wire).

Modules, from domain to transport:

- :mod:`vehicle_sim.params` — the vehicle's parameters, PX4 bytewise INT32 encoding.
- :mod:`vehicle_sim.vehicle` — one UAV: state machine, setpoint validation, inner loop, truth
  motion with process noise, navigation error, crashes (no sockets).
- :mod:`vehicle_sim.world` — the world: target truth, clock, radar sampling, random streams,
  and the lockstep handshake (its docstring is the protocol the ground station implements).
- :mod:`vehicle_sim.telemetry` — MAVLink messages from a vehicle (the ENU→NED boundary).
- :mod:`vehicle_sim.protocol` — a vehicle on its two links: commands, params, ping, streams.
- :mod:`vehicle_sim.link` — UDP endpoints and the garbage-proof per-datagram parser.
- :mod:`vehicle_sim.signing` — optional MAVLink 2 signing from a key file.
- :mod:`vehicle_sim.ports` — the PX4 SITL port layout.
- :mod:`vehicle_sim.server` — the selector loop running a world and all its links.

This package never imports ``gcs``; the dialect and the PX4 mode numbers both use live in
:mod:`swarmlink`; its command is
:mod:`swarmtrack.sim_command` (``swarmtrack sim``), its launcher for tests and benches
:mod:`swarmtrack.launch`, its benchmark :mod:`swarmtrack.bench_sim`.
"""
