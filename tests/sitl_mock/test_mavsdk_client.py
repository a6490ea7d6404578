"""The real MAVSDK 4.x asyncio client against the mock, in both flavours."""

from __future__ import annotations

import asyncio
import math
import time

import pytest
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityBodyYawspeed, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.telemetry import FlightMode

from sitl_mock import mock_vehicle
from tests.conftest import wait_for_value
from tests.sitl_mock.mavsdk_helpers import ask_for_telemetry, connected, heading_error_deg

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ALTITUDE_TOL_M = 0.3
POSITION_TOL_M = 0.5
HEADING_TOL_DEG = 5.0


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
async def test_full_flight(flavour: str) -> None:
    async with mock_vehicle(flavour) as mock, connected(mock.endpoints[0].mavsdk_url) as system:
        telemetry, action, offboard = (
            TelemetryAsync(system),
            ActionAsync(system),
            OffboardAsync(system),
        )
        # A real ArduCopter streams nothing of this until asked; PX4 does anyway.
        await ask_for_telemetry(telemetry)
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

        # One setpoint, then start: PX4 only needs it newer than COM_OF_LOSS_T,
        # and MAVSDK re-sends it at 20 Hz from here on.
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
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
        await wait_for_value(system.is_connected, bool, 5.0, "connected")
        attitude = TelemetryAsync(system).attitude_euler
        stopped = time.monotonic()
        mock.vehicle.stop_heartbeats()
        await wait_for_value(system.is_connected, lambda c: not c, 6.0, "link lost")
        lost_after = time.monotonic() - stopped
        # MAVSDK counts a link lost 3 s after the last heartbeat, which went out
        # up to 1 s (the heartbeat period) before they stopped.
        assert 1.8 <= lost_after <= 4.0, f"link lost {lost_after:.2f} s after the heartbeats"
        # Only the heartbeats stopped: the rest of the telemetry still flows.
        before = (await attitude()).timestamp_us
        await asyncio.sleep(0.3)
        assert (await attitude()).timestamp_us > before
        resumed = time.monotonic()
        mock.vehicle.resume_heartbeats()
        await wait_for_value(system.is_connected, bool, 5.0, "reconnected")
        # The next heartbeat is due at once: back within a heartbeat period.
        assert time.monotonic() - resumed <= 1.5


async def test_arming_refused_until_estimate_ready() -> None:
    async with (
        mock_vehicle("px4", tcp_links=0) as mock,
        connected(mock.endpoints[0].mavsdk_url) as system,
    ):
        from mavsdk.plugins.action import ActionError

        action = ActionAsync(system)
        if mock.vehicle.now_s() < mock.vehicle.estimator_ready_s - 0.5:
            with pytest.raises(ActionError, match="COMMAND_DENIED"):
                await action.arm()
        else:
            pytest.fail("discovery took longer than the estimator start-up; test is void")
        assert any("not ready" in t for t in mock.vehicle.statustexts)
        await wait_for_value(TelemetryAsync(system).health_all_ok, bool, 10.0, "health OK")
        await action.arm()
        assert mock.vehicle.armed
        assert not math.isnan(mock.vehicle.truth.yaw_rad)
