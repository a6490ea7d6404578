"""The MQTT bridge and mission control against a real mosquitto (simtools.broker), no
flight: a stand-in flight handle takes the place of a flying Application."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from companion.mqtt.bridge import MqttBridge
from companion.mqtt.control import Loaded, MissionControl
from companion.mqtt.service import status_of, telemetry_task
from companion.runtime.config import MqttConfig
from companion.runtime.run_types import Progress
from companion.runtime.telemetry import VehicleTelemetry
from mission.model import Mission, mission_digest, parse_mission_payload
from simtools.broker import Mosquitto
from simtools.relays import TcpRelay
from tests.companion.mqtt.helpers import (
    broker_max_packet_bytes,
    broker_refuses,
    command,
    recording,
)

pytestmark = [pytest.mark.integration]

VEHICLE = "uav-7"


def mission_yaml(name: str = "north-field", goal: str = "[40, 30]", replace: bool = False) -> bytes:
    return (
        f"name: {name}\naltitude_m: 15\ncruise_m_s: 4\nplanner: hierarchical\n"
        f"goal: {goal}\nend_action: hold\nreplace: {str(replace).lower()}\n"
    ).encode()


@dataclass
class StandInFlight:
    """What mission control reaches of a flying mission; records the commands."""

    mission: Mission
    commands: list[str] = field(default_factory=list)
    paused: bool = False
    keyframes: int = 0
    refuse: str | None = None

    def mission_state(self) -> str:
        return "paused" if self.paused else "transit"

    def progress(self) -> Progress:
        return Progress(12.0, 12.0, 0, len(self.mission.targets))

    def cost_under(self, north_m: float, east_m: float) -> float | None:
        return 0.25

    def command(self, name: str, reason: str) -> str | None:
        if self.refuse is not None:
            return self.refuse
        self.commands.append(name)
        if name in ("pause", "resume"):
            self.paused = name == "pause"
        return None


@contextlib.asynccontextmanager
async def bridge_on(
    port: int, control: MissionControl, keepalive_s: int = 10
) -> AsyncIterator[MqttBridge]:
    config = MqttConfig(
        broker_url=f"mqtt://127.0.0.1:{port}",
        vehicle_id=VEHICLE,
        keepalive_s=keepalive_s,
        reconnect_max_s=1.0,
    )
    bridge = MqttBridge(config, control, lambda: status_of(control, VEHICLE))
    control.listeners.append(bridge.publish_status)
    task = asyncio.create_task(bridge.run(), name="mqtt")
    try:
        deadline = time.monotonic() + 10.0
        while not bridge.connected:
            assert time.monotonic() < deadline, "the bridge never connected"
            await asyncio.sleep(0.02)
        yield bridge
    finally:
        bridge.stop()
        try:
            async with asyncio.timeout(5.0):
                await task
        finally:
            task.cancel()


@pytest.fixture
async def broker(tmp_path: Path) -> AsyncIterator[Mosquitto]:
    async with Mosquitto(tmp_path / "broker") as b:
        yield b


async def fly(control: MissionControl, payload: bytes) -> StandInFlight:
    """Make ``payload``'s mission the flying one (as the missions task does on start)."""
    mission = parse_mission_payload(payload)
    control.start(Loaded(mission, mission_digest(mission)))
    start = await asyncio.wait_for(control.next_start(), 1.0)
    flight = StandInFlight(start.loaded.mission)
    control.flying_now(start, flight)
    return flight


async def test_an_upload_is_acked_on_the_response_topic_and_again_as_a_duplicate(
    broker: Mosquitto,
) -> None:
    control = MissionControl()
    async with bridge_on(broker.port, control), recording(broker.host, broker.port, VEHICLE) as rec:
        reply, copy = await rec.request("mission/upload", mission_yaml())
        ack = reply.payload
        assert ack["accepted"] is True and ack["duplicate"] is False, ack
        assert ack["mission_id"] == "north-field" and len(ack["digest"]) >= 16
        assert copy.payload == ack  # the fixed ack topic has the same, with the correlation
        assert control.loaded is not None and control.loaded.digest == ack["digest"]
        again, _ = await rec.request("mission/upload", mission_yaml())
        assert again.payload["accepted"] is True and again.payload["duplicate"] is True
        assert again.payload["digest"] == ack["digest"]
        # A changed mission under the same id is new: it replaces the loaded one.
        other, _ = await rec.request("mission/upload", mission_yaml(goal="[41, 30]"))
        assert other.payload["duplicate"] is False and other.payload["replaced"] is True
        assert control.loaded.digest == other.payload["digest"] != ack["digest"]


