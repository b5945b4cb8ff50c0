"""UDP port layout of the emulated swarm, PX4 SITL's by default.

Vehicle ``k`` (0-based, MAVLink system ``k + 1``):

================  ==========================  =========================
link              sends to ``host:``          listens on ``host:``
================  ==========================  =========================
API (offboard)    ``api_port + k`` (14540+k)  ``api_listen_port + k`` (14580+k)
GCS               ``gcs_port`` (14550)        ``gcs_listen_port + k`` (18570+k)
================  ==========================  =========================

The simulator channel (truth and lockstep clock, system ``SIM_SYSTEM_ID``) sends to
``sim_port`` (14520) and listens on ``sim_listen_port`` (14521).

``base_port = B`` shifts the whole layout: API ``B + k`` / ``B + 40 + k``, GCS ``B + 10`` /
``B + 4030 + k``, simulator ``B − 20`` / ``B − 19`` (B = 14540 gives the defaults). As in
PX4, more than 10 vehicles make API send ports run into the GCS port, and more than 40 run
them into the API listen ports. :meth:`PortLayout.for_swarm` keeps PX4's layout up to 10
vehicles and beyond spreads it (:meth:`PortLayout.spread`: API ``B + k`` / ``B + W + k``, GCS
``B + 2W`` / ``B + 4030 + k`` with ``W = max(40, n)`` rounded up to 10), for up to
``MAX_SPREAD_VEHICLES``; :meth:`PortLayout.arguments` gives it to ``swarmtrack sim`` as
explicit ports. Like PX4, each link also sends to the last address that sent it a valid message, so
clients that do not bind the well-known port still get answers.

``bind_host`` (default: ``host``) is the address the sockets bind: in a container network the
emulators bind ``0.0.0.0`` and send to the station by its service name (``host``, resolved
once to an address by the caller).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

DEFAULT_BASE_PORT = 14540
#: vehicles PX4's layout holds before vehicle 10's API send port is the GCS port (B + 10)
PX4_LAYOUT_VEHICLES = 10
#: the spread layout's GCS listen ports (B + 4030 + k) stay above its other ports up to this
MAX_SPREAD_VEHICLES = 1000


@dataclass(frozen=True)
class PortLayout:
    host: str = "127.0.0.1"
    api_port: int = 14540
    api_listen_port: int = 14580
    gcs_port: int = 14550
    gcs_listen_port: int = 18570
    sim_port: int = 14520
    sim_listen_port: int = 14521
    bind_host: str | None = None

    @classmethod
    def from_base(cls, base_port: int = DEFAULT_BASE_PORT, host: str = "127.0.0.1",
                  bind_host: str | None = None) -> PortLayout:
        b = base_port
        return cls(host, b, b + 40, b + 10, b + 4030, b - 20, b - 19, bind_host)

    @classmethod
    def spread(cls, n_vehicles: int, base_port: int = DEFAULT_BASE_PORT,
               host: str = "127.0.0.1", bind_host: str | None = None) -> PortLayout:
        """PX4's layout with room for ``n_vehicles``: the API listen ports ``W`` above the
        send ports and the GCS port ``2W`` above ``B`` (``W = max(40, n)``, rounded up to 10)."""
        if not 0 < n_vehicles <= MAX_SPREAD_VEHICLES:
            raise ValueError(f"{n_vehicles} vehicles: the spread layout holds 1 to "
                             f"{MAX_SPREAD_VEHICLES}")
        b, w = base_port, 10 * math.ceil(max(40, n_vehicles) / 10)
        return cls(host, b, b + w, b + 2 * w, b + 4030, b - 20, b - 19, bind_host)

    @classmethod
    def for_swarm(cls, n_vehicles: int, base_port: int = DEFAULT_BASE_PORT,
                  host: str = "127.0.0.1", bind_host: str | None = None) -> PortLayout:
        """PX4's layout (:meth:`from_base`) for up to ``PX4_LAYOUT_VEHICLES`` vehicles, where
        it has no collision, else :meth:`spread`."""
        if n_vehicles <= PX4_LAYOUT_VEHICLES:
            return cls.from_base(base_port, host, bind_host)
        return cls.spread(n_vehicles, base_port, host, bind_host)

    def ports(self, n_vehicles: int) -> list[int]:
        """Every UDP port the layout uses for vehicles ``0 … n_vehicles − 1``."""
        out = [self.gcs_port, self.sim_port, self.sim_listen_port]
        for k in range(n_vehicles):
            out += [self.api_port + k, self.api_listen_port + k, self.gcs_listen_port + k]
        return out

    def arguments(self) -> list[str]:
        """The layout as ``swarmtrack sim`` options (explicit ports, host aside)."""
        return ["--api-port", str(self.api_port), "--api-listen-port", str(self.api_listen_port),
                "--gcs-port", str(self.gcs_port), "--gcs-listen-port", str(self.gcs_listen_port),
                "--sim-port", str(self.sim_port), "--sim-listen-port", str(self.sim_listen_port)]

    @property
    def local_host(self) -> str:
        return self.host if self.bind_host is None else self.bind_host

    def api(self, k: int) -> tuple[tuple[str, int], tuple[str, int]]:
        """(remote, local) addresses of vehicle ``k``'s API link."""
        return (self.host, self.api_port + k), (self.local_host, self.api_listen_port + k)

    def gcs(self, k: int) -> tuple[tuple[str, int], tuple[str, int]]:
        """(remote, local) addresses of vehicle ``k``'s GCS link."""
        return (self.host, self.gcs_port), (self.local_host, self.gcs_listen_port + k)

    def sim(self) -> tuple[tuple[str, int], tuple[str, int]]:
        """(remote, local) addresses of the simulator channel."""
        return (self.host, self.sim_port), (self.local_host, self.sim_listen_port)

    def describe(self, indices: list[int]) -> dict[str, object]:
        """The ports used by vehicles ``indices``, for the start line."""
        return {
            "host": self.host,
            "bind_host": self.local_host,
            "api_ports": [self.api_port + k for k in indices],
            "api_listen_ports": [self.api_listen_port + k for k in indices],
            "gcs_port": self.gcs_port,
            "gcs_listen_ports": [self.gcs_listen_port + k for k in indices],
            "sim_port": self.sim_port,
            "sim_listen_port": self.sim_listen_port,
        }
