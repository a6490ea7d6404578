"""Relays that sit between the companion and the vehicle, to cut links on purpose.

:class:`UdpRelay` forwards MAVLink datagrams between a vehicle that sends to
``vehicle_port`` (``udpout``) and a companion listening on ``companion_port``
(``udpin``); :meth:`UdpRelay.cut` drops everything both ways for a while, as a
radio fade would. It also notes every SET_POSITION_TARGET_LOCAL_NED (time and content) on its
way to the vehicle, so a test can read
the setpoint stream as the companion put it on the link. Each note is stamped
with the kernel's receive time of its datagram (``SO_TIMESTAMPNS``, Linux), not
with the time the relay's Python code got round to reading it: the relay is a
thread in the test's process, beside the companion, and waits on that process's
interpreter lock, so a read-time stamp would show the relay's own scheduling as
gaps in the companion's stream. Over loopback the kernel's receive time is the
companion's send time to within microseconds. Where the kernel gives no stamp
(another OS), the read time stands in.

:class:`TcpRelay` forwards a TCP service (the camera's HTTP stream);
:meth:`TcpRelay.stop` closes it, as a camera that died would.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

_SETPOINT_ID = 84  # SET_POSITION_TARGET_LOCAL_NED
# SO_TIMESTAMPNS (= SCM_TIMESTAMPNS) in asm-generic/socket.h; Python does not export it.
_SO_TIMESTAMPNS = 35 if sys.platform == "linux" else None
_TIMESPEC = struct.Struct("@qq")  # struct timespec on LP64: tv_sec, tv_nsec


@dataclass(frozen=True)
class RelayedSetpoint:
    """A SET_POSITION_TARGET_LOCAL_NED on its way to the vehicle: when it arrived at
    the relay (local monotonic seconds, from the kernel's receive stamp), its frame,
    velocity (m/s, in that frame) and yaw rate (rad/s)."""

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


def _realtime_minus_monotonic_s(tries: int = 5) -> float:
    """CLOCK_REALTIME - CLOCK_MONOTONIC, seconds: of a few monotonic/real/monotonic
    readings, the one whose two monotonic readings lie closest (a thread switched out
    between them would put that switch into the offset)."""
    best_width, best = math.inf, 0.0
    for _ in range(tries):
        before = time.monotonic()
        real = time.time()
        after = time.monotonic()
        if after - before < best_width:
            best_width, best = after - before, real - 0.5 * (before + after)
    return best


def _arrival_monotonic_s(ancillary: list[tuple[int, int, bytes]], offset_s: float) -> float:
    """The kernel's receive stamp of a datagram (CLOCK_REALTIME) on the monotonic
    clock, through ``offset_s`` (realtime - monotonic); the time now where the kernel
    attached none."""
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(data) >= _TIMESPEC.size:
            sec, nsec = (int(x) for x in _TIMESPEC.unpack_from(data))
            return sec + 1e-9 * nsec - offset_s
    return time.monotonic()


class _SocketSender:
    """``sendto`` on a non-blocking UDP socket, as a datagram transport offers it: a
    datagram the kernel will not take now is dropped, as the link would drop it."""

    def __init__(self, sock: socket.socket) -> None:
        self._sock = sock

    def sendto(self, data: bytes, addr: tuple[str, int]) -> None:
        with contextlib.suppress(OSError):  # BlockingIOError included
            self._sock.sendto(data, addr)


class UdpRelay:
    """vehicle (udpout to ``vehicle_port``) <-> relay <-> companion (udpin ``companion_port``)."""

    def __init__(self, vehicle_port: int, companion_port: int) -> None:
        self.vehicle_port = vehicle_port
        self.companion_port = companion_port
        self._cut_from = 0.0
        self._cut_until = 0.0
        self._drop_ids: frozenset[int] = frozenset()
        self._drop_until = 0.0
        self.setpoints: list[RelayedSetpoint] = []
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self._vehicle_addr: tuple[str, int] | None = None
        self._thread: _LoopThread | None = None
        self._to_companion: _SocketSender | None = None
        self._to_vehicle: asyncio.DatagramTransport | None = None
        self._companion_sock: socket.socket | None = None
        self._clock_offset_s = 0.0

    def _cut(self) -> bool:
        return time.monotonic() < self._cut_until

    def _dropped(self, data: bytes) -> bool:
        """Whether this datagram from the vehicle is one :meth:`drop` holds back now."""
        return time.monotonic() < self._drop_until and _message_id(data) in self._drop_ids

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
                if relay._dropped(data):
                    return
                if not relay._cut() and relay._to_companion is not None:
                    relay._to_companion.sendto(data, ("127.0.0.1", relay.companion_port))

        self._to_vehicle, _ = await loop.create_datagram_endpoint(
            FromVehicle, local_addr=("127.0.0.1", self.vehicle_port)
        )
        # The companion's side is a plain socket read with recvmsg: asyncio's datagram
        # transports drop the ancillary data that carries the kernel's receive stamp.
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if _SO_TIMESTAMPNS is not None:
            # A kernel that refuses it (a sandbox's) leaves the read time to stand in.
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        sock.bind(("127.0.0.1", 0))
        sock.setblocking(False)
        self._companion_sock = sock
        # Taken once: NTP slews both clocks alike, and a wall-clock step during a
        # flight test is not a case one meets.
        self._clock_offset_s = _realtime_minus_monotonic_s()
        self._to_companion = _SocketSender(sock)
        loop.add_reader(sock.fileno(), self._drain_companion)

    def _drain_companion(self) -> None:
        """Every datagram waiting from the companion: note it, forward it (unless cut)."""
        sock = self._companion_sock
        if sock is None:
            return
        while True:
            try:
                data, ancillary, _, _ = sock.recvmsg(65535, socket.CMSG_SPACE(_TIMESPEC.size))
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # closed under us (close() runs on this loop, so only then)
                return
            arrived_s = _arrival_monotonic_s(ancillary, self._clock_offset_s)
            # Cut by when it arrived: one that came before the cut and is read during
            # it passes, as it would have on the link.
            if self._cut_from <= arrived_s < self._cut_until or self._vehicle_addr is None:
                continue
            self._note(data, arrived_s)
            if self._to_vehicle is not None:
                self._to_vehicle.sendto(data, self._vehicle_addr)

    def _note(self, data: bytes, now: float) -> None:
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

    def inject(self, data: bytes) -> None:
        """Send ``data`` to the companion as one datagram from the vehicle's side (a
        noisy or hostile link: fuzzing). Safe from any thread."""
        if self._to_companion is not None:
            self._to_companion.sendto(data, ("127.0.0.1", self.companion_port))

    def send_to_vehicle(self, data: bytes) -> None:
        """Send ``data`` to the vehicle as one datagram from the companion's side (a
        second client on the link: a ground station). Safe from any thread; dropped
        before the vehicle's first datagram."""
        thread, transport, addr = self._thread, self._to_vehicle, self._vehicle_addr
        if thread is not None and transport is not None and addr is not None:
            thread.loop.call_soon_threadsafe(transport.sendto, data, addr)

    def cut(self, duration_s: float) -> None:
        """Drop every datagram both ways for ``duration_s`` from now: toward the vehicle
        by the kernel's receive time, toward the companion by the time it is read."""
        self._cut_from = time.monotonic()
        self._cut_until = self._cut_from + duration_s

    def drop(self, message_ids: frozenset[int], duration_s: float) -> None:
        """Hold back the vehicle's messages with these ids for ``duration_s`` from now
        (e.g. HEARTBEAT only: the link looks dead to the companion while the telemetry
        still flows). One MAVLink message per datagram, as the mock and PX4 send them."""
        self._drop_ids = message_ids
        self._drop_until = time.monotonic() + duration_s

    def close(self) -> None:
        if self._thread is None:
            return

        def shut() -> None:
            if self._to_vehicle is not None:
                self._to_vehicle.close()
            sock, self._companion_sock = self._companion_sock, None
            if sock is not None:
                asyncio.get_running_loop().remove_reader(sock.fileno())
                sock.close()

        self._thread.call(shut)
        self._thread.close()
        self._thread = None

    def __enter__(self) -> UdpRelay:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def _message_id(data: bytes) -> int | None:
    """The message id of the MAVLink 1 or 2 frame at the start of ``data``; None if none."""
    if len(data) >= 10 and data[0] == 0xFD:
        return data[7] | data[8] << 8 | data[9] << 16
    if len(data) >= 6 and data[0] == 0xFE:
        return data[5]
    return None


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
