"""The broker side: connect, subscribe, dispatch, publish (aiomqtt 2.x, MQTT v5).

:class:`MqttBridge.run` is the ``mqtt`` task: it connects (last will: retained
``status`` ``offline``), subscribes to ``mission/upload`` and ``command``, hands
each request to :class:`~companion.mqtt.control.MissionControl` and publishes
its ack to the fixed ack topic and, when the request carries an MQTT5
ResponseTopic, there too with the request's CorrelationData. It reconnects with
a back-off doubling from ``reconnect_min_s`` to ``reconnect_max_s``.

Nothing else awaits the broker: :meth:`MqttBridge.publish` only appends to a
bounded queue (the oldest is dropped, counted and logged when it is full) that
the connection's sender drains, so a broker that is down, slow or refusing
never delays a setpoint.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import ssl
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import aiomqtt
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties

from companion.mqtt.control import MissionControl
from companion.mqtt.messages import (
    QOS_RELIABLE,
    CommandAck,
    FieldErrorInfo,
    MissionAck,
    PayloadError,
    Status,
    Topics,
    command_id,
    encode,
    parse_command,
)
from companion.runtime.config import MqttConfig

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Outgoing:
    """One message waiting for the sender. ``correlation``: MQTT5 CorrelationData."""

    topic: str
    payload: bytes
    qos: int
    retain: bool = False
    correlation: bytes | None = None


# Incoming messages (uploads, commands) waiting for the receive task: bounded, and
# when full aiomqtt discards the newest and logs "Message queue is full. Discarding
# message." at WARNING on the logger it is given (this module's). An operator who
# floods faster than uploads validate loses requests, never the vehicle's memory.
MAX_QUEUED_INCOMING = 64


def client_options(config: MqttConfig) -> dict[str, object]:
    """The ``aiomqtt.Client`` keyword arguments for ``config`` (endpoint, credentials,
    MQTT 5, keepalive in seconds, TLS, the bounded incoming queue)."""
    host, port, tls = config.endpoint()
    kwargs: dict[str, object] = {
        "hostname": host,
        "port": port,
        "username": config.username,
        "password": config.password,
        "keepalive": config.keepalive_s,
        "protocol": aiomqtt.ProtocolVersion.V5,
        "timeout": 5.0,
        "max_queued_incoming_messages": MAX_QUEUED_INCOMING,
        "logger": log,
    }
    if tls:
        cafile = None if config.ca_file is None else str(config.ca_file)
        kwargs["tls_context"] = ssl.create_default_context(cafile=cafile)
    return kwargs


class MqttBridge:
    """The companion's MQTT connection for one vehicle.

    Attributes:
        connected: a session with the broker is up (written by :meth:`run`).
        connections: sessions opened so far (a reconnect adds one).
        dropped: messages dropped because the queue was full.
    """

    def __init__(
        self,
        config: MqttConfig,
        control: MissionControl,
        status: Callable[[], Status],
    ) -> None:
        assert config.vehicle_id is not None
        self.config = config
        self.control = control
        self.topics = Topics(config.vehicle_id)
        self._status = status
        self._queue: deque[Outgoing] = deque()
        self._wake = asyncio.Event()
        self._stopping = False
        self._stopped = asyncio.Event()  # cuts a reconnect back-off short at stop()
        self.connected = False
        self.connections = 0
        self.dropped = 0

    # --------------------------------------------------------------- publishing
    def publish(
        self,
        topic: str,
        payload: bytes,
        qos: int = QOS_RELIABLE,
        retain: bool = False,
        correlation: bytes | None = None,
    ) -> None:
        """Queue one message; never blocks, never raises. The oldest goes when full."""
        if len(self._queue) >= self.config.publish_queue:
            old = self._queue.popleft()
            self.dropped += 1
            if self.dropped == 1 or self.dropped % 100 == 0:
                log.warning(
                    "mqtt: publish queue full (%d): dropped the oldest (%s), %d so far",
                    self.config.publish_queue,
                    old.topic,
                    self.dropped,
                )
        self._queue.append(Outgoing(topic, payload, qos, retain, correlation))
        self._wake.set()

    def publish_status(self) -> None:
        """The retained ``status`` as it is now."""
        self.publish(self.topics.status, encode(self._status()), QOS_RELIABLE, retain=True)

    # --------------------------------------------------------------- the task
    async def run(self) -> None:
        """Connect, serve, reconnect; returns after :meth:`stop`."""
        cfg = self.config
        backoff_s = cfg.reconnect_min_s
        offline = encode(Status("offline", self.topics.vehicle_id, None, time.time()))
        will = aiomqtt.Will(self.topics.status, offline, qos=QOS_RELIABLE, retain=True)
        while not self._stopping:
            try:
                async with aiomqtt.Client(
                    identifier=f"companion-{self.topics.vehicle_id}",
                    will=will,
                    **client_options(cfg),  # type: ignore[arg-type]
                ) as client:
                    self.connected = True
                    self.connections += 1
                    backoff_s = cfg.reconnect_min_s
                    log.info("mqtt: connected to %s", cfg.broker_url)
                    await self._session(client)
                    return  # stopped
            # OSError covers TLS (ssl.SSLError, an unreadable CA file): a broker we cannot
            # reach, for whatever reason, must never take the flying mission down with it.
            except* (aiomqtt.MqttError, OSError) as group:
                log.warning("mqtt: %s; reconnecting in %.1f s", group.exceptions[0], backoff_s)
            finally:
                self.connected = False
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(backoff_s):
                    await self._stopped.wait()
            backoff_s = min(backoff_s * 2.0, cfg.reconnect_max_s)

    def stop(self) -> None:
        """Publish ``offline`` (retained) once the queue is sent, and leave :meth:`run`."""
        self._stopping = True
        self._stopped.set()
        self._wake.set()

    async def _session(self, client: aiomqtt.Client) -> None:
        await client.subscribe(self.topics.upload, qos=QOS_RELIABLE)
        await client.subscribe(self.topics.command, qos=QOS_RELIABLE)
        # The status first, ahead of anything queued while the broker was away.
        await client.publish(
            self.topics.status, encode(self._status()), qos=QOS_RELIABLE, retain=True
        )
        async with asyncio.TaskGroup() as tg:
            receiver = tg.create_task(self._receive(client), name="mqtt-receive")
            await self._send(client)  # returns once stopping
            receiver.cancel()

    async def _send(self, client: aiomqtt.Client) -> None:
        while True:
            if not self._queue:
                if self._stopping:
                    offline = Status("offline", self.topics.vehicle_id, None, time.time())
                    with contextlib.suppress(aiomqtt.MqttError, TimeoutError):
                        async with asyncio.timeout(2.0):
                            await client.publish(
                                self.topics.status, encode(offline), QOS_RELIABLE, retain=True
                            )
                    return
                self._wake.clear()
                await self._wake.wait()
                continue
            item = self._queue[0]
            properties = None
            if item.correlation is not None:
                properties = Properties(PacketTypes.PUBLISH)  # type: ignore[no-untyped-call]
                properties.CorrelationData = item.correlation
            await client.publish(
                item.topic, item.payload, item.qos, item.retain, properties=properties
            )
            # Taken off only once sent: a message the broker never got goes out after
            # the reconnect (unless the queue overflowed meanwhile).
            if self._queue and self._queue[0] is item:
                self._queue.popleft()

    async def _receive(self, client: aiomqtt.Client) -> None:
        async for message in client.messages:
            topic = str(message.topic)
            payload = message.payload
            data = payload if isinstance(payload, bytes | bytearray) else str(payload).encode()
            props = message.properties
            response_topic = getattr(props, "ResponseTopic", None) if props else None
            correlation = getattr(props, "CorrelationData", None) if props else None
            if topic not in (self.topics.upload, self.topics.command):
                continue
            upload = topic == self.topics.upload
            fixed = self.topics.mission_ack if upload else self.topics.command_ack
            ack: MissionAck | CommandAck
            try:
                request = bytes(data)
                ack = await self.control.upload(request) if upload else self._command(request)
            except Exception as exc:
                # A request the bridge could not handle is refused, loudly, and the
                # bridge lives on: it shares the task group of the flight in progress.
                log.exception("mqtt: %s: handling a %d-byte request failed", topic, len(data))
                reason = f"internal error: {exc.__class__.__name__}"
                ack = (
                    MissionAck(False, None, None, (FieldErrorInfo("<document>", reason),))
                    if upload
                    else CommandAck(None, False, reason)
                )
            body = encode(ack)
            self.publish(fixed, body, correlation=correlation)
            if response_topic:
                self.publish(str(response_topic), body, correlation=correlation)
            self.publish_status()

    def _command(self, data: bytes) -> CommandAck:
        try:
            request = parse_command(data)
        except PayloadError as exc:
            return CommandAck(None, False, exc.reason, command_id(data))
        return self.control.command(request)


__all__ = ["MqttBridge", "Outgoing", "client_options"]
