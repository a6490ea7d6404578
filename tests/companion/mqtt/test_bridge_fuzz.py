"""Malformed and oversized payloads on every topic the bridge subscribes to (issue 19,
fuzzing), against a real mosquitto configured as the shipped one: each is refused
with a reason on its ack topic, nothing loaded changes, and the bridge goes on
answering."""

from __future__ import annotations

import json
import random
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest

from companion.mqtt.control import MissionControl
from simtools.broker import Mosquitto
from tests.companion.mqtt.helpers import broker_max_packet_bytes, broker_refuses, recording
from tests.companion.mqtt.test_bridge import VEHICLE, bridge_on, mission_yaml

pytestmark = [pytest.mark.integration]

# Each topic the bridge subscribes to (companion/<id>/...): what its ack looks like.
TOPICS = ("mission/upload", "command")


def malformed_payloads(seed: int, count: int, limit_bytes: int) -> list[bytes]:
    """Hand-picked shapes that parsers trip on, then seeded random bytes and text."""
    rng = random.Random(seed)
    picked = [
        b"",
        b"\x00" * 1000,
        b"\xff\xfe\xfd",
        b"{",
        b"[]",
        b"null",
        b"42",
        b'"start"',
        b'{"command": null}',
        b'{"command": "start", "id": {"deep": [1, 2, {"x": null}]}}',
        b'{"command": "start", "mission_id": 7}',
        b"[" * 100_000 + b"]" * 100_000,
        b"{" + b'"a": {' * 5000 + b"}" * 5001,
        json.dumps({"command": "x" * 500_000}).encode(),
        b"name: a\ngoal: [1, 2]\n" + b"#" * (limit_bytes - 4096),  # just under the limit
        "name: ☃\ngoal: [NaN, 1e999]\n".encode(),
        b"--- !!python/object/apply:os.system ['true']\n",
    ]
    randoms = []
    for _ in range(count):
        size = rng.choice((1, 7, 64, 512, 4096))
        if rng.random() < 0.5:
            randoms.append(rng.randbytes(size))
        else:
            alphabet = '{}[]":,. \n-#&*!|>0123456789abcdefnulltrue\\'
            randoms.append("".join(rng.choice(alphabet) for _ in range(size)).encode())
    return picked + randoms


@pytest.fixture
async def broker(tmp_path: Path) -> AsyncIterator[Mosquitto]:
    async with Mosquitto(tmp_path / "broker") as b:
        yield b


async def test_malformed_payloads_on_every_topic_are_refused_and_change_nothing(
    broker: Mosquitto,
) -> None:
    control = MissionControl()
    limit = broker_max_packet_bytes()
    payloads = malformed_payloads(seed=0, count=150, limit_bytes=limit)
    async with bridge_on(broker.port, control), recording(broker.host, broker.port, VEHICLE) as rec:
        good, _ = await rec.request("mission/upload", mission_yaml())
        assert good.payload["accepted"] is True
        loaded = control.loaded
        for tail in TOPICS:
            for k, payload in enumerate(payloads):
                reply, copy = await rec.request(tail, payload)
                ack = reply.payload
                assert ack.get("accepted") is False, (tail, k, payload[:60], ack)
                if tail == "mission/upload":
                    assert ack["errors"] and all(e["path"] and e["reason"] for e in ack["errors"])
                else:
                    assert ack["reason"], (k, ack)
                assert copy.payload == ack
        assert control.loaded is loaded
        # Over the broker's limit the packet never reaches the bridge: the broker
        # drops the sender's connection instead.
        for tail in TOPICS:
            assert await broker_refuses(
                broker.host, broker.port, rec.topic(tail), b"x" * (limit + 1)
            )
        # Still answering, and still holding the good mission.
        again, _ = await rec.request("mission/upload", mission_yaml(name="second"))
        assert again.payload["accepted"] is True
        assert control.loaded is not None and control.loaded.mission_id == "second"


class FailingOnce(MissionControl):
    """Mission control whose first upload raises, as a bug in it would."""

    def __init__(self) -> None:
        super().__init__()
        self.failed = False

    async def upload(self, payload: bytes) -> Any:
        if not self.failed:
            self.failed = True
            raise RuntimeError("a bug")
        return await super().upload(payload)


async def test_a_request_that_fails_inside_is_refused_and_the_bridge_goes_on(
    broker: Mosquitto, caplog: pytest.LogCaptureFixture
) -> None:
    control = FailingOnce()
    async with bridge_on(broker.port, control), recording(broker.host, broker.port, VEHICLE) as rec:
        failed, _ = await rec.request("mission/upload", mission_yaml())
        assert failed.payload["accepted"] is False
        assert failed.payload["errors"] == [
            {"path": "<document>", "reason": "internal error: RuntimeError"}
        ]
        again, _ = await rec.request("mission/upload", mission_yaml())
        assert again.payload["accepted"] is True
    assert "handling a" in caplog.text and "a bug" in caplog.text
