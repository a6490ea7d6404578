"""The ArduPilot flavour over a real socket answers as a real ArduCopter does.

The figures are those measured on ArduCopter SITL (ArduPilot master, default
parameters; /work/shared/notes/mavlink-facts.md): nothing but HEARTBEAT,
TIMESYNC and STATUSTEXT until a client asks, LOCAL_POSITION_NED and
HOME_POSITION only once the EKF has a position, rates that stay on the link,
and the answers to arming, takeoff and mode requests.
"""

from __future__ import annotations

import pytest

from sitl_mock import FaultPlan
from tests.sitl_mock.pilot import Pilot, flying_mock, m

pytestmark = [pytest.mark.integration]

UNASKED = {"HEARTBEAT", "TIMESYNC", "STATUSTEXT"}
EKF_READY_TEXT = "EKF3 IMU0 is using GPS"


def count(msgs: list[object], kind: str) -> int:
    return sum(1 for g in msgs if g.get_type() == kind)  # type: ignore[attr-defined]


@pytest.mark.slow
def test_streams_nothing_but_heartbeat_timesync_and_texts_until_asked() -> None:
    with flying_mock("ardupilot", ask_for_streams=False, estimator_ready_s=4.0) as (_, pilot):
        hb = pilot.first_heartbeat
        assert hb.autopilot == m.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert (hb.custom_mode, hb.base_mode, hb.system_status) == (0, 81, m.MAV_STATE_BOOT)
        got = pilot.pump(1.5)
        assert {g.get_type() for g in got} == UNASKED, {g.get_type() for g in got}
        assert pilot.received("HEARTBEAT")[-1].system_status == m.MAV_STATE_STANDBY
        assert "PreArm: AHRS: waiting for home" in pilot.seen.texts

        # One group asked on this link: its messages come at its rate, nothing else.
        pilot.conn.mav.request_data_stream_send(1, 1, m.MAV_DATA_STREAM_POSITION, 10, 1)
        pilot.pump(0.2)
        got = pilot.pump(1.0)
        assert 8 <= count(got, "GLOBAL_POSITION_INT") <= 12
        assert count(got, "ATTITUDE") == 0
        # LOCAL_POSITION_NED (same group) and home wait for the EKF's position.
        assert pilot.command(m.MAV_CMD_REQUEST_MESSAGE, 242) == m.MAV_RESULT_ACCEPTED
        assert not pilot.received("LOCAL_POSITION_NED") and not pilot.received("HOME_POSITION")
        # The stream-rate parameter is the other way to ask.
        pilot.set_param("SR0_EXTRA1", 5, int_param=True)
        pilot.pump(0.2)
        assert 4 <= count(pilot.pump(1.0), "ATTITUDE") <= 6

        pilot.wait(lambda s: EKF_READY_TEXT in s.texts, 5.0, "the EKF")
        pilot.pump(0.5)
        assert pilot.received("LOCAL_POSITION_NED")
        assert pilot.command(m.MAV_CMD_REQUEST_MESSAGE, 242) == m.MAV_RESULT_ACCEPTED
        assert pilot.received("HOME_POSITION")


def test_rates_asked_for_stay_on_the_link_for_the_next_client() -> None:
    with flying_mock("ardupilot", ask_for_streams=False) as (thread, first):
        first.conn.mav.request_data_stream_send(1, 1, m.MAV_DATA_STREAM_POSITION, 10, 1)
        interval = first.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 200_000)
        assert interval == m.MAV_RESULT_ACCEPTED
        first.pump(0.3)
        first.close()
        second = Pilot(f"tcp:127.0.0.1:{thread.vehicle.bound_ports[0]}")
        try:
            got = second.pump(1.0)
        finally:
            second.close()
        assert 8 <= count(got, "GLOBAL_POSITION_INT") <= 12
        assert 4 <= count(got, "ATTITUDE") <= 6


@pytest.mark.slow
def test_commands_are_answered_as_arducopter_answers_them() -> None:
    with flying_mock("ardupilot", estimator_ready_s=3.0) as (_, pilot):
        assert pilot.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m.MAV_RESULT_FAILED
        pilot.pump(0.1)
        assert "Arm: AHRS: waiting for home" in pilot.seen.texts
        assert pilot.command(m.MAV_CMD_DO_SET_MODE, 1, 99) == m.MAV_RESULT_FAILED
        pilot.pump(0.1)
        assert "No such mode 99" in pilot.seen.texts
        texts_before = len(pilot.seen.texts)
        takeoff = (0, 0, 0, 0, 0, 0, 5.0)
        assert pilot.command(m.MAV_CMD_NAV_TAKEOFF, *takeoff) == m.MAV_RESULT_FAILED  # disarmed
        # GUIDED while disarmed, before the EKF has a position.
        assert pilot.command(m.MAV_CMD_DO_SET_MODE, 1, 4) == m.MAV_RESULT_ACCEPTED
        pilot.wait(lambda s: s.custom_mode == 4, 2.0, "GUIDED")
        # SET_MODE (the message) changes the mode and gets no COMMAND_ACK.
        pilot.conn.mav.set_mode_send(1, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0)
        pilot.wait(lambda s: s.custom_mode == 0, 2.0, "STABILIZE")
        pilot.pump(0.3)
        assert not [a for a in pilot.received("COMMAND_ACK") if a.command == 11]

        pilot.wait(lambda s: EKF_READY_TEXT in s.texts, 4.0, "the EKF")
        assert pilot.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m.MAV_RESULT_ACCEPTED
        pilot.wait(lambda s: s.armed, 2.0, "armed")
        assert "Arming motors" in pilot.seen.texts
        assert pilot.received("HEARTBEAT")[-1].base_mode == 81 | m.MAV_MODE_FLAG_SAFETY_ARMED
        # STABILIZE has no user takeoff; the refusal carries no text either.
        assert pilot.command(m.MAV_CMD_NAV_TAKEOFF, *takeoff) == m.MAV_RESULT_FAILED
        pilot.pump(0.2)
        new_texts = pilot.seen.texts[texts_before:]
        assert not [t for t in new_texts if "akeoff" in t], new_texts
        assert pilot.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 0) == m.MAV_RESULT_ACCEPTED
        pilot.wait(lambda s: "Disarming motors" in s.texts, 2.0, "Disarming motors")


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_a_silenced_message_never_comes_even_when_asked_for(flavour: str) -> None:
    plan = FaultPlan(silenced_messages=(m.MAVLINK_MSG_ID_LOCAL_POSITION_NED,))
    with flying_mock(flavour, faults=plan, estimator_ready_s=0.5) as (_, pilot):
        pilot.pump(0.6)
        interval = (m.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50_000)
        assert pilot.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, *interval) == m.MAV_RESULT_ACCEPTED
        request = m.MAVLINK_MSG_ID_LOCAL_POSITION_NED
        assert pilot.command(m.MAV_CMD_REQUEST_MESSAGE, request) == m.MAV_RESULT_ACCEPTED
        got = pilot.pump(1.0)
        assert count(got, "GLOBAL_POSITION_INT") >= 8  # the rest of its group flows
        assert not pilot.received("LOCAL_POSITION_NED")
