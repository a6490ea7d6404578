"""``mission watch`` as a subprocess against a real mosquitto, fed the service's own
messages (built with companion.mqtt.messages and published as the service does):
the events come out between the telemetry lines, and ``--until-end`` exits when the
mission it follows ends, with its outcome (0 done, 4 aborted, 1 not started).
A real flown mission: tests/companion/mqtt/test_service_flight.py."""

from __future__ import annotations

import asyncio
import contextlib
import json
import sys
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any

import aiomqtt
import pytest

from companion.mqtt.messages import Event, Telemetry, Topics, encode
from companion.mqtt.watch import Follower, event_line
from companion.runtime.run_types import Progress
from simtools.broker import Mosquitto

pytestmark = [pytest.mark.integration]

VEHICLE = "uav-watch"
TOPICS = Topics(VEHICLE)


def telemetry(state: str, mission_id: str | None) -> bytes:
    return encode(
        Telemetry(
            time.time(), VEHICLE, 12.5, 3.0, -4.0, -15.0, 90.0, None, None, None,
            0.0, 0.0, 0.0, "OFFBOARD", True, 80.0, "up", state, mission_id, None,
            Progress(40.0, 20.0, 0, 1), 2.0, 0.1,
        )
    )  # fmt: skip


def transition(mission_id: str, before: str, after: str, reason: str) -> bytes:
    data = {"from_state": before, "to_state": after, "reason": reason}
    message = f"{before} -> {after}: {reason}"
    return encode(Event("transition", "info", message, mission_id, time.time(), 30.0, data))


def event(mission_id: str, kind: str, severity: str, message: str, **data: Any) -> bytes:
    return encode(Event(kind, severity, message, mission_id, time.time(), 31.0, data))


@dataclass
class Watcher:
    """A ``mission watch`` subprocess and every stdout line it printed so far."""

    proc: asyncio.subprocess.Process
    lines: list[str] = field(default_factory=list)
    printed: asyncio.Event = field(default_factory=asyncio.Event)

    async def read(self) -> None:
        assert self.proc.stdout is not None
        async for raw in self.proc.stdout:
            self.lines.append(raw.decode().rstrip("\n"))
            self.printed.set()

    async def wait_for(self, predicate: Any, timeout_s: float = 20.0) -> None:
        async with asyncio.timeout(timeout_s):
            while not any(predicate(line) for line in self.lines):
                self.printed.clear()
                await self.printed.wait()


@contextlib.asynccontextmanager
async def watching(
    broker: Mosquitto, *extra: str, vehicle_id: str = VEHICLE
) -> AsyncIterator[Watcher]:
    """``mission watch --vehicle vehicle_id ...extra`` running; killed at the end if
    it has not exited."""
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "companion.mqtt.operator_cli", "watch",
        "--vehicle", vehicle_id, "--broker", broker.url, *extra,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    watcher = Watcher(proc)
    reader = asyncio.create_task(watcher.read(), name="watch-stdout")
    try:
        yield watcher
    finally:
        if proc.returncode is None:
            proc.kill()
        await proc.wait()
        await reader


async def subscribed(client: aiomqtt.Client, watcher: Watcher) -> None:
    """Publish idle telemetry until the watcher prints it: it is subscribed then."""
    async with asyncio.timeout(30.0):
        while not watcher.lines:
            await client.publish(TOPICS.telemetry, telemetry("idle", None), qos=0)
            await asyncio.sleep(0.2)


# The service's messages for mission m-1 (and a mission m-2 that is not followed),
# ending as each case says; with the exit code and the last lines expected.
FLIGHT = [
    (TOPICS.events, transition("m-1", "preflight", "arm", "preflight passed")),
    (TOPICS.telemetry, telemetry("arm", "m-1")),
    (TOPICS.events, transition("m-1", "arm", "takeoff", "armed")),
    (TOPICS.events, event("m-1", "low_battery", "warning", "battery at 24 %: rtl")),
    (TOPICS.telemetry, telemetry("transit", "m-1")),
    # Another mission's end (a stale upload's refusal) is not the followed one's.
    (TOPICS.events, event("m-2", "error", "critical", "m-2 not started", mission_end="x")),
    (TOPICS.events, transition("m-2", "transit", "done", "goal reached")),
]
ENDINGS = {
    "done": (transition("m-1", "end_action", "done", "landed"), 0),
    "aborted": (transition("m-1", "failsafe", "aborted", "camera lost: hold"), 4),
    "not started": (
        event("m-1", "error", "critical", "mission m-1 not started: x", mission_end="not_started"),
        1,
    ),
    "not flown": (
        event("m-1", "abort", "warning", "mission m-1 not flown: y", mission_end="not_flown"),
        4,
    ),
}


