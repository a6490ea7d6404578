"""MAVLink links of the mock: UDP out and in, TCP server and client.

A *link* is what the user names on the command line. A link opens one or more
*channels*: a UDP link is one channel, a TCP server opens one per connected
client. Each channel has its own parser and its own sequence numbers. The
message rates a client asked for belong to the link (see
:mod:`sitl_mock.services`), so that, as on a real autopilot's serial port, the
next client on the same link finds them still in force.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import random
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.faults import FaultPlan

log = logging.getLogger(__name__)

SCHEMES = ("udpout", "udpin", "tcpin", "tcpout")
_ALIASES = {"tcp": "tcpout", "udp": "udpin"}


@dataclass(frozen=True)
class LinkSpec:
    """Where a link goes. ``scheme`` is one of udpout, udpin, tcpin, tcpout.

    udpout sends to host:port and answers whoever replies; udpin binds
    host:port and answers every peer it has heard from; tcpin listens on
    host:port; tcpout connects to host:port and reconnects when dropped.
    Port 0 on udpin/tcpin binds a free port (see :attr:`Link.bound_port`).
    """

    scheme: str
    host: str
    port: int

    def __post_init__(self) -> None:
        if self.scheme not in SCHEMES:
            raise ValueError(f"link scheme {self.scheme!r}: must be one of {', '.join(SCHEMES)}")
        if not self.host:
            raise ValueError("link host: must not be empty")
        if not 0 <= self.port <= 65535:
            raise ValueError(f"link port {self.port}: must be 0..65535")
        if self.port == 0 and self.scheme in ("udpout", "tcpout"):
            raise ValueError(f"link {self.scheme}: port 0 is only valid for udpin/tcpin")

    @classmethod
    def parse(cls, url: str) -> LinkSpec:
        """Parse ``udpout:HOST:PORT`` or ``udpout://HOST:PORT`` (and likewise)."""
        scheme, sep, rest = url.partition(":")
        if not sep:
            raise ValueError(f"link {url!r}: expected SCHEME:HOST:PORT")
        rest = rest.removeprefix("//")
        host, sep, port_text = rest.rpartition(":")
        if not sep or not port_text.isdigit():
            raise ValueError(f"link {url!r}: expected SCHEME:HOST:PORT with a numeric port")
        scheme = _ALIASES.get(scheme, scheme)
        return cls(scheme, host.strip("[]"), int(port_text))

    def __str__(self) -> str:
        return f"{self.scheme}:{self.host}:{self.port}"


class ChannelSink(Protocol):
    """What a channel reports to (the vehicle)."""

    def channel_opened(self, channel: Channel) -> None: ...

    def channel_closed(self, channel: Channel) -> None: ...

    def on_message(self, channel: Channel, msg: Any) -> None: ...

    def faults(self) -> FaultPlan: ...

    def now_s(self) -> float: ...


class _Writer:
    """File-like adaptor so that pymavlink's MAVLink.send() writes to a channel."""

    def __init__(self, write: Callable[[bytes], None]) -> None:
        self._write = write

    def write(self, data: bytes) -> None:
        self._write(bytes(data))


class Channel:
    """One MAVLink conversation: a parser, an encoder and a byte sink.

    ``link_index`` is the position of the channel's link in the vehicle's
    configuration (ArduPilot's SRn_* parameters are numbered by it).
    """

    def __init__(
        self,
        name: str,
        sink: ChannelSink,
        write: Callable[[bytes], None],
        system_id: int,
        component_id: int,
        rng: random.Random,
        link_index: int = 0,
    ) -> None:
        self.name = name
        self.link_index = link_index
        self._sink = sink
        self._raw_write = write
        self._rng = rng
        self._loop = asyncio.get_running_loop()
        self.mav = mavlink.MAVLink(_Writer(self._faulty_write), system_id, component_id)
        self.mav.robust_parsing = True
        self._parser = mavlink.MAVLink(None, 255, 0)
        self._parser.robust_parsing = True
        # When each streamed message is next due on this channel (vehicle seconds);
        # kept by the MAVLink services, which own the rates.
        self.next_due_s: dict[int, float] = {}
        self.sent = 0
        self.received = 0

    def send(self, msg: Any) -> None:
        """Encode and send one message (faults apply; silenced messages never go)."""
        if self._sink.faults().silenced(int(msg.get_msgId())):
            return
        self.mav.send(msg)

    def _lost(self) -> bool:
        plan = self._sink.faults()
        if plan.link_cut(self._sink.now_s()):
            return True
        return plan.packet_loss > 0 and self._rng.random() < plan.packet_loss

    def _delay_s(self) -> float:
        plan = self._sink.faults()
        return plan.delay_s(self._rng.random() if plan.jitter_s > 0 else 0.0)

    def _faulty_write(self, data: bytes) -> None:
        if self._lost():
            return
        self.sent += 1
        latency = self._delay_s()
        if latency > 0:
            self._loop.call_later(latency, self._raw_write, data)
        else:
            self._raw_write(data)

    def feed(self, data: bytes) -> None:
        """Bytes from the wire: parse, apply faults, hand messages to the sink."""
        try:
            msgs = self._parser.parse_buffer(data) or []
        except mavlink.MAVError as exc:
            log.debug("%s: unparsable bytes dropped: %s", self.name, exc)
            return
        for msg in msgs:
            if msg.get_type() == "BAD_DATA" or self._lost():
                continue
            self.received += 1
            latency = self._delay_s()
            if latency > 0:
                self._loop.call_later(latency, self._sink.on_message, self, msg)
            else:
                self._sink.on_message(self, msg)


