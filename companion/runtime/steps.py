"""The per-cycle steps, pure functions ``(state, inputs, config) -> result``.

The app's tasks (:mod:`companion.runtime.app`), the lockstep evaluation
(:mod:`simtools.evaluation.lockstep`) and the offline simulator
(:mod:`simtools.simulate`) all call these, so that what is evaluated is what flies:

* :func:`perception_step`: gate, segment and fuse one frame; the planning map when
  it was a keyframe (the app's perception worker; the lockstep's camera tick);
* :func:`plan_step`: the estimated pose as the planner's vehicle state, one planner
  cycle, and the rule that an inadmissible decision is flown as zero velocity;
* :func:`altitude_hold_down_m_s`: the vertical speed that holds the mission
  altitude (a capped P term on the estimated altitude);
* :func:`fly_cycle`: both of the last two at one instant (the lockstep and the
  simulator, which command once per planner cycle);
* :func:`setpoint`: what the app's setpoint task sends now: the planner's command,
  zero (stale command, camera or perception; outside transit; paused), and the
  altitude hold either way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from companion.core.camera_model import Pose
from companion.mapping.inflation import to_planning_map
from companion.mapping.pipeline import (
    PerceptionConfig,
    PerceptionResult,
    PerceptionState,
    SegmentFn,
    perceive,
)
from companion.mapping.planning_map import PlanningMap
from companion.perception.gate import GateWeights
from companion.planning.dwa_types import DwaResult, DwaState
from companion.planning.planner import PlannerConfig, PlannerInputs, PlannerOutput, PlannerState
from companion.planning.planner import step as planner_step
from companion.runtime.autopilot import BodyVelocity
from companion.runtime.config import AppConfig
from companion.runtime.timebase import PoseEstimate

# ------------------------------------------------------------------ perceive


def perception_step(
    state: PerceptionState,
    frame_bgr: npt.NDArray[np.uint8],
    pose: Pose,
    time_s: float,
    gate: GateWeights | None,
    segment: SegmentFn,
    config: PerceptionConfig,
) -> tuple[PerceptionState, PerceptionResult, PlanningMap | None]:
    """Gate, segment and fuse one frame at ``pose`` (the estimate at its capture time,
    vehicle seconds ``time_s``); the new planning map if it was a keyframe, else None."""
    new_state, result = perceive(state, frame_bgr, pose, time_s, gate, segment, config)
    if not result.keyframe:
        return new_state, result, None
    return new_state, result, to_planning_map(new_state.cmap, config.profile, config.costmap)


# ------------------------------------------------------------------ plan


@dataclass(frozen=True)
class Motion:
    """What the vehicle is commanded from one planner decision (m/s, rad/s).

    ``reason``: why nothing was admissible (the speed and yaw rate are then zero);
    None when the decision was admissible."""

    forward_m_s: float
    yawspeed_rad_s: float
    admissible: bool
    reason: str | None = None


def planner_vehicle(pose: PoseEstimate) -> DwaState:
    """The estimated pose as the planner's vehicle state: its position and heading, its
    speed along the heading (never negative: the planner does not fly backwards) and
    its yaw rate."""
    p = pose.pose_ned
    return DwaState(p.north_m, p.east_m, p.yaw_rad, max(0.0, pose.forward_m_s), pose.yawspeed_rad_s)


def motion_of(decision: DwaResult) -> Motion:
    """The decision as flown: an inadmissible one (``reason`` set) is zero velocity
    and zero yaw rate, whatever turn the planner proposed with it."""
    if decision.reason is not None:
        return Motion(0.0, 0.0, False, decision.reason)
    return Motion(decision.speed_m_s, decision.yawrate_rad_s, True, None)


def plan_step(
    state: PlannerState,
    pose: PoseEstimate,
    pmap: PlanningMap,
    target_ne_m: tuple[float, float],
    cfg: PlannerConfig,
) -> tuple[PlannerOutput, Motion]:
    """One planner cycle at ``pose`` (its ``time_s`` is the planner's clock) toward
    ``target_ne_m`` (NED metres) over ``pmap``: the planner's output and what is flown."""
    inputs = PlannerInputs(planner_vehicle(pose), pmap, target_ne_m, pose.time_s)
    out = planner_step(state, inputs, cfg)
    return out, motion_of(out.decision)


# ------------------------------------------------------------------ altitude


def altitude_hold_down_m_s(down_m: float, altitude_m: float, config: AppConfig) -> float:
    """The down speed, m/s, that holds ``altitude_m`` above home from the estimated
    ``down_m`` (NED, metres): ``config.altitude_gain_per_s`` per metre of error, capped
    at ``config.max_climb_m_s``. Below the altitude it is negative (climb)."""
    error_m = down_m + altitude_m  # positive: below the altitude
    limit = config.max_climb_m_s
    return float(np.clip(-config.altitude_gain_per_s * error_m, -limit, limit))


@dataclass(frozen=True)
class Cycle:
    """One commanding cycle: the planner's output, what is flown, and the down speed."""

    output: PlannerOutput
    motion: Motion
    down_m_s: float


def fly_cycle(
    state: PlannerState,
    pose: PoseEstimate,
    pmap: PlanningMap,
    target_ne_m: tuple[float, float],
    cfg: PlannerConfig,
    altitude_m: float,
    config: AppConfig,
) -> Cycle:
    """:func:`plan_step` and :func:`altitude_hold_down_m_s` at the same pose: what a
    simulation that commands once per planner cycle sends."""
    out, motion = plan_step(state, pose, pmap, target_ne_m, cfg)
    return Cycle(out, motion, altitude_hold_down_m_s(pose.pose_ned.down_m, altitude_m, config))


# ------------------------------------------------------------------ setpoint


@dataclass(frozen=True)
class Command:
    """One planner decision as flown. ``issued_s``: local monotonic seconds."""

    forward_m_s: float
    yawspeed_rad_s: float
    issued_s: float
    admissible: bool
    reason: str | None = None


@dataclass(frozen=True)
class SetpointInputs:
    """What the setpoint decision reads, all local monotonic seconds but ``down_m``.

    ``down_m``: the newest estimate's down position (NED metres); None before the
    first pose (no vertical speed is then commanded). ``command``: the planner's
    newest command; None before the first. ``last_frame_s``, ``last_perception_s``:
    when the camera last gave a frame and the perception worker last finished one;
    None: never. ``in_transit``: the runner is in transit and not paused (only then
    is the planner's command flown)."""

    now_s: float
    down_m: float | None
    command: Command | None
    last_frame_s: float | None
    last_perception_s: float | None
    in_transit: bool


def setpoint(
    inputs: SetpointInputs, altitude_m: float, config: AppConfig
) -> tuple[BodyVelocity, str, float | None]:
    """The setpoint to send now, its source (``planner`` or ``zero``) and the command's
    age in seconds (None without a command): what each failsafe requires."""
    fs = config.failsafe
    now_s = inputs.now_s
    down = (
        0.0 if inputs.down_m is None else altitude_hold_down_m_s(inputs.down_m, altitude_m, config)
    )
    cmd = inputs.command
    age = None if cmd is None else now_s - cmd.issued_s
    camera_age = math.inf if inputs.last_frame_s is None else now_s - inputs.last_frame_s
    perception_age = (
        math.inf if inputs.last_perception_s is None else now_s - inputs.last_perception_s
    )
    stale = (
        age is None
        or age > fs.command_ttl_s
        or camera_age > fs.camera_zero_after_s
        or perception_age > fs.camera_zero_after_s
        # Outside transit (a failsafe is being carried out) nothing but zero is sent.
        or not inputs.in_transit
    )
    if stale or cmd is None:
        return BodyVelocity(0.0, 0.0, down, 0.0), "zero", age
    return (
        BodyVelocity(cmd.forward_m_s, 0.0, down, math.degrees(cmd.yawspeed_rad_s)),
        "planner",
        age,
    )


__all__ = [
    "Command",
    "Cycle",
    "Motion",
    "SetpointInputs",
    "altitude_hold_down_m_s",
    "fly_cycle",
    "motion_of",
    "perception_step",
    "plan_step",
    "planner_vehicle",
    "setpoint",
]
