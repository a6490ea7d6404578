"""The companion's own bridge behind the shipped broker set-up (TLS, passwords, the
repository's ACL): the right operator's upload is acked and loaded; another
vehicle's operator's upload never reaches the vehicle (no ack, nothing loaded)."""

from __future__ import annotations

import asyncio
import secrets
import time
from pathlib import Path

import pytest

from companion.mqtt.bridge import MqttBridge
from companion.mqtt.control import MissionControl
from companion.mqtt.messages import Topics
from companion.mqtt.operator import request
from companion.mqtt.service import status_of
from companion.runtime.config import MqttConfig
from simtools.broker import Mosquitto
from tests.companion.mqtt.test_bridge import mission_yaml
from tests.simtools.test_broker import client

pytestmark = [pytest.mark.integration]


async def test_only_this_vehicles_operator_reaches_the_bridge(tmp_path: Path) -> None:
    users = {u: secrets.token_hex(8) for u in ("uav1", "uav1-gcs", "uav2-gcs")}
    async with Mosquitto(tmp_path / "mq", tls=True, users=users) as broker:
        assert broker.ca_path is not None
        config = MqttConfig(
            broker_url=broker.url,
            vehicle_id="uav1",
            username="uav1",
            password=users["uav1"],
            ca_file=broker.ca_path,
            reconnect_max_s=1.0,
        )
        control = MissionControl()
        bridge = MqttBridge(config, control, lambda: status_of(control, "uav1"))
        task = asyncio.create_task(bridge.run(), name="mqtt")
        try:
            deadline = time.monotonic() + 10.0
            while not bridge.connected:
                assert time.monotonic() < deadline, broker.log_text()
                await asyncio.sleep(0.02)
            upload = Topics("uav1").upload
            async with client(broker, "uav2-gcs", users["uav2-gcs"]) as stranger:
                with pytest.raises(TimeoutError):
                    await request(stranger, upload, mission_yaml("intruder"), 2.0)
            assert control.loaded is None
            async with client(broker, "uav1-gcs", users["uav1-gcs"]) as operator:
                ack = await request(operator, upload, mission_yaml("north-field"), 5.0)
            assert ack["accepted"] is True, ack
            assert control.loaded is not None and control.loaded.mission.name == "north-field"
        finally:
            bridge.stop()
            try:
                async with asyncio.timeout(5.0):
                    await task
            finally:
                task.cancel()