class Link:
    """One link named by a :class:`LinkSpec`; :meth:`run` serves it until cancelled."""

    def __init__(
        self,
        spec: LinkSpec,
        sink: ChannelSink,
        system_id: int,
        component_id: int,
        seed: int,
        index: int = 0,
    ) -> None:
        self.spec = spec
        self.index = index
        self._sink = sink
        self._sysid = system_id
        self._compid = component_id
        self._rng = random.Random(seed)
        self.bound = asyncio.Event()
        self.bound_port: int | None = None

    def _channel(self, name: str, write: Callable[[bytes], None]) -> Channel:
        return Channel(name, self._sink, write, self._sysid, self._compid, self._rng, self.index)

    async def run(self) -> None:
        """Serve the link until cancelled; closes its sockets on the way out."""
        runner = {
            "udpout": self._run_udpout,
            "udpin": self._run_udpin,
            "tcpin": self._run_tcpin,
            "tcpout": self._run_tcpout,
        }[self.spec.scheme]
        await runner()

    async def _run_udp(self, local: tuple[str, int], remote: tuple[str, int] | None) -> None:
        loop = asyncio.get_running_loop()
        peers: list[tuple[str, int]] = [remote] if remote else []
        channel_box: list[Channel] = []

        class Proto(asyncio.DatagramProtocol):
            def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
                if remote is None and addr not in peers:
                    peers.append(addr)
                    del peers[:-4]  # answer the last few peers, as PX4 does
                if channel_box:
                    channel_box[0].feed(data)

            def error_received(self, exc: Exception) -> None:
                # ICMP port-unreachable while nobody listens yet: expected.
                log.debug("udp %s: %s", local, exc)

        transport, _ = await loop.create_datagram_endpoint(Proto, local_addr=local)
        try:
            self.bound_port = int(transport.get_extra_info("sockname")[1])

            def write(data: bytes) -> None:
                for peer in peers:
                    transport.sendto(data, peer)

            channel = self._channel(str(self.spec), write)
            channel_box.append(channel)
            self._sink.channel_opened(channel)
            self.bound.set()
            try:
                await asyncio.Future()
            finally:
                self._sink.channel_closed(channel)
        finally:
            transport.close()

    async def _run_udpout(self) -> None:
        await self._run_udp(("0.0.0.0", 0), (self.spec.host, self.spec.port))

    async def _run_udpin(self) -> None:
        await self._run_udp((self.spec.host, self.spec.port), None)

    async def _serve_stream(
        self, name: str, reader: asyncio.StreamReader, writer: asyncio.StreamWriter
    ) -> None:
        def write(data: bytes) -> None:
            if not writer.is_closing():
                writer.write(data)

        channel = self._channel(name, write)
        self._sink.channel_opened(channel)
        try:
            while data := await reader.read(4096):
                channel.feed(data)
        except (ConnectionError, OSError) as exc:
            log.info("%s: connection lost: %s", name, exc)
        finally:
            self._sink.channel_closed(channel)
            writer.close()
            with contextlib.suppress(ConnectionError, OSError):
                await writer.wait_closed()

    async def _run_tcpin(self) -> None:
        async with asyncio.TaskGroup() as tg:
            counter = 0

            def on_client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
                nonlocal counter
                counter += 1
                peer = writer.get_extra_info("peername")
                name = f"{self.spec}#{counter}<-{peer}"
                tg.create_task(self._serve_stream(name, reader, writer), name=f"tcp-client-{name}")

            server = await asyncio.start_server(on_client, self.spec.host, self.spec.port)
            try:
                self.bound_port = int(server.sockets[0].getsockname()[1])
                self.bound.set()
                await asyncio.Future()
            finally:
                server.close()

    async def _run_tcpout(self) -> None:
        self.bound.set()
        while True:
            try:
                reader, writer = await asyncio.open_connection(self.spec.host, self.spec.port)
            except OSError as exc:
                log.debug("%s: connect failed (%s); retrying in 1 s", self.spec, exc)
                await asyncio.sleep(1.0)
                continue
            await self._serve_stream(str(self.spec), reader, writer)
            await asyncio.sleep(1.0)
