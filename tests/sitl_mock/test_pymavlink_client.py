"""A plain pymavlink ground station against the mock: flight, offboard rules, protocols."""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest

from sitl_mock import FaultPlan
from sitl_mock.estimation import read_truth_log
from tests.sitl_mock.pilot import custom, flying_mock, m, take_off

pytestmark = [pytest.mark.integration]

NAN = math.nan


@pytest.mark.slow
@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_full_flight(flavour: str) -> None:
    with flying_mock(flavour) as (thread, pilot):
        take_off(pilot, flavour, 10.0)
        assert abs(-pilot.seen.down_m - 10.0) < 0.3

        def hover() -> None:
            pilot.velocity(0, 0, 0)

        hover()  # one setpoint is enough for PX4's offboard check
        offboard = (1, 6, 0) if flavour == "px4" else (1, 4, 0)
        assert pilot.command(m.MAV_CMD_DO_SET_MODE, *offboard) == m.MAV_RESULT_ACCEPTED
        pilot.wait(
            lambda s: (
                s.custom_mode == custom(flavour, "OFFBOARD" if flavour == "px4" else "GUIDED")
            ),
            3.0,
            "offboard",
            hover,
        )
        n0, e0 = pilot.seen.north_m, pilot.seen.east_m
        pilot.stream(5.0, lambda: pilot.velocity(1.0, 0, 0))
        pilot.stream(3.0, hover)
        assert abs(pilot.seen.north_m - n0 - 5.0) < 0.5
        assert abs(pilot.seen.east_m - e0) < 0.5

        pilot.stream(3.0, lambda: pilot.velocity(0, 0, 0, math.radians(30.0), body=True))
        pilot.stream(1.0, lambda: pilot.velocity(0, 0, 0, 0.0, body=True))
        assert abs((pilot.seen.yaw_deg - 90.0 + 180) % 360 - 180) < 5.0

        hold = (1, 4, 3) if flavour == "px4" else (1, 17, 0)
        assert pilot.command(m.MAV_CMD_DO_SET_MODE, *hold) == m.MAV_RESULT_ACCEPTED
        assert pilot.command(m.MAV_CMD_NAV_LAND) == m.MAV_RESULT_ACCEPTED
        pilot.wait(lambda s: not s.armed, 40.0, "disarmed after landing")
        assert abs(pilot.seen.down_m) < 0.05
        assert thread.vehicle.truth.on_ground


@pytest.mark.slow
def test_vehicle_time_keeps_pace_with_the_wall_clock_through_a_stall() -> None:
    with flying_mock("ardupilot") as (thread, pilot):
        take_off(pilot, "ardupilot", 5.0)
        assert pilot.command(m.MAV_CMD_DO_SET_MODE, 1, 4, 0) == m.MAV_RESULT_ACCEPTED

        def turn() -> None:
            pilot.velocity(0, 0, 0, math.radians(30.0), body=True)

        pilot.stream(1.0, lambda: pilot.velocity(0, 0, 0, 0.0, body=True))
        yaw0 = pilot.seen.yaw_deg
        pilot.stream(1.0, turn)
        # The mock's loop stalls for 0.8 s mid-turn (a busy or paused host; the
        # call returns when the stall is over); the vehicle keeps turning
        # meanwhile, as a real one would.
        thread.call(time.sleep, 0.8)
        pilot.stream(1.2, turn)
        pilot.stream(1.0, lambda: pilot.velocity(0, 0, 0, 0.0, body=True))
        turned = (pilot.seen.yaw_deg - yaw0) % 360.0
        assert abs(turned - 90.0) < 5.0, f"turned {turned:.1f} deg in 3 s at 30 deg/s"


def test_px4_offboard_needs_one_setpoint_newer_than_com_of_loss_t() -> None:
    offboard, hold = (1, 6, 0), (1, 4, 3)
    with flying_mock("px4") as (_, pilot):
        pilot.pump(2.5)  # estimator ready
        assert pilot.command(m.MAV_CMD_DO_SET_MODE, *offboard) == m.MAV_RESULT_TEMPORARILY_REJECTED
        assert any("no setpoints" in t for t in pilot.seen.texts)
        # MAVSDK's own order: a single setpoint, then offboard at once (PX4's
        # offboardCheck only asks that the last setpoint be recent).
        pilot.velocity(0, 0, 0)
        assert pilot.command(m.MAV_CMD_DO_SET_MODE, *offboard) == m.MAV_RESULT_ACCEPTED
        assert pilot.command(m.MAV_CMD_DO_SET_MODE, *hold) == m.MAV_RESULT_ACCEPTED
        pilot.pump(1.3)  # the last setpoint is now older than COM_OF_LOSS_T (1 s)
        assert pilot.command(m.MAV_CMD_DO_SET_MODE, *offboard) == m.MAV_RESULT_TEMPORARILY_REJECTED


