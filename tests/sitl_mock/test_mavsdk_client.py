"""The real MAVSDK 4.x asyncio client against the mock, in both flavours."""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import AsyncIterator

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, System
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityBodyYawspeed, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.telemetry import FlightMode

from sitl_mock import mock_vehicle
from tests.conftest import wait_for_value

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ALTITUDE_TOL_M = 0.3
POSITION_TOL_M = 0.5
HEADING_TOL_DEG = 5.0


@contextlib.asynccontextmanager
async def connected(url: str) -> AsyncIterator[System]:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(url)
        system = await sdk.first_autopilot(timeout_s=10.0)
        assert system is not None, f"no autopilot discovered on {url}"
        yield system


def heading_error_deg(actual: float, expected: float) -> float:
    return abs((actual - expected + 180.0) % 360.0 - 180.0)


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
async def test_full_flight(flavour: str) -> None:
    async with mock_vehicle(flavour) as mock, connected(mock.endpoints[0].mavsdk_url) as system:
        telemetry, action, offboard = (
            TelemetryAsync(system),
            ActionAsync(system),
            OffboardAsync(system),
        )
        await wait_for_value(telemetry.health_all_ok, bool, 15.0, "health all OK")
        health = await telemetry.health()
        assert health.is_global_position_ok and health.is_home_position_ok and health.is_armable

        await action.set_takeoff_altitude(10.0)
        await action.arm()
        await wait_for_value(telemetry.armed, bool, 3.0, "armed")
        await action.takeoff()

        async def ned():
            return (await telemetry.position_velocity_ned()).position

        await wait_for_value(ned, lambda p: p.down_m < -9.8, 20.0, "10 m altitude")
        await asyncio.sleep(1.0)  # let the climb settle before measuring
        hover = await ned()
        assert abs(-hover.down_m - 10.0) < ALTITUDE_TOL_M

        # PX4 wants setpoints streaming before OFFBOARD; MAVSDK streams at 20 Hz.
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await asyncio.sleep(1.2)
        await offboard.start()
        await wait_for_value(
            telemetry.flight_mode, lambda m: m == FlightMode.OFFBOARD, 3.0, "OFFBOARD mode"
        )
        start = await ned()
        await offboard.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
        await asyncio.sleep(5.0)
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await asyncio.sleep(3.0)
        moved = await ned()
        assert abs(moved.north_m - start.north_m - 5.0) < POSITION_TOL_M
        assert abs(moved.east_m - start.east_m) < POSITION_TOL_M
        assert abs(moved.down_m - start.down_m) < ALTITUDE_TOL_M

        await offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 30.0))
        await asyncio.sleep(3.0)
        await offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
        await asyncio.sleep(1.0)
        attitude = await telemetry.attitude_euler()
        assert heading_error_deg(attitude.yaw_deg, 90.0) < HEADING_TOL_DEG

        await offboard.stop()
        await wait_for_value(
            telemetry.flight_mode, lambda m: m != FlightMode.OFFBOARD, 3.0, "leaving OFFBOARD"
        )
        await action.land()
        await wait_for_value(telemetry.armed, lambda armed: not armed, 40.0, "disarm on landing")
        landed = await ned()
        assert abs(landed.down_m) < 0.05
        assert abs(landed.north_m - moved.north_m) < POSITION_TOL_M
        truth = mock.vehicle.truth
        assert truth.on_ground and not mock.vehicle.armed


async def test_heartbeat_loss_is_reported_and_recovered() -> None:
    async with (
        mock_vehicle("px4", tcp_links=0) as mock,
        connected(mock.endpoints[0].mavsdk_url) as system,
    ):
        assert await wait_for_value(system.is_connected, bool, 5.0, "connected") is True
        mock.vehicle.stop_heartbeats()
        lost = await wait_for_value(system.is_connected, lambda c: not c, 6.0, "link lost")
        assert lost is False
        mock.vehicle.resume_heartbeats()
        assert await wait_for_value(system.is_connected, bool, 5.0, "reconnected") is True


async def test_arming_refused_until_estimate_ready() -> None:
    async with (
        mock_vehicle("px4", tcp_links=0) as mock,
        connected(mock.endpoints[0].mavsdk_url) as system,
    ):
        from mavsdk.plugins.action import ActionError

        action = ActionAsync(system)
        if mock.vehicle.now_s() < mock.vehicle.config.estimator_ready_s - 0.5:
            with pytest.raises(ActionError, match="COMMAND_DENIED"):
                await action.arm()
        else:
            pytest.fail("discovery took longer than the estimator start-up; test is void")
        assert any("not ready" in t for t in mock.vehicle.statustexts)
        await wait_for_value(TelemetryAsync(system).health_all_ok, bool, 10.0, "health OK")
        await action.arm()
        assert mock.vehicle.armed
        assert not math.isnan(mock.vehicle.truth.yaw_rad)
