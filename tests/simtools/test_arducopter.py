"""The ArduCopter harness without ArduCopter: the tap between a fake autopilot (a TCP
server speaking pymavlink) and a client, the instance claim, and what
:func:`flight_facts` reads from the tapped messages (hand-made flights)."""

from __future__ import annotations

import socket

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from simtools.arducopter import GUIDED, MavlinkTap, Tapped, claimed_instance
from simtools.arducopter_flight import flight_facts
from tests.conftest import wait_sync

pytestmark = [pytest.mark.integration]

ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
DISARMED = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def encoder(system: int, component: int) -> mavlink.MAVLink:
    return mavlink.MAVLink(None, srcSystem=system, srcComponent=component)


def heartbeat(base_mode: int, custom_mode: int) -> mavlink.MAVLink_heartbeat_message:
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR,
        mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode,
        custom_mode,
        4,
        3,
    )


def test_the_tap_forwards_both_ways_notes_everything_and_outlives_its_client() -> None:
    vehicle = encoder(1, 1)
    gcs = encoder(245, 190)
    with socket.create_server(("127.0.0.1", 0)) as server:
        tap = MavlinkTap(server.getsockname()[1]).start()
        autopilot, _ = server.accept()
        try:
            with socket.create_connection(("127.0.0.1", tap.port)) as companion:
                wait_sync(lambda: tap.clients == 1, 5.0, "the companion's connection")
                autopilot.sendall(heartbeat(DISARMED, 0).pack(vehicle))
                companion.settimeout(5.0)
                got = companion.recv(1024)
                assert mavlink.MAVLink(None).parse_buffer(got)[0].get_type() == "HEARTBEAT"
                sp = mavlink.MAVLink_set_position_target_local_ned_message(
                    0, 1, 1, 1, 0x0DE7, 0, 0, 0, 1.0, 2.0, 0, 0, 0, 0, 0, 0
                )
                companion.sendall(sp.pack(gcs))
                autopilot.settimeout(5.0)
                up = mavlink.MAVLink(None).parse_buffer(autopilot.recv(1024))
                assert up[0].get_type() == "SET_POSITION_TARGET_LOCAL_NED" and up[0].vy == 2.0
            wait_sync(lambda: tap._client is None, 5.0, "the tap to see the companion leave")
            # The companion is gone; the autopilot's side stays open and is still noted.
            autopilot.sendall(heartbeat(ARMED, GUIDED).pack(vehicle))
            wait_sync(lambda: tap.armed() is True, 5.0, "the second heartbeat")
            assert [m.kind for m in tap.messages] == [
                "HEARTBEAT",
                "SET_POSITION_TARGET_LOCAL_NED",
                "HEARTBEAT",
            ]
            assert [m.to_vehicle for m in tap.messages] == [False, True, False]
            assert len(tap.sent("SET_POSITION_TARGET_LOCAL_NED")) == 1
            assert len(tap.received("HEARTBEAT")) == 2
        finally:
            tap.close()
            autopilot.close()


def test_two_claims_never_get_the_same_instance() -> None:
    with claimed_instance() as a, claimed_instance() as b:
        assert a != b


class FakeTap:
    """What flight_facts reads: ``messages`` in order."""

    def __init__(self, messages: list[Tapped]) -> None:
        self.messages = messages

    sent = MavlinkTap.sent
    received = MavlinkTap.received


def tapped(t: float, msg: object, to_vehicle: bool = False) -> Tapped:
    system, component = (245, 190) if to_vehicle else (1, 1)
    msg.pack(encoder(system, component))  # type: ignore[attr-defined]  # sets the source ids
    return Tapped(t, to_vehicle, msg)


def position(t: float, north: float, east: float, down: float) -> Tapped:
    return tapped(t, mavlink.MAVLink_local_position_ned_message(0, north, east, down, 0, 0, 0))


def landed_state(t: float, state: int) -> Tapped:
    return tapped(t, mavlink.MAVLink_extended_sys_state_message(0, state))


def test_flight_facts_read_arming_guided_targets_landing_and_gaps() -> None:
    interval = mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 32, 50_000, 0, 0, 0, 0, 0
    )

    def setpoint(t: float) -> Tapped:
        msg = mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, 0x0DE7, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0
        )
        return tapped(t, msg, to_vehicle=True)

    messages = [
        tapped(0.0, heartbeat(DISARMED, 0)),
        tapped(0.5, interval, to_vehicle=True),
        tapped(1.0, heartbeat(ARMED, 0)),
        landed_state(1.5, mavlink.MAV_LANDED_STATE_IN_AIR),
        tapped(2.0, heartbeat(ARMED, GUIDED)),
        setpoint(2.00),
        setpoint(2.05),
        setpoint(2.17),  # the largest gap: 120 ms
        setpoint(2.20),
        position(3.0, 8.9, 0.0, -10.0),  # 1.1 m short of the waypoint
        position(4.0, 10.0, 0.5, -10.0),  # at the waypoint (tolerance 1 m)
        position(5.0, 20.0, 15.0, -10.0),  # at the goal
        position(6.0, 20.0, 15.0, 0.0),
        landed_state(7.0, mavlink.MAV_LANDED_STATE_ON_GROUND),
        tapped(8.0, heartbeat(DISARMED, 9)),
    ]
    facts = flight_facts(FakeTap(messages))  # type: ignore[arg-type]
    assert facts.interval_requests == {32}
    assert (facts.armed_s, facts.guided_s, facts.disarmed_s) == (1.0, 2.0, 8.0)
    assert (facts.in_air_s, facts.landed_s) == (1.5, 7.0)
    assert facts.largest_setpoint_gap_s() == pytest.approx(0.12)
    assert facts.reached_s([(10.0, 0.0), (20.0, 15.0)], 1.0) == [4.0, 5.0]
    # In order: the goal first, then the waypoint (never after the goal).
    assert facts.reached_s([(20.0, 15.0), (10.0, 0.0)], 1.0) == [5.0, None]
    assert facts.reached_s([(30.0, 30.0)], 1.0) == [None]
    # A tap that saw nothing: nothing armed, an infinite gap.
    empty = flight_facts(FakeTap([]))  # type: ignore[arg-type]
    assert empty.armed_s is None and empty.largest_setpoint_gap_s() == float("inf")
