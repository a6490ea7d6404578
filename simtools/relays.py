"""Relays that sit between the companion and the vehicle, to cut links on purpose.

:class:`UdpRelay` forwards MAVLink datagrams between a vehicle that sends to
``vehicle_port`` (``udpout``) and a companion listening on ``companion_port``
(``udpin``); :meth:`UdpRelay.cut` drops everything both ways for a while, as a
radio fade would. It also notes every SET_POSITION_TARGET_LOCAL_NED (time and content) on its
way to the vehicle, so a test can read
the setpoint stream as the vehicle's socket sees it. The relay runs in its own
thread and loop but in the test's process, beside the companion: it adds
microseconds, but a stall of that whole process (a CPU starved by its
neighbours) delays the relay's notes too, so a gap seen here can belong to the
companion's process as well as to the link.

:class:`TcpRelay` forwards a TCP service (the camera's HTTP stream);
:meth:`TcpRelay.stop` closes it, as a camera that died would.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

_SETPOINT_ID = 84  # SET_POSITION_TARGET_LOCAL_NED


@dataclass(frozen=True)
class RelayedSetpoint:
    """A SET_POSITION_TARGET_LOCAL_NED as it reached the vehicle: local monotonic
    seconds, its frame, velocity (m/s, in that frame) and yaw rate (rad/s)."""

    time_s: float
    frame: int
    vx_m_s: float
    vy_m_s: float
    vz_m_s: float
    yaw_rate_rad_s: float

    @property
    def horizontal_m_s(self) -> float:
        return math.hypot(self.vx_m_s, self.vy_m_s)


class _LoopThread:
    """An event loop in a daemon thread; ``call`` runs a function on it and waits."""

    def __init__(self, name: str) -> None:
        self.loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self.loop.run_forever, name=name, daemon=True)
        self._thread.start()

    def run(self, coro: Any, timeout_s: float = 10.0) -> Any:
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout_s)

    def call(self, fn: Callable[[], Any]) -> Any:
        async def wrapped() -> Any:
            return fn()

        return self.run(wrapped())

    def close(self) -> None:
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(5.0)
        self.loop.close()


class UdpRelay:
    """vehicle (udpout to ``vehicle_port``) <-> relay <-> companion (udpin ``companion_port``)."""

    def __init__(self, vehicle_port: int, companion_port: int) -> None:
        self.vehicle_port = vehicle_port
        self.companion_port = companion_port
        self._cut_until = 0.0
        self.setpoints: list[RelayedSetpoint] = []
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self._vehicle_addr: tuple[str, int] | None = None
        self._thread: _LoopThread | None = None
        self._to_companion: asyncio.DatagramTransport | None = None
        self._to_vehicle: asyncio.DatagramTransport | None = None

    def _cut(self) -> bool:
        return time.monotonic() < self._cut_until

    def start(self) -> UdpRelay:
        self._thread = _LoopThread("udp-relay")
        self._thread.run(self._open())
        return self

    async def _open(self) -> None:
        loop = asyncio.get_running_loop()
        relay = self

        class FromVehicle(asyncio.DatagramProtocol):
            def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
                relay._vehicle_addr = addr
                if not relay._cut() and relay._to_companion is not None:
                    relay._to_companion.sendto(data, ("127.0.0.1", relay.companion_port))

        class FromCompanion(asyncio.DatagramProtocol):
            def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
                if relay._cut() or relay._vehicle_addr is None or relay._to_vehicle is None:
                    return
                relay._note(data)
                relay._to_vehicle.sendto(data, relay._vehicle_addr)

        self._to_vehicle, _ = await loop.create_datagram_endpoint(
            FromVehicle, local_addr=("127.0.0.1", self.vehicle_port)
        )
        self._to_companion, _ = await loop.create_datagram_endpoint(
            FromCompanion, local_addr=("127.0.0.1", 0)
        )

    def _note(self, data: bytes) -> None:
        now = time.monotonic()
        with contextlib.suppress(Exception):  # a garbled datagram is the vehicle's problem
            for msg in self._parser.parse_buffer(data) or ():
                if msg.get_msgId() == _SETPOINT_ID:
                    self.setpoints.append(
                        RelayedSetpoint(
                            now,
                            int(msg.coordinate_frame),
                            float(msg.vx),
                            float(msg.vy),
                            float(msg.vz),
                            float(msg.yaw_rate),
                        )
                    )

    def cut(self, duration_s: float) -> None:
        """Drop every datagram both ways for ``duration_s`` from now."""
        self._cut_until = time.monotonic() + duration_s

    def close(self) -> None:
        if self._thread is None:
            return

        def shut() -> None:
            for transport in (self._to_vehicle, self._to_companion):
                if transport is not None:
                    transport.close()

        self._thread.call(shut)
        self._thread.close()
        self._thread = None

    def __enter__(self) -> UdpRelay:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


class TcpRelay:
    """``listen_port`` -> ``target_port`` on 127.0.0.1; :meth:`stop` kills it."""

    def __init__(self, target_port: int, listen_port: int = 0) -> None:
        self.target_port = target_port
        self.port = listen_port
        self._thread: _LoopThread | None = None
        self._server: asyncio.Server | None = None
        self._writers: list[asyncio.StreamWriter] = []
        self.stopped_at_s: float | None = None

    def start(self) -> TcpRelay:
        self._thread = _LoopThread("tcp-relay")
        self._thread.run(self._open())
        return self

    async def _open(self) -> None:
        self._server = await asyncio.start_server(self._client, "127.0.0.1", self.port)
        self.port = self._server.sockets[0].getsockname()[1]

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self.target_port)
        except OSError:
            writer.close()
            return
        self._writers += [writer, up_writer]

        async def pump(src: asyncio.StreamReader, dst: asyncio.StreamWriter) -> None:
            with contextlib.suppress(OSError, asyncio.IncompleteReadError):
                while data := await src.read(65536):
                    dst.write(data)
                    await dst.drain()
            dst.close()

        async with asyncio.TaskGroup() as tg:
            tg.create_task(pump(reader, up_writer), name="relay-up")
            tg.create_task(pump(up_reader, writer), name="relay-down")

    def stop(self) -> None:
        """Close the listener and every connection (the camera is gone)."""
        if self._thread is None or self.stopped_at_s is not None:
            return

        def shut() -> None:
            if self._server is not None:
                self._server.close()
            for w in self._writers:
                w.close()

        self._thread.call(shut)
        self.stopped_at_s = time.monotonic()

    def close(self) -> None:
        self.stop()
        if self._thread is not None:
            self._thread.close()
            self._thread = None

    def __enter__(self) -> TcpRelay:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
