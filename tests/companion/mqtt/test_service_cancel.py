"""``serve`` (companion/mqtt/service.py) with stand-ins for the Application and the
flight, its broker down: a cancellation of serve itself always propagates, even
while it waits for a flying mission to leave at shutdown, and no task of it
outlives it outside the root TaskGroup."""

from __future__ import annotations

import asyncio
import socket
from dataclasses import dataclass, field
from typing import Any, cast

import pytest

from companion.mqtt.service import serve
from companion.runtime.config import AppConfig, MqttConfig
from companion.runtime.run_types import RunOptions, RunResult
from companion.runtime.telemetry import VehicleTelemetry
from mission.model import Mission, parse_mission
from tests.companion.mqtt.test_bridge import StandInFlight

MISSION = "name: stand-in\ngoal: [10, 10]\n"


@dataclass
class StandInApp(StandInFlight):
    listeners: list[Any] = field(default_factory=list)
    closed: bool = False

    def close(self) -> None:
        self.closed = True


def closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def test_cancelling_serve_while_a_mission_leaves_is_a_cancellation() -> None:
    mqtt = MqttConfig(broker_url=f"mqtt://127.0.0.1:{closed_port()}", vehicle_id="uav-x")
    options = RunOptions(
        "udpin://127.0.0.1:1", "unused", parse_mission(MISSION), AppConfig(mqtt=mqtt)
    )
    vehicle = VehicleTelemetry(cast(Any, None))
    shutdown = asyncio.Event()
    flying = asyncio.Event()

    async def application(mission: Mission, takeover: bool) -> Any:
        return StandInApp(mission)

    async def fly(app: Any, stop: asyncio.Event) -> RunResult:
        flying.set()
        await asyncio.sleep(3600)  # a failsafe path that takes its time
        raise AssertionError("unreachable")

    async with asyncio.TaskGroup() as root:
        service = root.create_task(
            serve(options, vehicle, root, application, fly, shutdown), name="service"
        )
        await asyncio.wait_for(flying.wait(), 5.0)
        shutdown.set()  # serve now waits for the mission to leave
        await asyncio.sleep(0.2)
        assert not service.done()
        service.cancel()
        with pytest.raises(asyncio.CancelledError):
            await service
    assert service.cancelled()
    # Everything serve started ran in the root group and is over with it.
    left = [t.get_name() for t in asyncio.all_tasks() if t is not asyncio.current_task()]
    assert not any(n in ("mqtt", "telemetry", "missions", "service-shutdown") for n in left), left
