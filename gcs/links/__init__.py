"""The ground station's MAVLink links: transport, protocol and domain kept apart.

- Transport (bytes ⇄ peers): :mod:`~gcs.links.transport` (interface), :mod:`~gcs.links.udp`,
  :mod:`~gcs.links.tcp`, :mod:`~gcs.links.fake` (in-memory, for tests); URLs parsed by
  :func:`~gcs.links.urls.parse_link_url` and opened by :func:`~gcs.links.factory.open_transport`.
- Protocol (bytes ⇄ messages, signing, rejections): :mod:`~gcs.links.codec`.
- Domain (vehicles, commands, telemetry, health): :mod:`~gcs.links.link`,
  :mod:`~gcs.links.vehicle`, :mod:`~gcs.links.telemetry`, :mod:`~gcs.links.health`,
  :mod:`swarmlink.px4`.
- The NED ⇄ ENU boundary: :mod:`~gcs.links.boundary` (the only module that speaks ENU).

Typical use by the loop::

    link = await GcsLink.open("udpin://0.0.0.0:14540", clock=clock)
    uav = await link.wait_vehicle(1, timeout_s=10)
    await uav.set_px4_mode(Px4MainMode.OFFBOARD)
    await uav.arm()
    async with link.subscribe("ODOMETRY", "RADAR") as stream:
        async for msg in stream: ...
    await send_velocity_enu(uav, [20.0, 0.0, 0.0], 0.0)
    uav.health().rtt_s
"""

from gcs.links.boundary import (
    NedVelocitySetpoint,
    UavPoseEnu,
    attitude_to_enu,
    local_position_ned_to_enu,
    odometry_to_enu,
    send_velocity_enu,
    uav_input_to_ned,
    velocity_command_to_ned,
)
from gcs.links.codec import MavCodec, Rejections, SigningConfig
from gcs.links.errors import (
    BoundaryError,
    CommandDenied,
    CommandError,
    CommandTimeout,
    LinkError,
    LinkUrlError,
    NoPeerError,
    TransportClosed,
    TransportError,
    VehicleNotFound,
)
from gcs.links.factory import open_transport
from gcs.links.fake import MockTransport, fake_pair
from gcs.links.health import LinkHealth
from gcs.links.link import Conflict, GcsLink, Rebind
from gcs.links.telemetry import Subscription, Telemetry
from gcs.links.transport import Datagram, Transport
from gcs.links.urls import LinkUrl, parse_link_url
from gcs.links.vehicle import CommandAck, VehicleLink
from swarmlink.px4 import Px4AutoSubMode, Px4MainMode, px4_custom_mode, px4_mode_from_custom

__all__ = [
    "BoundaryError", "CommandAck", "CommandDenied", "CommandError", "CommandTimeout", "Conflict",
    "Datagram", "GcsLink", "LinkError", "LinkHealth", "LinkUrl", "LinkUrlError", "MavCodec",
    "MockTransport", "NedVelocitySetpoint", "NoPeerError", "Px4AutoSubMode", "Px4MainMode",
    "Rebind", "Rejections", "SigningConfig", "Subscription", "Telemetry", "Transport",
    "TransportClosed", "TransportError", "UavPoseEnu", "VehicleLink", "VehicleNotFound",
    "attitude_to_enu", "fake_pair", "local_position_ned_to_enu", "odometry_to_enu",
    "open_transport", "parse_link_url", "px4_custom_mode", "px4_mode_from_custom",
    "send_velocity_enu", "uav_input_to_ned", "velocity_command_to_ned",
]
