"""MAVSDK's own offboard example, in its own order, against both flavours.

The example (MAVSDK-Python examples/offboard_velocity_ned.py, as ported to
``mavsdk.asyncio``): connect, wait for health, arm, take off, send *one*
setpoint and call ``offboard.start()`` at once, fly, ``offboard.stop()``,
land. Real PX4 accepts that order (its offboard check only wants the last
setpoint newer than COM_OF_LOSS_T), and so must the mock. The only step the
example lacks is asking for telemetry rates, without which a real ArduCopter
sends no position at all.
"""

from __future__ import annotations

import asyncio

import pytest
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.telemetry import FlightMode

from sitl_mock import mock_vehicle
from tests.conftest import wait_for_value
from tests.sitl_mock.mavsdk_helpers import ask_for_telemetry, connected

pytestmark = [pytest.mark.integration, pytest.mark.slow]

# Where MAVSDK's offboard.stop() leaves each: PX4 HOLD, and on ArduCopter the
# BRAKE that MAVSDK sends hands over to LOITER (as the real one ends up).
AFTER_STOP = {"px4": "AUTO.LOITER", "ardupilot": "LOITER"}


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
async def test_mavsdk_example_order(flavour: str) -> None:
    async with (
        mock_vehicle(flavour, tcp_links=0) as mock,
        connected(mock.endpoints[0].mavsdk_url) as system,
    ):
        telemetry, action, offboard = (
            TelemetryAsync(system),
            ActionAsync(system),
            OffboardAsync(system),
        )
        refused = await ask_for_telemetry(telemetry)
        if flavour == "ardupilot":
            assert refused == [], f"ArduCopter accepts every rate MAVSDK asks; refused {refused}"
        await wait_for_value(telemetry.health_all_ok, bool, 15.0, "health all OK")

        await action.set_takeoff_altitude(3.0)
        await action.arm()
        await action.takeoff()

        async def ned():  # type: ignore[no-untyped-def]
            return await telemetry.position_velocity_ned()

        await wait_for_value(ned, lambda pv: pv.position.down_m < -2.8, 15.0, "3 m")

        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await offboard.start()  # at once: raises OffboardError if the vehicle refuses
        await wait_for_value(
            telemetry.flight_mode, lambda m: m == FlightMode.OFFBOARD, 3.0, "OFFBOARD"
        )
        await offboard.set_velocity_ned(VelocityNedYaw(1.5, 0.0, 0.0, 0.0))
        await asyncio.sleep(2.5)
        assert (await ned()).velocity.north_m_s == pytest.approx(1.5, abs=0.1)

        await offboard.stop()
        await wait_for_value(telemetry.flight_mode, lambda m: m == FlightMode.HOLD, 3.0, "HOLD")

        async def mode_name() -> str:
            return mock.vehicle.mode.name

        await wait_for_value(mode_name, lambda n: n == AFTER_STOP[flavour], 4.0, "hold mode")
        await action.land()
        await wait_for_value(telemetry.armed, lambda armed: not armed, 20.0, "disarm on landing")
        assert mock.vehicle.truth.on_ground
