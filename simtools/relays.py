"""Relays that sit between the companion and the vehicle, to cut links on purpose.

:class:`UdpRelay` forwards MAVLink datagrams between a vehicle that sends to
``vehicle_port`` (``udpout``) and a companion listening on ``companion_port``
(``udpin``); :meth:`UdpRelay.cut` drops everything both ways for a while, as a
radio fade would. It also notes every SET_POSITION_TARGET_LOCAL_NED (time and
content) on its way to the vehicle, so a test can read the setpoint stream as
the vehicle's socket sees it. It runs in a process of its own: it is test
equipment, and on a real vehicle no Python stands between MAVSDK (native
threads inside the companion's process, re-sending the last setpoint at 20 Hz)
and the autopilot, so what it notes must not wait on the interpreter lock of
the process it watches.

:class:`TcpRelay` forwards a TCP service (the camera's HTTP stream);
:meth:`TcpRelay.stop` closes it, as a camera that died would.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import multiprocessing
import multiprocessing.process
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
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
    """vehicle (udpout to ``vehicle_port``) <-> relay <-> companion (udpin ``companion_port``).

    The relay runs in a child process of its own (:func:`_relay_main`): on a real
    vehicle no Python stands between MAVSDK's native threads, which re-send the
    last setpoint at 20 Hz, and the autopilot, so the relay must not tie what
    reaches the vehicle to the interpreter lock of the test's (the companion's)
    process.
    :meth:`cut` and :attr:`setpoints` talk to it over a pipe; times are
    ``time.monotonic`` seconds, one clock for every process on the machine.
    """

    def __init__(self, vehicle_port: int, companion_port: int) -> None:
        self.vehicle_port = vehicle_port
        self.companion_port = companion_port
        self._process: multiprocessing.process.BaseProcess | None = None
        self._conn: Connection | None = None
        self._final: list[RelayedSetpoint] | None = None
        self._broken: str | None = None

    def start(self) -> UdpRelay:
        """Start the relay process; raises RelayError if it does not come up (its
        reason, e.g. a port already taken, in the message)."""
        ctx = multiprocessing.get_context("spawn")
        parent, child = ctx.Pipe()
        self._process = ctx.Process(
            target=_relay_main,
            args=(self.vehicle_port, self.companion_port, child),
            name="udp-relay",
            daemon=True,
        )
        self._final, self._broken, self._conn = None, None, parent
        try:
            self._process.start()
        finally:
            child.close()
        try:
            reply = parent.recv() if parent.poll(_ANSWER_TIMEOUT_S) else "no answer"
        except (EOFError, OSError) as exc:
            reply = f"exited ({exc!r})"
        if reply != "ready":
            self._broken = f"did not start: {reply}"
            self._stop_process()
            raise RelayError(f"UDP relay on :{self.vehicle_port} {self._broken}")
        return self

    def _ask(self, request: str) -> list[RelayedSetpoint]:
        """The relay's setpoints so far, answering ``request`` ("setpoints" or "close").
        A relay that failed once stays failed: a late answer would be read as the
        next one's."""
        if self._broken is not None:
            raise RelayError(f"UDP relay on :{self.vehicle_port} {self._broken}")
        if self._conn is None:
            raise RelayError("the UDP relay is not running")
        try:
            self._conn.send((request,))
            if not self._conn.poll(_ANSWER_TIMEOUT_S):
                raise TimeoutError(f"no answer to {request!r} in {_ANSWER_TIMEOUT_S} s")
            reply = self._conn.recv()
            if not isinstance(reply, list):  # the relay's last word: why it died
                raise OSError(f"the relay process failed: {reply}")
            return reply
        except (OSError, EOFError, TimeoutError) as exc:
            self._broken = f"failed: {exc!r}"
            raise RelayError(f"UDP relay on :{self.vehicle_port} {self._broken}") from exc

    def cut(self, duration_s: float) -> None:
        """Drop every datagram both ways for ``duration_s`` from now. Returns at once
        (the end time travels, not the duration): a flight's event loop calls it."""
        if self._conn is None or self._broken is not None:
            raise RelayError(f"UDP relay on :{self.vehicle_port} is not running")
        try:
            self._conn.send(("cut", time.monotonic() + duration_s))
        except OSError as exc:
            self._broken = f"failed: {exc!r}"
            raise RelayError(f"UDP relay on :{self.vehicle_port} {self._broken}") from exc

    @property
    def setpoints(self) -> list[RelayedSetpoint]:
        """Every SET_POSITION_TARGET_LOCAL_NED that went on to the vehicle so far
        (after :meth:`close`: all of them). Raises RelayError if the relay failed,
        rather than answer an empty list."""
        if self._final is not None:
            return list(self._final)
        return self._ask("setpoints")

    def close(self) -> None:
        """Stop the relay, keeping its setpoints (:attr:`setpoints`). Idempotent."""
        if self._process is None:
            return
        with contextlib.suppress(RelayError):
            self._final = self._ask("close")
        self._stop_process()

    def _stop_process(self) -> None:
        # The pipe first: a child still waiting on it sees its end and leaves at once.
        if self._conn is not None:
            self._conn.close()
        if self._process is not None and self._process.pid is not None:
            self._process.join(5.0)
            if self._process.is_alive():
                self._process.kill()
                self._process.join(5.0)
        self._process, self._conn = None, None

    def __enter__(self) -> UdpRelay:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


