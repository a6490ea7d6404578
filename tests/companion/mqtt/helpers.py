"""A test-side MQTT client: records every message under ``companion/<id>/#`` (with its
arrival time), reconnects when the broker comes back, and sends requests with a
response topic and correlation data."""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
import uuid
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Any

import aiomqtt
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties


@dataclass(frozen=True)
class Seen:
    """One message: local monotonic arrival seconds, topic, JSON payload, correlation."""

    time_s: float
    topic: str
    payload: dict[str, Any]
    correlation: bytes | None
    retain: bool


class Recorder:
    """Subscribes to ``companion/<vehicle_id>/#`` and keeps every message."""

    def __init__(self, host: str, port: int, vehicle_id: str) -> None:
        self.host, self.port, self.vehicle_id = host, port, vehicle_id
        self.seen: list[Seen] = []
        self.client: aiomqtt.Client | None = None
        self._connected = asyncio.Event()

    def topic(self, tail: str) -> str:
        return f"companion/{self.vehicle_id}/{tail}"

    async def run(self) -> None:
        while True:
            try:
                async with aiomqtt.Client(
                    self.host,
                    self.port,
                    identifier=f"test-{uuid.uuid4().hex[:8]}",
                    protocol=aiomqtt.ProtocolVersion.V5,
                    keepalive=5,
                ) as client:
                    await client.subscribe(f"companion/{self.vehicle_id}/#", qos=1)
                    self.client = client
                    self._connected.set()
                    async for message in client.messages:
                        payload = message.payload
                        assert isinstance(payload, bytes)
                        corr = getattr(message.properties, "CorrelationData", None)
                        self.seen.append(
                            Seen(
                                time.monotonic(),
                                str(message.topic),
                                _json(payload),
                                corr,
                                bool(message.retain),
                            )
                        )
            except aiomqtt.MqttError:
                self.client = None
                self._connected.clear()
                await asyncio.sleep(0.2)

    async def connected(self, timeout_s: float = 10.0) -> aiomqtt.Client:
        async with asyncio.timeout(timeout_s):
            await self._connected.wait()
        assert self.client is not None
        return self.client

    def on(self, tail: str) -> list[Seen]:
        return [s for s in self.seen if s.topic == self.topic(tail)]

    async def wait_for(
        self, tail: str, predicate: Any = lambda s: True, timeout_s: float = 10.0, after: int = 0
    ) -> Seen:
        """The first message on ``tail`` (from index ``after`` of :attr:`seen`) that
        satisfies ``predicate``."""
        deadline = time.monotonic() + timeout_s
        topic = self.topic(tail)
        while time.monotonic() < deadline:
            for s in self.seen[after:]:
                if s.topic == topic and predicate(s):
                    return s
            await asyncio.sleep(0.02)
        last = [s.payload for s in self.seen if s.topic == topic][-3:]
        raise AssertionError(f"nothing on {topic} within {timeout_s} s; last {last}")

    async def request(self, tail: str, body: bytes, timeout_s: float = 10.0) -> tuple[Seen, Seen]:
        """Publish with a ResponseTopic and CorrelationData; (the reply on the response
        topic, the copy on the fixed ack topic)."""
        client = await self.connected()
        token = uuid.uuid4().hex
        reply = self.topic(f"reply/{token}")
        corr = token.encode()
        props = Properties(PacketTypes.PUBLISH)  # type: ignore[no-untyped-call]
        props.ResponseTopic = reply
        props.CorrelationData = corr
        after = len(self.seen)
        await client.publish(self.topic(tail), body, qos=1, properties=props)
        got = await self.wait_for(
            f"reply/{token}", lambda s: s.correlation == corr, timeout_s, after
        )
        fixed = "mission/ack" if tail == "mission/upload" else "command/ack"
        copy = await self.wait_for(fixed, lambda s: s.correlation == corr, timeout_s, after)
        return got, copy


@contextlib.asynccontextmanager
async def recording(host: str, port: int, vehicle_id: str) -> AsyncIterator[Recorder]:
    recorder = Recorder(host, port, vehicle_id)
    task = asyncio.create_task(recorder.run(), name="recorder")
    try:
        await recorder.connected()
        yield recorder
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


def broker_max_packet_bytes() -> int:
    """The shipped broker's ``max_packet_size`` (systemd/mosquitto/companion.conf)."""
    import re
    from pathlib import Path

    conf = Path(__file__).resolve().parents[3] / "systemd" / "mosquitto" / "companion.conf"
    m = re.search(r"^max_packet_size (\d+)", conf.read_text(), re.MULTILINE)
    assert m, "no max_packet_size in the shipped broker configuration"
    return int(m.group(1))


async def broker_refuses(host: str, port: int, topic: str, payload: bytes) -> bool:
    """Publish ``payload`` from a throwaway client; True when the broker drops the
    connection for it (a packet over its limit never reaches the companion)."""
    try:
        async with aiomqtt.Client(
            host, port, protocol=aiomqtt.ProtocolVersion.V5, timeout=5.0
        ) as client:
            await client.publish(topic, payload, qos=1)
            await asyncio.sleep(0.5)
    except aiomqtt.MqttError:
        return True
    return False


def _json(payload: bytes) -> dict[str, Any]:
    """A JSON object, or the raw text (the uploads the recorder also sees are YAML)."""
    try:
        data = json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        return {"_raw": payload[:200].decode(errors="replace")}
    return data if isinstance(data, dict) else {"_value": data}


def command(name: str, **fields: Any) -> bytes:
    return json.dumps({"command": name, **fields}).encode()