@pytest.mark.slow
@pytest.mark.parametrize(
    ("action", "expected"), [(4, "AUTO.LAND"), (5, "AUTO.LOITER"), (3, "AUTO.RTL")]
)
def test_px4_setpoint_loss_triggers_configured_action(action: int, expected: str) -> None:
    with flying_mock("px4") as (_, pilot):
        take_off(pilot, "px4", 5.0)
        pilot.set_param("COM_OBL_RC_ACT", action, int_param=True)
        pilot.set_param("COM_OF_LOSS_T", 1.0)
        assert pilot.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 20_000) == m.MAV_RESULT_ACCEPTED
        pilot.stream(1.2, lambda: pilot.velocity(0, 0, 0))
        assert pilot.command(m.MAV_CMD_DO_SET_MODE, 1, 6, 0) == m.MAV_RESULT_ACCEPTED
        pilot.stream(1.0, lambda: pilot.velocity(0.5, 0, 0))
        assert pilot.seen.custom_mode == custom("px4", "OFFBOARD")
        last_setpoint = time.monotonic()
        pilot.wait(lambda s: s.custom_mode == custom("px4", expected), 3.0, expected)
        switched = [t for t, mode in pilot.seen.mode_changes if mode == custom("px4", expected)][-1]
        delay = switched - last_setpoint
        assert 0.9 <= delay <= 1.0 + 0.3, f"failsafe after {delay:.3f} s"
        assert any("offboard signal lost" in t for t in pilot.seen.texts)


@pytest.mark.slow
def test_ardupilot_guided_stops_after_guid_timeout() -> None:
    with flying_mock("ardupilot") as (_, pilot):
        take_off(pilot, "ardupilot", 5.0)
        pilot.set_param("GUID_TIMEOUT", 2.0)
        assert pilot.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 10_000) == m.MAV_RESULT_ACCEPTED
        pilot.stream(3.0, lambda: pilot.velocity(2.0, 0, 0))
        assert pilot.seen.vn_m_s > 1.95
        last_setpoint = time.monotonic()
        pilot.wait(lambda s: s.vn_m_s < 1.95, 4.0, "deceleration")
        delay = time.monotonic() - last_setpoint
        assert 1.9 <= delay <= 2.0 + 0.3, f"stopped after {delay:.3f} s"
        pilot.wait(lambda s: abs(s.vn_m_s) < 0.05, 5.0, "standstill")
        assert pilot.seen.custom_mode == custom("ardupilot", "GUIDED")


@pytest.mark.slow
def test_protocol_answers() -> None:
    with flying_mock("px4") as (_, pilot):
        assert pilot.command(31999) == m.MAV_RESULT_UNSUPPORTED
        assert pilot.command(m.MAV_CMD_REQUEST_MESSAGE, 148) == m.MAV_RESULT_ACCEPTED
        pilot.pump(0.3)
        version = pilot.received("AUTOPILOT_VERSION")
        assert version and version[0].capabilities & m.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert version[0].capabilities & m.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        homes = len(pilot.received("HOME_POSITION"))
        assert pilot.command(m.MAV_CMD_REQUEST_MESSAGE, 242) == m.MAV_RESULT_ACCEPTED
        pilot.pump(0.1)
        assert len(pilot.received("HOME_POSITION")) > homes

        pilot.conn.mav.param_request_list_send(1, 1)
        params = {g.param_id: g for g in pilot.pump(1.0) if g.get_type() == "PARAM_VALUE"}
        assert {"COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MIS_TAKEOFF_ALT", "MPC_XY_VEL_MAX"} <= set(
            params
        )
        assert len(params) == next(iter(params.values())).param_count

        pilot.conn.mav.mission_request_list_send(1, 1)
        pilot.pump(0.5)
        counts = pilot.received("MISSION_COUNT")
        assert counts and counts[0].count == 0

        # SET_MODE (message 11) is answered with a COMMAND_ACK for message id 11.
        pilot.pump(2.0)
        pilot.conn.mav.set_mode_send(
            1, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom("px4", "AUTO.LOITER")
        )
        pilot.pump(0.5)
        acks = [g for g in pilot.received("COMMAND_ACK") if g.command == 11]
        assert acks and acks[0].result == m.MAV_RESULT_ACCEPTED

        # Rates follow SET_MESSAGE_INTERVAL and REQUEST_DATA_STREAM.
        pilot.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -1)
        pilot.pump(0.2)
        assert not [g for g in pilot.pump(1.0) if g.get_type() == "ATTITUDE"]
        pilot.conn.mav.request_data_stream_send(1, 1, m.MAV_DATA_STREAM_EXTRA1, 50, 1)
        assert len([g for g in pilot.pump(1.0) if g.get_type() == "ATTITUDE"]) >= 40


