"""The flight stack alone: driven with plain states and requests, no sockets, no event loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_mock.autopilot import (
    ARDUPILOT_BRAKE_TO_LOITER_S,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_FAILED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    Autopilot,
    AutopilotConfig,
    Setpoint,
)
from sitl_mock.dynamics import VehicleState, _vec, step
from sitl_mock.modes import Behaviour, Flavour, mode_by_name
from sitl_mock.params import ParamStore

DT = 0.01


class Flight:
    """An autopilot flying the mock's dynamics in a plain loop."""

    def __init__(self, flavour: str, ready_s: float = 0.0, **params: float) -> None:
        self.flavour = Flavour(flavour)
        self.ap = Autopilot(
            AutopilotConfig(flavour=self.flavour, estimator_ready_s=ready_s),
            ParamStore(self.flavour, params),
        )
        self.truth = VehicleState()
        self.texts: list[str] = []

    def run(self, seconds: float, each: object = None) -> None:
        for _ in range(round(seconds / DT)):
            if callable(each):
                each()
            command = self.ap.tick(self.truth, DT)
            self.truth = step(self.truth, command, DT, self.ap.limits())
        self.drain()

    def drain(self) -> list[str]:
        new = [t.text for t in self.ap.take_texts()]
        self.texts.extend(new)
        return new

    def mode(self, name: str) -> int:
        result = self.ap.request_mode(mode_by_name(self.flavour, name), number=None)
        self.drain()
        return result

    def velocity(self, vn: float, ve: float = 0.0, vd: float = 0.0) -> None:
        self.ap.setpoint(Setpoint(self.ap.time_s, None, _vec((vn, ve, vd)), None, None))

    def airborne_at(self, altitude_m: float) -> None:
        """Armed and climbed to ``altitude_m`` by the flavour's own takeoff."""
        self.run(0.05)
        if self.flavour is Flavour.ARDUPILOT:
            assert self.mode("GUIDED") == MAV_RESULT_ACCEPTED
            assert self.ap.arm_disarm(True) == MAV_RESULT_ACCEPTED
            assert self.ap.takeoff(altitude_m) == MAV_RESULT_ACCEPTED
        else:
            assert self.ap.arm_disarm(True) == MAV_RESULT_ACCEPTED
            assert self.ap.takeoff(488.0 + altitude_m) == MAV_RESULT_ACCEPTED
        self.run(3.0 + altitude_m)
        assert self.truth.altitude_m == pytest.approx(altitude_m, abs=0.2)
        self.drain()


# ------------------------------------------------------------------ ArduCopter
def test_ardupilot_boots_in_stabilize_and_refuses_to_arm_until_its_ekf_is_ready() -> None:
    f = Flight("ardupilot", ready_s=3.0)
    assert f.ap.mode.name == "STABILIZE" and f.ap.mode.custom_mode == 0
    f.run(1.5)
    assert "PreArm: AHRS: waiting for home" in f.texts
    assert f.ap.arm_disarm(True) == MAV_RESULT_FAILED
    assert f.drain() == ["Arm: AHRS: waiting for home"]
    assert not f.ap.armed
    f.run(1.6)
    assert f.ap.estimate_ready
    assert f.ap.arm_disarm(True) == MAV_RESULT_ACCEPTED
    assert f.drain() == ["Arming motors"]
    assert f.ap.arm_disarm(False) == MAV_RESULT_ACCEPTED
    assert f.drain() == ["Disarming motors"]


def test_ardupilot_default_readiness_is_a_real_ekfs() -> None:
    assert AutopilotConfig(flavour=Flavour.ARDUPILOT).ready_s == pytest.approx(35.0)
    assert AutopilotConfig(flavour=Flavour.PX4).ready_s == pytest.approx(2.0)
    assert AutopilotConfig(flavour=Flavour.ARDUPILOT, estimator_ready_s=1.0).ready_s == 1.0


def test_ardupilot_accepts_guided_while_disarmed_and_before_its_ekf() -> None:
    f = Flight("ardupilot", ready_s=60.0)
    f.run(0.1)
    assert f.mode("GUIDED") == MAV_RESULT_ACCEPTED
    assert f.ap.mode.name == "GUIDED"
    assert f.texts == []


def test_ardupilot_takeoff_fails_without_a_text_when_disarmed_or_outside_guided() -> None:
    f = Flight("ardupilot")
    f.run(0.1)
    f.drain()
    assert f.mode("GUIDED") == MAV_RESULT_ACCEPTED
    assert f.ap.takeoff(5.0) == MAV_RESULT_FAILED  # disarmed
    assert f.mode("STABILIZE") == MAV_RESULT_ACCEPTED
    assert f.ap.arm_disarm(True) == MAV_RESULT_ACCEPTED
    f.drain()
    assert f.ap.takeoff(5.0) == MAV_RESULT_FAILED  # STABILIZE has no user takeoff
    assert f.drain() == []
    assert f.mode("GUIDED") == MAV_RESULT_ACCEPTED
    assert f.ap.takeoff(5.0) == MAV_RESULT_ACCEPTED
    f.run(1.0)
    assert f.mode("GUIDED") == MAV_RESULT_ACCEPTED  # the mode it is in: the climb goes on
    f.run(7.0)
    assert f.truth.altitude_m == pytest.approx(5.0, abs=0.2)
    assert f.ap.takeoff(8.0) == MAV_RESULT_FAILED  # already flying