@pytest.mark.parametrize("ending", list(ENDINGS))
async def test_watch_until_end_prints_the_events_and_exits_with_the_outcome(
    tmp_path: Any, ending: str
) -> None:
    last, code = ENDINGS[ending]
    async with (
        Mosquitto(tmp_path / "broker") as broker,
        aiomqtt.Client(broker.host, broker.port, protocol=aiomqtt.ProtocolVersion.V5) as client,
        watching(broker, "--until-end") as watcher,
    ):
        await subscribed(client, watcher)
        for topic, payload in [*FLIGHT, (TOPICS.events, last)]:
            await client.publish(topic, payload, qos=1)
        async with asyncio.timeout(20.0):
            rc = await watcher.proc.wait()
        await asyncio.sleep(0.1)  # the reader drains the pipe
        lines = watcher.lines
        assert rc == code, lines
        events = [line for line in lines if line.startswith("event ")]
        assert events[:3] == [
            "event info transition m-1: preflight -> arm: preflight passed",
            "event info transition m-1: arm -> takeoff: armed",
            "event warning low_battery m-1: battery at 24 %: rtl",
        ]
        assert events[-1] == event_line(json.loads(last))
        # Between the telemetry lines, in the order they were published.
        arm_at = lines.index("event info transition m-1: preflight -> arm: preflight passed")
        assert lines[arm_at + 1].startswith("arm m-1 ned=(3.0, -4.0) alt_m=15.0 yaw_deg=90")
        assert lines[-1] == f"mission m-1 ended: exit {code}"
        # m-2's end came before m-1's and did not stop the watcher.
        assert any("m-2" in line for line in lines)


async def test_watch_without_until_end_runs_on_after_the_end(tmp_path: Any) -> None:
    async with (
        Mosquitto(tmp_path / "broker") as broker,
        aiomqtt.Client(broker.host, broker.port, protocol=aiomqtt.ProtocolVersion.V5) as client,
        watching(broker) as watcher,
    ):
        await subscribed(client, watcher)
        await client.publish(TOPICS.events, ENDINGS["done"][0], qos=1)
        await watcher.wait_for(lambda line: line.endswith("end_action -> done: landed"))
        await client.publish(TOPICS.telemetry, telemetry("idle", None), qos=1)
        await asyncio.sleep(1.0)
        assert watcher.proc.returncode is None  # still watching


async def test_watch_until_end_stops_when_the_vehicle_goes_offline(tmp_path: Any) -> None:
    offline = b'{"state": "offline", "vehicle_id": "uav-watch", "mission_id": null, "time_s": 1}'
    async with (
        Mosquitto(tmp_path / "broker") as broker,
        aiomqtt.Client(broker.host, broker.port, protocol=aiomqtt.ProtocolVersion.V5) as client,
        watching(broker, "--until-end") as watcher,
    ):
        await subscribed(client, watcher)
        await client.publish(TOPICS.status, offline, qos=1)  # not following yet: ignored
        await client.publish(TOPICS.telemetry, telemetry("transit", "m-1"), qos=1)
        await watcher.wait_for(lambda line: line.startswith("transit m-1"))
        assert watcher.proc.returncode is None
        await client.publish(TOPICS.status, offline, qos=1)
        async with asyncio.timeout(20.0):
            assert await watcher.proc.wait() == 3


def test_the_follower_takes_the_first_mission_seen_flying() -> None:
    f = Follower()
    f.telemetry({"mission_state": "idle", "mission_id": "loaded-only"})
    assert f.mission_id is None  # loaded, not flying: not followed yet
    assert f.event({"kind": "warning", "mission_id": "m-1", "data": {}}) is None
    assert f.mission_id is None  # a warning names no mission to follow
    f.telemetry({"mission_state": "transit", "mission_id": "m-1"})
    assert f.mission_id == "m-1"
    done = {"kind": "transition", "mission_id": "m-1", "data": {"to_state": "done"}}
    other = replace_id(done, "m-2")
    assert f.event(other) is None
    assert f.event(replace_id(done, "m-1", to_state="end_action")) is None
    assert f.event(done) == 0
    assert Follower("m-2").event(other) == 0


def replace_id(e: dict[str, Any], mission_id: str, **data: str) -> dict[str, Any]:
    return {**e, "mission_id": mission_id, "data": {**e["data"], **data}}


def test_a_watcher_that_began_after_the_transitions_ends_on_the_telemetry() -> None:
    late = Follower()
    assert late.telemetry({"mission_state": "transit", "mission_id": "m-1"}) is None
    assert late.telemetry({"mission_state": "aborted", "mission_id": "m-1"}) == 4
    assert Follower().telemetry({"mission_state": "done", "mission_id": "m-1"}) == 0
    # Once a transition was seen, the end is the transition's (printed with its reason).
    on_time = Follower()
    arm = {"kind": "transition", "mission_id": "m-1", "data": {"to_state": "arm"}}
    assert on_time.event(arm) is None
    assert on_time.telemetry({"mission_state": "done", "mission_id": "m-1"}) is None