async def test_a_bad_upload_is_refused_with_its_path_and_changes_nothing(
    broker: Mosquitto,
) -> None:
    from tests.mission.invalid_cases import INVALID_CASES

    control = MissionControl()
    async with bridge_on(broker.port, control), recording(broker.host, broker.port, VEHICLE) as rec:
        good, _ = await rec.request("mission/upload", mission_yaml())
        loaded = control.loaded
        limit = broker_max_packet_bytes()
        for name, payload, path in INVALID_CASES:
            if len(payload) > limit:  # the broker itself refuses it: it never arrives
                assert await broker_refuses(
                    broker.host, broker.port, rec.topic("mission/upload"), payload
                ), name
                continue
            reply, _ = await rec.request("mission/upload", payload)
            ack = reply.payload
            assert ack["accepted"] is False, name
            assert path in [e["path"] for e in ack["errors"]], (name, ack["errors"])
            assert all(e["reason"] for e in ack["errors"]), name
        assert control.loaded is loaded  # untouched
    assert good.payload["accepted"]


async def test_uploads_while_flying_need_replace_and_replace_hands_over_in_the_air(
    broker: Mosquitto,
) -> None:
    control = MissionControl()
    async with bridge_on(broker.port, control), recording(broker.host, broker.port, VEHICLE) as rec:
        flight = await fly(control, mission_yaml())
        refused, _ = await rec.request("mission/upload", mission_yaml("south", "[-20, 5]"))
        ack = refused.payload
        assert ack["accepted"] is False
        assert [e["path"] for e in ack["errors"]] == ["replace"]
        assert "flying" in ack["errors"][0]["reason"]
        assert flight.commands == [] and control.loaded is None
        # The flying mission again: a duplicate, not a refusal.
        dup, _ = await rec.request("mission/upload", mission_yaml())
        assert dup.payload["accepted"] and dup.payload["duplicate"]
        # Refused by the flight itself (a landing under way): still nothing changes.
        flight.refuse = "a landing or a return to launch is under way"
        landing, _ = await rec.request(
            "mission/upload", mission_yaml("south", "[-20, 5]", replace=True)
        )
        assert landing.payload["accepted"] is False
        assert landing.payload["errors"][0]["reason"] == flight.refuse
        flight.refuse = None
        replaced, _ = await rec.request(
            "mission/upload", mission_yaml("south", "[-20, 5]", replace=True)
        )
        assert replaced.payload["accepted"] and replaced.payload["replaced"], replaced.payload
        assert flight.commands == ["replace"]
        # The old mission ends holding in the air; the new one starts from there.
        control.ended(airborne=True)
        start = await asyncio.wait_for(control.next_start(), 1.0)
        assert start.loaded.mission_id == "south" and start.takeover is True


async def test_commands_are_acked_with_their_correlation_and_checked(
    broker: Mosquitto,
) -> None:
    control = MissionControl()
    async with bridge_on(broker.port, control), recording(broker.host, broker.port, VEHICLE) as rec:
        none, copy = await rec.request("command", command("start", id="a1"))
        assert none.payload == {
            "command": "start",
            "accepted": False,
            "reason": "no mission loaded: upload one first",
            "id": "a1",
        }
        assert copy.payload == none.payload
        nothing, _ = await rec.request("command", command("pause"))
        assert nothing.payload["accepted"] is False and "no mission" in nothing.payload["reason"]
        bad, _ = await rec.request("command", b'{"command": "jump", "id": 5}')
        assert bad.payload["accepted"] is False and bad.payload["id"] == 5
        assert "jump" in bad.payload["reason"]
        await rec.request("mission/upload", mission_yaml())
        wrong, _ = await rec.request("command", command("start", mission_id="other"))
        assert wrong.payload["accepted"] is False and "other" in wrong.payload["reason"]
        started, _ = await rec.request("command", command("start", mission_id="north-field"))
        assert started.payload["accepted"] is True, started.payload
        start = await asyncio.wait_for(control.next_start(), 1.0)
        assert start.loaded.mission_id == "north-field" and start.takeover is False
        flight = StandInFlight(start.loaded.mission)
        control.flying_now(start, flight)
        twice, _ = await rec.request("command", command("start"))
        assert twice.payload["accepted"] is False and "flying" in twice.payload["reason"]
        for name in ("pause", "resume", "rtl", "land", "abort"):
            ack, _ = await rec.request("command", command(name, id=name))
            assert ack.payload["accepted"] is True and ack.payload["id"] == name, ack.payload
        assert flight.commands == ["pause", "resume", "rtl", "land", "abort"]
        status = await rec.wait_for("status", lambda s: s.payload["state"] == "flying")
        assert status.payload["mission_id"] == "north-field"


