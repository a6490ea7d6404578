"""Multicopter kinematics: pure functions from (state, command, dt, limits) to state.

The model is what a position controller with a velocity loop looks like from the
outside: the commanded velocity passes a first-order lag, the acceleration that
results is capped in magnitude and in rate of change (jerk), and yaw follows a
rate command under a rate limit. Roll and pitch are not flown; they are the
tilt that the horizontal acceleration (plus drag) would need, for ATTITUDE.

Frames: NED in metres with the origin at home on the ground (z down, ground
at z = 0). Angles are radians inside this module.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

GRAVITY_M_S2 = 9.80665

DEFAULT_DRAG_PER_S = 0.15
"""Linear drag of the simulated airframe, 1/s: the one default of ``KinematicLimits.drag_per_s``.
Everything that tilts the vehicle from its motion takes the configured value, not this."""

Vec3 = npt.NDArray[np.float64]


def _vec(values: object) -> Vec3:
    arr = np.asarray(values, dtype=np.float64).reshape(3).copy()
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class KinematicLimits:
    """Envelope of the simulated airframe. Speeds m/s, accelerations m/s^2."""

    max_speed_xy_m_s: float = 12.0
    max_up_m_s: float = 3.0
    max_down_m_s: float = 1.5
    accel_xy_m_s2: float = 3.0
    accel_up_m_s2: float = 4.0
    accel_down_m_s2: float = 3.0
    jerk_m_s3: float = 8.0
    velocity_lag_s: float = 0.15
    yawspeed_max_rad_s: float = math.radians(45.0)
    yaw_lag_s: float = 0.1
    drag_per_s: float = DEFAULT_DRAG_PER_S

    def __post_init__(self) -> None:
        for name in (
            "max_speed_xy_m_s",
            "max_up_m_s",
            "max_down_m_s",
            "accel_xy_m_s2",
            "accel_up_m_s2",
            "accel_down_m_s2",
            "jerk_m_s3",
            "velocity_lag_s",
            "yawspeed_max_rad_s",
            "yaw_lag_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"KinematicLimits.{name}: must be finite and > 0, got {value}")


@dataclass(frozen=True)
class VehicleState:
    """True kinematic state. Arrays are read-only copies."""

    position_ned_m: Vec3 = field(default_factory=lambda: _vec((0.0, 0.0, 0.0)))
    velocity_ned_m_s: Vec3 = field(default_factory=lambda: _vec((0.0, 0.0, 0.0)))
    accel_ned_m_s2: Vec3 = field(default_factory=lambda: _vec((0.0, 0.0, 0.0)))
    yaw_rad: float = 0.0
    yawspeed_rad_s: float = 0.0
    on_ground: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "position_ned_m", _vec(self.position_ned_m))
        object.__setattr__(self, "velocity_ned_m_s", _vec(self.velocity_ned_m_s))
        object.__setattr__(self, "accel_ned_m_s2", _vec(self.accel_ned_m_s2))

    @property
    def altitude_m(self) -> float:
        """Height above the ground plane (home), metres, up positive."""
        return -float(self.position_ned_m[2])

    def roll_pitch_rad(self, drag_per_s: float) -> tuple[float, float]:
        """Tilt (roll, pitch), radians, that the current horizontal acceleration and drag
        need; ``drag_per_s`` (1/s) must be the airframe's ``KinematicLimits.drag_per_s``."""
        if self.on_ground:
            return 0.0, 0.0
        a = self.accel_ned_m_s2[:2] + drag_per_s * self.velocity_ned_m_s[:2]
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        forward = c * a[0] + s * a[1]
        right = -s * a[0] + c * a[1]
        pitch = -math.atan2(forward, GRAVITY_M_S2)
        roll = math.atan2(right, GRAVITY_M_S2)
        return roll, pitch


@dataclass(frozen=True)
class MotionCommand:
    """What the flight controller asks of the airframe for one step.

    ``free_fall`` means the motors are off (disarmed or terminated): the vehicle
    falls until it meets the ground.
    """

    velocity_ned_m_s: Vec3 = field(default_factory=lambda: _vec((0.0, 0.0, 0.0)))
    yawspeed_rad_s: float = 0.0
    free_fall: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "velocity_ned_m_s", _vec(self.velocity_ned_m_s))
        if not np.all(np.isfinite(self.velocity_ned_m_s)):
            raise ValueError("MotionCommand.velocity_ned_m_s: must be finite")
        if not math.isfinite(self.yawspeed_rad_s):
            raise ValueError("MotionCommand.yawspeed_rad_s: must be finite")