def test_faults_refuse_and_ignore_commands() -> None:
    plan = FaultPlan(
        refused_commands=frozenset({m.MAV_CMD_NAV_TAKEOFF}),
        ignored_commands=frozenset({m.MAV_CMD_NAV_LAND}),
    )
    with flying_mock("px4", faults=plan) as (thread, pilot):
        assert pilot.command(m.MAV_CMD_NAV_TAKEOFF) == m.MAV_RESULT_DENIED
        with pytest.raises(AssertionError, match="no COMMAND_ACK"):
            pilot.command(m.MAV_CMD_NAV_LAND, timeout_s=1.0)
        thread.vehicle.cut_links(1.5)
        # What was already sent before the cut may still sit in the socket buffer.
        pilot.pump(0.2)
        assert not pilot.pump(0.6), "nothing should pass during a link cut"
        pilot.pump(1.0)
        assert pilot.pump(0.5), "traffic resumes after the cut"


@pytest.mark.slow
def test_packet_loss_and_latency() -> None:
    plan = FaultPlan(packet_loss=0.5, latency_s=0.2, seed=3)
    # PX4 streams unasked: nothing needs to get through before the count starts.
    with flying_mock("px4", ask_for_streams=False, faults=plan) as (_, pilot):
        pilot.pump(5.0)
        # Loss from the gaps in the vehicle's sequence numbers: about 320 messages
        # at PX4's default rates, each lost with probability 0.5.
        assert 40.0 <= pilot.conn.packet_loss() <= 60.0, pilot.conn.packet_loss()
        # Latency: PING round trips (0.2 s out, 0.2 s back; half of each way lost).
        sent: dict[int, float] = {}
        for seq in range(40):
            sent[seq] = time.time()
            pilot.conn.mav.ping_send(int(sent[seq] * 1e6), seq, 0, 0)
            pilot.pump(0.1)
        pilot.pump(0.8)
        rtts = [
            g._timestamp - sent[g.seq]
            for g in pilot.received("PING")
            if g.target_system == 255 and g.seq in sent
        ]
        assert len(rtts) >= 3, f"{len(rtts)} of 40 pings answered (about 10 expected)"
        assert min(rtts) >= 0.39 and max(rtts) <= 0.6, rtts


@pytest.mark.slow
def test_jitter_spreads_the_round_trips_over_latency_plus_jitter() -> None:
    # 100 ms each way plus up to 150 ms of jitter each way: round trips in
    # [0.2, 0.5) s, spread over that range (no loss, so every ping is answered).
    plan = FaultPlan(latency_s=0.1, jitter_s=0.15, seed=5)
    with flying_mock("px4", ask_for_streams=False, faults=plan) as (_, pilot):
        pilot.pump(1.0)
        sent: dict[int, float] = {}
        for seq in range(30):
            sent[seq] = time.time()
            pilot.conn.mav.ping_send(int(sent[seq] * 1e6), seq, 0, 0)
            pilot.pump(0.1)
        pilot.pump(0.8)
        rtts = [
            g._timestamp - sent[g.seq]
            for g in pilot.received("PING")
            if g.target_system == 255 and g.seq in sent
        ]
    assert len(rtts) >= 25, rtts
    assert min(rtts) >= 0.19 and max(rtts) <= 0.56, rtts
    # Jitter, not a fixed delay: the round trips spread over most of the 0.3 s range.
    assert max(rtts) - min(rtts) > 0.12, rtts


def test_a_packet_delay_is_latency_plus_a_share_of_the_jitter() -> None:
    plan = FaultPlan(latency_s=0.1, jitter_s=0.2)
    assert plan.delay_s(0.0) == pytest.approx(0.1)
    assert plan.delay_s(0.5) == pytest.approx(0.2)
    with pytest.raises(ValueError, match="jitter_s"):
        FaultPlan(jitter_s=-0.1)


@pytest.mark.slow
def test_truth_and_estimate_logged(tmp_path: Path) -> None:
    log_path = tmp_path / "truth.csv"
    with flying_mock("px4", truth_log=log_path) as (_, pilot):
        take_off(pilot, "px4", 3.0)
    rows = read_truth_log(log_path)
    assert len(rows) > 20
    top = min(rows, key=lambda r: float(r["true_down_m"]))
    assert float(top["true_down_m"]) < -2.8
    assert float(top["est_down_m"]) == pytest.approx(float(top["true_down_m"]))
    assert {r["mode"] for r in rows} >= {"AUTO.TAKEOFF", "AUTO.LOITER"}