def test_ardupilot_unknown_mode_fails_and_names_the_number() -> None:
    f = Flight("ardupilot")
    assert f.ap.request_mode(None, number=99) == MAV_RESULT_FAILED
    assert f.drain() == ["No such mode 99"]
    assert f.ap.mode.name == "STABILIZE"


def test_ardupilot_refuses_to_disarm_in_the_air_and_to_arm_in_land() -> None:
    f = Flight("ardupilot")
    f.airborne_at(3.0)
    assert f.ap.arm_disarm(False) == MAV_RESULT_FAILED
    assert f.ap.armed and f.drain() == []
    assert f.mode("LAND") == MAV_RESULT_ACCEPTED
    f.run(9.0)
    assert f.truth.on_ground and not f.ap.armed
    assert "Disarming motors" in f.texts
    assert f.ap.arm_disarm(True) == MAV_RESULT_FAILED
    assert f.drain() == ["Arm: Mode not armable"]


def test_ardupilot_brake_hands_over_to_loiter() -> None:
    """MAVSDK's offboard.stop() sends BRAKE (17); the real ArduCopter ends in LOITER."""
    f = Flight("ardupilot")
    f.airborne_at(3.0)
    f.run(1.0, lambda: f.velocity(2.0))
    assert f.mode("BRAKE") == MAV_RESULT_ACCEPTED
    f.run(ARDUPILOT_BRAKE_TO_LOITER_S - 0.1)
    assert f.ap.mode.name == "BRAKE"
    f.run(0.2)
    assert f.ap.mode.name == "LOITER"
    held = f.truth.position_ned_m.copy()
    f.run(2.0)
    assert float(np.linalg.norm(f.truth.position_ned_m - held)) < 0.1


def test_ardupilot_guided_stops_guid_timeout_after_the_last_velocity_setpoint() -> None:
    f = Flight("ardupilot", GUID_TIMEOUT=1.5)
    f.airborne_at(3.0)
    f.run(3.0, lambda: f.velocity(2.0))
    assert float(f.truth.velocity_ned_m_s[0]) == pytest.approx(2.0, abs=0.05)
    f.run(1.4)
    assert float(f.truth.velocity_ned_m_s[0]) == pytest.approx(2.0, abs=0.05)
    f.run(4.0)
    assert abs(float(f.truth.velocity_ned_m_s[0])) < 0.05
    assert f.ap.mode.name == "GUIDED"


def test_ardupilot_ignores_setpoints_outside_guided() -> None:
    f = Flight("ardupilot")
    f.airborne_at(3.0)
    assert f.mode("LOITER") == MAV_RESULT_ACCEPTED
    f.run(2.0, lambda: f.velocity(2.0))
    assert abs(float(f.truth.velocity_ned_m_s[0])) < 0.05


# ------------------------------------------------------------------------ PX4
def test_px4_offboard_accepted_after_a_single_setpoint() -> None:
    """MAVSDK's own example: one setpoint, then offboard.start() at once."""
    f = Flight("px4")
    f.airborne_at(3.0)
    assert f.mode("OFFBOARD") == MAV_RESULT_TEMPORARILY_REJECTED  # no setpoint at all
    assert "Switching to Offboard denied: no setpoints" in f.texts
    f.velocity(1.0)
    assert f.mode("OFFBOARD") == MAV_RESULT_ACCEPTED
    f.run(3.0, lambda: f.velocity(1.0))
    assert float(f.truth.velocity_ned_m_s[0]) == pytest.approx(1.0, abs=0.05)


def test_px4_offboard_refused_when_the_last_setpoint_is_older_than_com_of_loss_t() -> None:
    f = Flight("px4", COM_OF_LOSS_T=0.5)
    f.airborne_at(3.0)
    f.velocity(0.0)
    f.run(0.6)
    assert f.mode("OFFBOARD") == MAV_RESULT_TEMPORARILY_REJECTED
    f.velocity(0.0)
    f.run(0.4)
    assert f.mode("OFFBOARD") == MAV_RESULT_ACCEPTED


