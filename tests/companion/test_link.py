"""VehicleLink against the mock: errors inside the context stop the vehicle."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from mavsdk.asyncio.plugins.offboard import VelocityNedYaw

from companion import ConfigError, LinkError, VehicleRefused
from companion.link import LinkConfig, VehicleLink
from sitl_mock import mock_vehicle
from sitl_mock.modes import Behaviour
from sitl_mock.testing import free_udp_port
from tests.conftest import wait_for_value

pytestmark = [pytest.mark.integration]


def test_bad_url_names_the_field() -> None:
    with pytest.raises(ConfigError) as info:
        LinkConfig("http://example")
    assert info.value.field == "link.url"


async def test_no_autopilot_is_a_link_error() -> None:
    url = f"udpin://127.0.0.1:{free_udp_port()}"
    with pytest.raises(LinkError) as info:
        async with VehicleLink(LinkConfig(url, discovery_timeout_s=1.0)):
            pass
    assert info.value.url == url


@pytest.mark.slow
@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
async def test_error_inside_the_link_is_the_failsafe_path(flavour: str) -> None:
    class Boom(Exception):
        pass

    async with mock_vehicle(flavour, tcp_links=0) as mock:
        vehicle = mock.vehicle
        with pytest.raises(Boom):
            async with VehicleLink(LinkConfig(mock.endpoints[0].mavsdk_url)) as link:
                await wait_for_value(link.telemetry.health_all_ok, bool, 10.0, "health")
                await link.action.set_takeoff_altitude(5.0)
                await link.action.arm()
                await link.action.takeoff()
                await wait_for_value(
                    link.telemetry.position_velocity_ned,
                    lambda pv: pv.position.down_m < -4.8,
                    20.0,
                    "5 m",
                )
                await link.offboard.set_velocity_ned(VelocityNedYaw(0, 0, 0, 0))
                await asyncio.sleep(1.2)
                await link.offboard.start()
                link.offboard_started = True
                await link.offboard.set_velocity_ned(VelocityNedYaw(3.0, 0, 0, 0))
                await asyncio.sleep(2.0)
                assert float(vehicle.truth.velocity_ned_m_s[0]) > 2.5
                raise Boom("planner crashed")
        # The context exited through the failsafe: out of offboard and braking to a stop.
        assert vehicle.mode.behaviour in (Behaviour.HOLD, Behaviour.BRAKE)
        await asyncio.sleep(3.0)
        assert float(np.linalg.norm(vehicle.truth.velocity_ned_m_s)) < 0.2
        assert vehicle.armed and not vehicle.truth.on_ground


async def test_refusal_carries_the_autopilots_answer() -> None:
    from sitl_mock import LinkSpec, VehicleConfig

    never_ready = VehicleConfig(
        links=(LinkSpec("tcpin", "127.0.0.1", 0),), estimator_ready_s=3600.0
    )
    async with (
        mock_vehicle("px4", tcp_links=0, config=never_ready) as mock,
        VehicleLink(LinkConfig(mock.endpoints[0].mavsdk_url)) as link,
    ):
        with pytest.raises(VehicleRefused) as info:
            await link.call("arm", link.action.arm())
    assert info.value.action == "arm"
    assert info.value.result == "COMMAND_DENIED"
