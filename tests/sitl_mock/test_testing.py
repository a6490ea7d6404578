"""The test harness: a crashed handler fails the test; faults are applied on the vehicle's loop."""

from __future__ import annotations

import asyncio
import threading
import time
from typing import Any

import pytest

from sitl_mock import FaultPlan, HandlerCrashed, mock_vehicle
from sitl_mock.links import Channel
from tests.sitl_mock.pilot import Pilot, flying_mock, m

pytestmark = [pytest.mark.integration]


def _broken(channel: Channel, msg: Any) -> None:
    raise RuntimeError("deliberately broken PING handler")


def _ping_then_check_the_link(url: str) -> None:
    pilot = Pilot(url)
    try:
        pilot.conn.mav.ping_send(0, 1, 0, 0)
        pilot.pump(0.3)
        # The link survived the crash: other handlers answer, heartbeats flow.
        assert pilot.command(m.MAV_CMD_REQUEST_MESSAGE, 148) == m.MAV_RESULT_ACCEPTED
        heartbeats = len(pilot.received("HEARTBEAT"))
        pilot.pump(1.1)
        assert len(pilot.received("HEARTBEAT")) > heartbeats
        assert not pilot.received("PING")
    finally:
        pilot.close()


async def test_a_broken_handler_fails_mock_vehicle_at_exit_but_keeps_the_link() -> None:
    with pytest.raises(HandlerCrashed, match="PING") as info:
        async with mock_vehicle("px4", udp_links=0) as mock:
            vehicle = mock.vehicle
            vehicle.apply(vehicle.services.handlers.__setitem__, "PING", _broken)
            await asyncio.to_thread(_ping_then_check_the_link, mock.endpoints[0].pymavlink_url)
            assert len(vehicle.handler_errors) == 1
    (error,) = info.value.errors
    assert error.message_type == "PING" and "deliberately broken" in error.error
    assert "RuntimeError" in error.traceback


def test_a_broken_handler_fails_a_vehicle_thread_at_exit() -> None:
    with pytest.raises(HandlerCrashed, match="deliberately broken"):  # noqa: SIM117
        with flying_mock("px4", ask_for_streams=False) as (thread, pilot):
            thread.call(thread.vehicle.services.handlers.__setitem__, "PING", _broken)
            pilot.conn.mav.ping_send(0, 1, 0, 0)
            pilot.pump(0.3)


def test_the_block_s_own_failure_is_not_masked_by_a_handler_crash() -> None:
    with pytest.raises(KeyError, match="the test's own"):  # noqa: SIM117
        with flying_mock("px4", ask_for_streams=False) as (thread, pilot):
            thread.call(thread.vehicle.services.handlers.__setitem__, "PING", _broken)
            pilot.conn.mav.ping_send(0, 1, 0, 0)
            pilot.pump(0.3)
            raise KeyError("the test's own")


async def test_faults_from_the_test_thread_run_on_the_vehicle_loop_and_are_applied_on_return() -> (
    None
):
    async with mock_vehicle("px4", udp_links=0, tcp_links=1) as mock:
        vehicle = mock.vehicle
        loop_thread = mock.thread.call(threading.current_thread)
        assert loop_thread.name == "mock-vehicle"
        assert loop_thread is not threading.current_thread()

        plan = FaultPlan(packet_loss=0.1)
        vehicle.set_faults(plan)
        assert vehicle.faults() is plan  # applied when set_faults returned
        vehicle.cut_links(30.0)
        assert vehicle.faults().link_cut(vehicle.now_s())
        vehicle.restore_links()
        assert not vehicle.faults().link_cut(vehicle.now_s())
        vehicle.stop_heartbeats(30.0)
        assert vehicle.faults().heartbeat_stopped(vehicle.now_s())

        # While the vehicle's loop is busy, a fault waits for it: it is applied
        # there, between two physics ticks, never under one.
        stall = threading.Thread(target=mock.thread.call, args=(time.sleep, 0.6))
        stall.start()
        await asyncio.sleep(0.1)
        t0 = time.monotonic()
        vehicle.resume_heartbeats()
        waited = time.monotonic() - t0
        stall.join()
        assert waited >= 0.4, f"resume_heartbeats returned after {waited:.2f} s, mid-stall"
        assert not vehicle.faults().heartbeat_stopped(vehicle.now_s())