@pytest.mark.parametrize(
    ("action", "expected"),
    [(0, "POSCTL"), (3, "AUTO.RTL"), (4, "AUTO.LAND"), (5, "AUTO.LOITER")],
)
def test_px4_offboard_loss_applies_com_obl_rc_act_after_com_of_loss_t(
    action: int, expected: str
) -> None:
    f = Flight("px4", COM_OF_LOSS_T=0.8, COM_OBL_RC_ACT=action)
    f.airborne_at(3.0)
    f.velocity(0.5)
    assert f.mode("OFFBOARD") == MAV_RESULT_ACCEPTED
    f.run(1.0, lambda: f.velocity(0.5))
    last = f.ap.time_s
    switched: list[float] = []

    def watch() -> None:
        if f.ap.mode.behaviour is not Behaviour.OFFBOARD and not switched:
            switched.append(f.ap.time_s)

    f.run(1.5, watch)
    assert f.ap.mode.name == expected
    assert switched[0] - last == pytest.approx(0.8, abs=2 * DT)
    assert "Failsafe: offboard signal lost" in f.texts


def test_px4_offboard_loss_with_disarm_action_cuts_the_motors() -> None:
    f = Flight("px4", COM_OBL_RC_ACT=7)
    f.airborne_at(3.0)
    f.velocity(0.0)
    assert f.mode("OFFBOARD") == MAV_RESULT_ACCEPTED
    f.run(1.5)
    assert not f.ap.armed
    assert "Failsafe: motors off" in f.texts
    f.run(2.0)
    assert f.truth.on_ground and "Vehicle hit the ground" in f.texts


def test_px4_refuses_to_arm_before_the_estimate_and_to_disarm_in_the_air() -> None:
    f = Flight("px4", ready_s=1.0)
    f.run(0.5)
    assert f.ap.arm_disarm(True) == MAV_RESULT_TEMPORARILY_REJECTED
    assert f.drain() == ["Arming denied: position estimate not ready"]
    f.run(0.6)
    f.airborne_at(2.0)
    assert f.ap.arm_disarm(False) == MAV_RESULT_DENIED
    assert f.ap.arm_disarm(False, force=True) == MAV_RESULT_ACCEPTED


def test_px4_takeoff_hold_land_and_auto_disarm() -> None:
    f = Flight("px4", COM_DISARM_LAND=2.0)
    f.airborne_at(4.0)
    assert f.ap.mode.name == "AUTO.LOITER"  # AUTO.TAKEOFF hands over to hold
    assert f.ap.land() == MAV_RESULT_ACCEPTED
    touchdown: list[float] = []
    disarmed: list[float] = []

    def watch() -> None:
        if f.truth.on_ground and not touchdown:
            touchdown.append(f.ap.time_s)
        if not f.ap.armed and not disarmed:
            disarmed.append(f.ap.time_s)

    f.run(12.0, watch)
    # 4 m at MPC_LAND_SPEED 0.7 m/s, then COM_DISARM_LAND on the ground.
    assert touchdown[0] == pytest.approx(4.0 / 0.7 + f.ap.time_s - 12.0, abs=1.5)
    assert disarmed[0] - touchdown[0] == pytest.approx(2.0, abs=3 * DT)
    assert f.ap.mode.name == "AUTO.LOITER"
    assert f.ap.battery_consumed_mah > 0


def test_velocity_only_setpoints_hold_the_heading_yaw_commands_release_it() -> None:
    ap = Autopilot(AutopilotConfig(estimator_ready_s=0.0), ParamStore(Flavour.PX4))
    ap.tick(VehicleState(), DT)
    assert ap.arm_disarm(True) == MAV_RESULT_ACCEPTED
    flying = VehicleState(position_ned_m=(0, 0, -10), yaw_rad=1.0, on_ground=False)
    velocity_only = Setpoint(ap.time_s, None, _vec((1.0, 0.0, 0.0)), None, None)
    ap.setpoint(velocity_only)
    assert ap.request_mode(mode_by_name(Flavour.PX4, "OFFBOARD")) == MAV_RESULT_ACCEPTED
    assert ap.tick(flying, DT).yawspeed_rad_s == pytest.approx(0.0)
    pushed = VehicleState(position_ned_m=(0, 0, -10), yaw_rad=1.2, on_ground=False)
    assert ap.tick(pushed, DT).yawspeed_rad_s < -0.1, "turns back to the held heading"
    ap.setpoint(Setpoint(ap.time_s, None, None, None, 0.0))  # yaw rate commanded
    ap.tick(pushed, DT)
    ap.setpoint(velocity_only)
    assert ap.tick(pushed, DT).yawspeed_rad_s == pytest.approx(0.0), "holds the heading it has"


# ---------------------------------------------------------------- validation
def test_config_and_tick_validate_their_inputs() -> None:
    with pytest.raises(ValueError, match="estimator_ready_s"):
        AutopilotConfig(estimator_ready_s=-1.0)
    with pytest.raises(ValueError, match="battery_cells"):
        AutopilotConfig(battery_cells=0)
    ap = Autopilot(AutopilotConfig(), ParamStore(Flavour.PX4))
    with pytest.raises(ValueError, match="dt_s"):
        ap.tick(VehicleState(), 0.0)
    with pytest.raises(ValueError, match="seconds"):
        ap.pause(math.nan)
