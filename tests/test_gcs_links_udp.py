"""End to end over real sockets on 127.0.0.1 with ephemeral ports (every wait bounded)."""

from __future__ import annotations

import asyncio
import time

import pytest
from pymavlink.dialects.v20 import common as dialect

from gcs.links import GcsLink, MavCodec, open_transport
from gcs.links.transport import Transport

pytestmark = pytest.mark.integration


async def _vehicle_loop(transport: Transport, codec: MavCodec) -> None:
    """Answer every COMMAND_LONG with ACCEPTED; send a HEARTBEAT first."""
    hb = codec.factory.heartbeat_encode(1, 12, 0, 0, 4)
    await transport.send(codec.pack(hb))
    while True:
        datagram = await transport.recv()
        for msg in codec.unpack(datagram.data, datagram.peer):
            if msg.get_type() == "COMMAND_LONG":
                ack = codec.factory.command_ack_encode(msg.command, 0, 0, 0, 255, 190)
                await transport.send(codec.pack(ack), datagram.peer)


def test_udpin_gcs_with_udpout_vehicle() -> None:
    async def run() -> None:
        link = await GcsLink.open("udpin://127.0.0.1:0", clock=time.monotonic, dialect=dialect,
                                  heartbeat_period_s=0.05)
        port = link.transport.local_address[1]
        vt = await open_transport(f"udpout://127.0.0.1:{port}")
        codec = MavCodec(dialect, system_id=3, component_id=1)
        task = asyncio.create_task(_vehicle_loop(vt, codec))
        try:
            uav = await link.wait_vehicle(3, timeout_s=2.0)
            assert uav.address == vt.local_address
            ack = await asyncio.wait_for(uav.arm(timeout_s=0.3), 3.0)
            assert ack.attempts == 1
            await asyncio.sleep(0.12)
            assert link.heartbeats_sent >= 2
            assert uav.health().heartbeat_age_s is not None
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
            await vt.close()
            await link.close()

    asyncio.run(run())


def test_tcp_client_link() -> None:
    async def run() -> None:
        codec = MavCodec(dialect, system_id=4, component_id=1, stream=True)

        async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            hb = codec.pack(codec.factory.heartbeat_encode(1, 12, 0, 0, 4))
            writer.write(hb[:5])  # a frame split across TCP segments
            await writer.drain()
            await asyncio.sleep(0.01)
            writer.write(hb[5:])
            await writer.drain()
            while data := await reader.read(4096):
                for msg in codec.unpack(data, ("gcs", 0)):
                    if msg.get_type() == "COMMAND_LONG":
                        ack = codec.factory.command_ack_encode(msg.command, 0, 0, 0, 255, 190)
                        writer.write(codec.pack(ack))
                        await writer.drain()
            writer.close()

        server = await asyncio.start_server(serve, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        link = await GcsLink.open(f"tcp://127.0.0.1:{port}", clock=time.monotonic,
                                  dialect=dialect, heartbeat_period_s=None)
        try:
            uav = await link.wait_vehicle(4, timeout_s=2.0)
            await asyncio.wait_for(uav.disarm(timeout_s=0.3), 3.0)
            assert link.rejections().total == 0
        finally:
            await link.close()
            server.close()
            await server.wait_closed()

    asyncio.run(run())