async def test_the_bridge_reconnects_resubscribes_and_acks_after_a_broker_restart(
    broker: Mosquitto,
) -> None:
    control = MissionControl()
    async with (
        bridge_on(broker.port, control) as bridge,
        recording(broker.host, broker.port, VEHICLE) as rec,
    ):
        first, _ = await rec.request("command", command("start"))
        assert first.payload["accepted"] is False
        await asyncio.to_thread(broker.kill)
        await asyncio.sleep(1.0)
        assert not bridge.connected
        # Queued while the broker is away: sent after the reconnect, none dropped
        # (retained, so that the test's own client sees it whenever it is back).
        away = f"{bridge.topics.root}/test/while-away"
        bridge.publish(away, json.dumps({"kind": "while-away"}).encode(), retain=True)
        await asyncio.to_thread(broker.start)
        restarted = time.monotonic()
        while bridge.connections < 2:
            assert time.monotonic() - restarted < 5.0, "no reconnect within 5 s"
            await asyncio.sleep(0.05)
        await rec.connected()
        await rec.wait_for("test/while-away")
        again, _ = await rec.request("mission/upload", mission_yaml())
        assert again.payload["accepted"] is True
        assert bridge.dropped == 0


async def test_status_is_retained_and_the_last_will_says_offline_when_the_link_dies(
    broker: Mosquitto,
) -> None:
    control = MissionControl()
    # The companion reaches the broker through a relay: stopping it drops the TCP
    # connection without a DISCONNECT, as a lost radio link or a crash would.
    with TcpRelay(broker.port) as relay:
        async with bridge_on(relay.port, control, keepalive_s=2):
            await asyncio.sleep(0.3)  # the first status is out
            # A client that connects afterwards gets the retained status at once.
            async with recording(broker.host, broker.port, VEHICLE) as rec:
                status = await rec.wait_for("status", timeout_s=3.0)
                assert status.retain and status.payload["state"] == "idle"
                assert status.payload["vehicle_id"] == VEHICLE
                relay.stop()
                cut = time.monotonic()
                offline = await rec.wait_for(
                    "status", lambda s: s.payload["state"] == "offline", timeout_s=6.0
                )
                assert offline.time_s - cut < 4.0  # at once, or after 1.5 keep-alives
    async with recording(broker.host, broker.port, VEHICLE) as later:
        kept = await later.wait_for("status", timeout_s=3.0)
        assert kept.retain and kept.payload["state"] == "offline"


async def test_telemetry_is_published_at_its_rate_while_idle(broker: Mosquitto) -> None:
    control = MissionControl()
    vehicle = VehicleTelemetry(None)
    async with (
        bridge_on(broker.port, control) as bridge,
        recording(broker.host, broker.port, VEHICLE) as rec,
    ):
        task = asyncio.create_task(telemetry_task(bridge, vehicle, control), name="telemetry")
        try:
            await asyncio.sleep(2.6)
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
    times = [s.time_s for s in rec.on("telemetry")]
    assert len(times) >= 9, len(times)  # 4 Hz for 2.6 s
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert max(gaps) < 0.5
    last = rec.on("telemetry")[-1].payload
    assert last["mission_state"] == "idle" and last["north_m"] is None
    assert last["cost_under_vehicle"] is None and last["link"] == "up"
