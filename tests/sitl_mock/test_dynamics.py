import math

import numpy as np
import pytest

from sitl_mock.dynamics import (
    KinematicLimits,
    MotionCommand,
    VehicleState,
    step,
    velocity_toward,
    wrap_pi,
)

LIMITS = KinematicLimits()


def fly(state: VehicleState, command: MotionCommand, seconds: float, dt: float = 0.01):
    history = [state]
    for _ in range(int(seconds / dt)):
        state = step(state, command, dt, LIMITS)
        history.append(state)
    return state, history


def airborne() -> VehicleState:
    return VehicleState(position_ned_m=(0, 0, -10), on_ground=False)


def test_velocity_converges_to_command():
    state, _ = fly(airborne(), MotionCommand((3.0, -1.0, 0.0)), 5.0)
    assert np.allclose(state.velocity_ned_m_s, (3.0, -1.0, 0.0), atol=0.02)


def test_acceleration_and_jerk_limits_hold():
    dt = 0.01
    _, hist = fly(airborne(), MotionCommand((10.0, 0.0, 0.0)), 4.0, dt)
    accel = np.array([s.accel_ned_m_s2 for s in hist])
    assert np.max(np.linalg.norm(accel[:, :2], axis=1)) <= LIMITS.accel_xy_m_s2 + 1e-9
    jerk = np.linalg.norm(np.diff(accel, axis=0), axis=1) / dt
    assert np.max(jerk) <= LIMITS.jerk_m_s3 + 1e-6


def test_speed_limit_caps_command():
    state, _ = fly(airborne(), MotionCommand((50.0, 0.0, 0.0)), 10.0)
    assert math.hypot(*state.velocity_ned_m_s[:2]) == pytest.approx(LIMITS.max_speed_xy_m_s, 1e-3)


def test_yaw_rate_is_limited_and_wraps():
    state, hist = fly(airborne(), MotionCommand(yawspeed_rad_s=10.0), 10.0)
    rates = [s.yawspeed_rad_s for s in hist]
    assert max(rates) <= LIMITS.yawspeed_max_rad_s + 1e-9
    assert -math.pi <= state.yaw_rad < math.pi


def test_ground_stops_descent():
    state, _ = fly(
        VehicleState(position_ned_m=(0, 0, -1), on_ground=False), MotionCommand((0, 0, 1.0)), 5.0
    )
    assert state.on_ground
    assert state.position_ned_m[2] == 0.0


def test_free_fall_hits_ground():
    state, hist = fly(airborne(), MotionCommand(free_fall=True), 3.0)
    assert state.on_ground
    assert max(s.velocity_ned_m_s[2] for s in hist) > 9.0


def test_step_does_not_mutate_inputs():
    s0 = airborne()
    before = s0.position_ned_m.copy()
    step(s0, MotionCommand((1, 0, 0)), 0.01, LIMITS)
    assert np.array_equal(s0.position_ned_m, before)
    with pytest.raises(ValueError):
        s0.position_ned_m[0] = 1.0


def test_position_controller_reaches_target_without_overshoot():
    state = airborne()
    target = np.array([20.0, 5.0, -10.0])
    dists = []
    for _ in range(3000):
        cmd = MotionCommand(velocity_toward(state.position_ned_m, target, LIMITS))
        state = step(state, cmd, 0.01, LIMITS)
        dists.append(float(np.linalg.norm(target - state.position_ned_m)))
    assert dists[-1] < 0.05
    assert max(np.diff(dists)) < 0.01  # monotone approach, no overshoot


def test_invalid_limits_name_the_field():
    with pytest.raises(ValueError, match="accel_xy_m_s2"):
        KinematicLimits(accel_xy_m_s2=0.0)


def test_wrap_pi():
    assert wrap_pi(3 * math.pi) == pytest.approx(-math.pi)
    assert wrap_pi(0.5) == pytest.approx(0.5)
