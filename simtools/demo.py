"""``companion demo``: fly a mission against the bundled mock vehicle, end to end.

Starts the mock autopilot on free local ports, connects to it over MAVLink with
MAVSDK exactly as on a real vehicle, takes off, enters offboard, steers to each
target of the mission with velocity setpoints, and lands. Every step runs under
a deadline; any failure leaves the link through its failsafe path.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path

from companion.errors import VehicleRefused
from companion.guidance import GuidanceConfig, velocity_to_target
from companion.link import LinkConfig, VehicleLink
from mission.model import Mission, load_mission

log = logging.getLogger(__name__)

DEFAULT_MISSION = (
    Path(__file__).resolve().parent.parent / "mission" / "examples" / "demo-square.yaml"
)


@dataclass(frozen=True)
class DemoResult:
    """What the demo flew. Distances in metres, time in seconds."""

    reached: bool
    flight_m: float
    duration_s: float
    final_error_m: float


async def _wait(ok: Callable[[], Awaitable[bool]], timeout_s: float, what: str) -> None:
    try:
        async with asyncio.timeout(timeout_s):
            # MAVSDK's latest-value getters are polled: its subscriptions would
            # queue every update unboundedly on a foreign thread.
            while not await ok():  # noqa: ASYNC110
                await asyncio.sleep(0.1)
    except TimeoutError as exc:
        raise VehicleRefused(what, f"not reached within {timeout_s} s") from exc


async def fly_mission(link: VehicleLink, mission: Mission, rate_hz: float = 10.0) -> DemoResult:
    """Take off, fly ``mission``'s targets in offboard, land. Returns what was flown."""
    from mavsdk.asyncio.plugins.offboard import VelocityNedYaw

    tel, action, offboard = link.telemetry, link.action, link.offboard

    async def healthy() -> bool:
        return bool(await tel.health_all_ok())

    await _wait(healthy, 30.0, "health OK")
    await link.call("set takeoff altitude", action.set_takeoff_altitude(mission.altitude_m))
    await link.call("arm", action.arm())
    await link.call("takeoff", action.takeoff())

    async def at_altitude() -> bool:
        pv = await tel.position_velocity_ned()
        return bool(-pv.position.down_m > mission.altitude_m - 0.5)

    await _wait(at_altitude, 60.0, "takeoff altitude")
    # MAVSDK's own order: one setpoint, then start (PX4 needs a setpoint newer
    # than COM_OF_LOSS_T; MAVSDK keeps re-sending it at 20 Hz).
    await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    await link.call("start offboard", offboard.start())
    link.offboard_started = True

    cfg = GuidanceConfig(cruise_m_s=mission.cruise_m_s, altitude_m=mission.altitude_m)
    t0 = time.monotonic()
    flight_m = 0.0
    last: tuple[float, float] | None = None
    error_m = math.inf
    period = 1.0 / rate_hz
    loop = asyncio.get_running_loop()
    for target in mission.targets:
        deadline = loop.time() + 600.0
        while loop.time() < deadline:
            tick = loop.time()
            pv = await tel.position_velocity_ned()
            here = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
            if last is not None:
                flight_m += math.hypot(here[0] - last[0], here[1] - last[1])
            last = (here[0], here[1])
            error_m = math.hypot(target.north_m - here[0], target.east_m - here[1])
            if error_m < mission.goal_tolerance_m:
                break
            cmd = velocity_to_target(here, (target.north_m, target.east_m), cfg)
            await offboard.set_velocity_ned(VelocityNedYaw(*cmd))
            await asyncio.sleep(max(0.0, period - (loop.time() - tick)))
        else:
            break
    reached = error_m < mission.goal_tolerance_m
    await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    await link.call("stop offboard", offboard.stop())
    link.offboard_started = False
    await link.call("land", action.land())

    async def disarmed() -> bool:
        return not await tel.armed()

    await _wait(disarmed, 120.0, "landing")
    return DemoResult(reached, flight_m, time.monotonic() - t0, error_m)


async def run_demo(mission_path: Path, flavour: str) -> DemoResult:
    """Start the mock vehicle, fly the mission against it, stop the mock."""
    from sitl_mock import mock_vehicle

    mission = load_mission(mission_path)
    async with mock_vehicle(flavour, tcp_links=0) as mock:
        url = mock.endpoints[0].mavsdk_url
        print(f"mock {flavour} vehicle up; companion connecting on {url}", flush=True)
        async with VehicleLink(LinkConfig(url)) as link, asyncio.TaskGroup() as tg:
            streams = tg.create_task(link.keep_streams(), name="keep-streams")
            try:
                result = await fly_mission(link, mission)
            finally:
                streams.cancel()
    return result