def wrap_pi(angle_rad: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def clip_velocity(velocity_ned_m_s: Vec3, limits: KinematicLimits) -> Vec3:
    """Velocity command limited to the horizontal speed and climb/sink limits."""
    v = np.array(velocity_ned_m_s, dtype=np.float64)
    speed_xy = math.hypot(v[0], v[1])
    if speed_xy > limits.max_speed_xy_m_s:
        v[:2] *= limits.max_speed_xy_m_s / speed_xy
    v[2] = min(max(v[2], -limits.max_up_m_s), limits.max_down_m_s)
    return _vec(v)


def _clip_norm(v: Vec3, max_norm: float) -> Vec3:
    n = float(np.linalg.norm(v))
    return v * (max_norm / n) if n > max_norm else v


def desired_acceleration(
    velocity_ned_m_s: Vec3, target_ned_m_s: Vec3, limits: KinematicLimits
) -> Vec3:
    """First-order lag toward the target velocity, capped per axis group."""
    a = (target_ned_m_s - velocity_ned_m_s) / limits.velocity_lag_s
    a_xy = _clip_norm(a[:2], limits.accel_xy_m_s2)
    a_z = min(max(a[2], -limits.accel_up_m_s2), limits.accel_down_m_s2)
    return np.array([a_xy[0], a_xy[1], a_z])


def step(
    state: VehicleState, command: MotionCommand, dt_s: float, limits: KinematicLimits
) -> VehicleState:
    """Advance the true state by ``dt_s`` seconds under ``command``."""
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt_s: must be finite and > 0, got {dt_s}")
    if command.free_fall:
        accel = np.array([0.0, 0.0, GRAVITY_M_S2])
        accel[:2] = -limits.drag_per_s * state.velocity_ned_m_s[:2]
        yawspeed = state.yawspeed_rad_s * math.exp(-dt_s / limits.yaw_lag_s)
    else:
        target = clip_velocity(command.velocity_ned_m_s, limits)
        wanted = desired_acceleration(state.velocity_ned_m_s, target, limits)
        change = _clip_norm(wanted - state.accel_ned_m_s2, limits.jerk_m_s3 * dt_s)
        accel = state.accel_ned_m_s2 + change
        rate_cmd = min(
            max(command.yawspeed_rad_s, -limits.yawspeed_max_rad_s), limits.yawspeed_max_rad_s
        )
        alpha = 1.0 - math.exp(-dt_s / limits.yaw_lag_s)
        yawspeed = state.yawspeed_rad_s + alpha * (rate_cmd - state.yawspeed_rad_s)

    velocity = state.velocity_ned_m_s + accel * dt_s
    position = state.position_ned_m + velocity * dt_s
    on_ground = False
    if position[2] >= 0.0 and velocity[2] >= 0.0:
        # Touching the ground: it stops vertical and horizontal motion (skids
        # are not simulated) and cancels the acceleration that pushed into it.
        position = np.array([position[0], position[1], 0.0])
        velocity = np.zeros(3)
        accel = np.zeros(3)
        on_ground = True
        yawspeed = 0.0 if command.free_fall else yawspeed
    yaw = wrap_pi(state.yaw_rad + yawspeed * dt_s)
    if on_ground and not command.free_fall and command.velocity_ned_m_s[2] >= 0.0:
        yawspeed = 0.0
        yaw = state.yaw_rad
    return replace(
        state,
        position_ned_m=_vec(position),
        velocity_ned_m_s=_vec(velocity),
        accel_ned_m_s2=_vec(accel),
        yaw_rad=yaw,
        yawspeed_rad_s=yawspeed,
        on_ground=on_ground,
    )


def velocity_toward(
    position_ned_m: Vec3,
    target_ned_m: Vec3,
    limits: KinematicLimits,
    gain_per_s: float = 1.0,
    cruise_m_s: float | None = None,
) -> Vec3:
    """Velocity command of a P position controller, slowing near the target.

    ``cruise_m_s`` caps the horizontal speed below the airframe limit; None
    means the airframe limit.
    """
    error = np.asarray(target_ned_m, dtype=np.float64) - position_ned_m
    v = gain_per_s * error
    # Ask no more than the speed from which the vehicle can still stop in time.
    dist_xy = math.hypot(error[0], error[1])
    cap = math.sqrt(2.0 * limits.accel_xy_m_s2 * 0.5 * dist_xy)
    if cruise_m_s is not None:
        cap = min(cap, cruise_m_s)
    v[:2] = _clip_norm(v[:2], min(cap, limits.max_speed_xy_m_s))
    return clip_velocity(v, limits)


def yawspeed_toward(yaw_rad: float, target_yaw_rad: float, gain_per_s: float = 2.0) -> float:
    """Yaw-rate command that turns the short way to ``target_yaw_rad``."""
    return gain_per_s * wrap_pi(target_yaw_rad - yaw_rad)