class RelayError(RuntimeError):
    """The UDP relay process did not start, answer or report (the message says why)."""


_ANSWER_TIMEOUT_S = 10.0


def _relay_main(vehicle_port: int, companion_port: int, conn: Connection) -> None:
    """The relay process: forward datagrams, note setpoints, answer the pipe. A
    failure to start (a port taken) is sent to the parent before it exits."""
    try:
        asyncio.run(_relay(vehicle_port, companion_port, conn))
    except OSError as exc:
        with contextlib.suppress(OSError):
            conn.send(f"error: {exc!r}")
        raise


def _note(parser: mavlink.MAVLink, data: bytes, out: list[RelayedSetpoint]) -> None:
    now = time.monotonic()
    with contextlib.suppress(Exception):  # a garbled datagram is the vehicle's problem
        for msg in parser.parse_buffer(data) or ():
            if msg.get_msgId() == _SETPOINT_ID:
                out.append(
                    RelayedSetpoint(
                        now,
                        int(msg.coordinate_frame),
                        float(msg.vx),
                        float(msg.vy),
                        float(msg.vz),
                        float(msg.yaw_rate),
                    )
                )


async def _relay(vehicle_port: int, companion_port: int, conn: Connection) -> None:
    loop = asyncio.get_running_loop()
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    setpoints: list[RelayedSetpoint] = []
    cut_until = 0.0
    vehicle_addr: tuple[str, int] | None = None
    to_vehicle: asyncio.DatagramTransport | None = None
    to_companion: asyncio.DatagramTransport | None = None

    class FromVehicle(asyncio.DatagramProtocol):
        def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
            nonlocal vehicle_addr
            vehicle_addr = addr
            if time.monotonic() >= cut_until and to_companion is not None:
                to_companion.sendto(data, ("127.0.0.1", companion_port))

    class FromCompanion(asyncio.DatagramProtocol):
        def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
            if time.monotonic() < cut_until or vehicle_addr is None or to_vehicle is None:
                return
            _note(parser, data, setpoints)
            to_vehicle.sendto(data, vehicle_addr)

    to_vehicle, _ = await loop.create_datagram_endpoint(
        FromVehicle, local_addr=("127.0.0.1", vehicle_port)
    )
    to_companion, _ = await loop.create_datagram_endpoint(
        FromCompanion, local_addr=("127.0.0.1", 0)
    )
    done: asyncio.Future[None] = loop.create_future()

    def on_request() -> None:
        nonlocal cut_until
        try:
            request = conn.recv()
        except (EOFError, OSError):  # the test's process is gone
            request = ("close",)
            conn_ok = False
        else:
            conn_ok = True
        kind = request[0]
        if kind == "cut":  # no answer: the parent does not wait for one
            cut_until = float(request[1])
            return
        if conn_ok:
            conn.send(setpoints)
        if kind == "close" and not done.done():
            done.set_result(None)

    loop.add_reader(conn.fileno(), on_request)
    conn.send("ready")
    try:
        await done
    finally:
        loop.remove_reader(conn.fileno())
        to_vehicle.close()
        to_companion.close()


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
