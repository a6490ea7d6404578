"""The per-cycle steps the app, the lockstep evaluation and the simulator share
(companion/runtime/steps.py): the pose as the planner's state, the inadmissible ->
zero rule, the altitude hold, and the app's setpoint path correcting an altitude
error (the lockstep's and the simulator's: tests/simtools)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from companion.core.camera_model import Pose
from companion.planning.dwa_types import DwaResult
from companion.runtime.config import AppConfig
from companion.runtime.mission_runner import Phase
from companion.runtime.steps import altitude_hold_down_m_s, motion_of, planner_vehicle
from companion.runtime.timebase import AttitudeSample, PoseEstimate, PositionSample
from tests.companion.runtime.helpers import command, make_app


def decision(speed_m_s: float, yawrate_rad_s: float, reason: str | None) -> DwaResult:
    return DwaResult(speed_m_s, yawrate_rad_s, 0, np.zeros((1, 2)), (), 1, 1, reason)


def test_an_inadmissible_decision_is_flown_as_zero_whatever_turn_it_proposes() -> None:
    flown = motion_of(decision(2.0, 0.4, "no admissible trajectory out of 1: obstacle"))
    assert (flown.forward_m_s, flown.yawspeed_rad_s, flown.admissible) == (0.0, 0.0, False)
    assert flown.reason == "no admissible trajectory out of 1: obstacle"
    kept = motion_of(decision(2.0, -0.4, None))
    assert (kept.forward_m_s, kept.yawspeed_rad_s, kept.admissible) == (2.0, -0.4, True)


def test_the_planner_state_is_the_pose_with_its_speed_along_the_heading() -> None:
    # Heading 90 deg (east): 3 m/s east, 1 m/s north is 3 m/s forward.
    pose = PoseEstimate(7.0, Pose(4.0, 5.0, -20.0, 0.0, 0.0, math.pi / 2), 1.0, 3.0, 0.0, 0.2)
    v = planner_vehicle(pose)
    assert (v.north_m, v.east_m, v.yaw_rad, v.yawrate_rad_s) == (4.0, 5.0, math.pi / 2, 0.2)
    assert v.speed_m_s == pytest.approx(3.0)
    # Flying backwards (west while facing east) is never a negative speed.
    backwards = PoseEstimate(7.0, Pose(4.0, 5.0, -20.0, 0.0, 0.0, math.pi / 2), 0.0, -2.0, 0.0, 0)
    assert planner_vehicle(backwards).speed_m_s == 0.0


@pytest.mark.parametrize(
    ("down_m", "down_m_s"),
    [
        (-20.0, 0.0),
        (-19.5, -0.4),  # 0.5 m low: climb at 0.8 /s x 0.5 m
        (-21.0, 0.8),  # 1 m high: descend
        (-10.0, -1.5),  # 10 m low: the 1.5 m/s cap
        (-40.0, 1.5),
    ],
)
def test_the_altitude_hold_climbs_when_low_and_descends_when_high(
    down_m: float, down_m_s: float
) -> None:
    assert altitude_hold_down_m_s(down_m, 20.0, AppConfig()) == pytest.approx(down_m_s)


def test_the_app_setpoint_path_corrects_an_altitude_error() -> None:
    """The app's setpoint decision (Application.setpoint_for, 20 Hz) closing the loop on
    a vehicle whose altitude follows the commanded down speed exactly: 0.5 m low at
    first, the error is multiplied by (1 - 0.8 x 0.05) = 0.96 each 0.05 s tick, so
    after 5 s (100 ticks) it is 0.5 x 0.96^100 = 0.0084 m, approached from below."""
    app = make_app(AppConfig())  # mission altitude 15 m, gain 0.8 /s, cap 1.5 m/s
    try:
        app.runner.phase = Phase.TRANSIT
        dt_s, altitude_m = 0.05, 14.5
        history = [altitude_m]
        for k in range(100):
            now_s = k * dt_s
            app.last_frame_local_s = app.last_perception_s = now_s
            app.commands.publish(command(1.0, 0.0, now_s))  # fresh: the planner's branch
            app.poses.add_position(PositionSample(now_s, 0.0, 0.0, -altitude_m, 0.0, 0.0, 0.0))
            app.poses.add_attitude(AttitudeSample(now_s, 0.0, 0.0, 0.0, 0.0))
            setpoint, source, _ = app.setpoint_for(now_s)
            assert source == "planner"
            altitude_m -= setpoint.down_m_s * dt_s
            history.append(altitude_m)
        assert 15.0 - altitude_m == pytest.approx(0.5 * 0.96**100, rel=1e-6)
        assert all(b > a for a, b in itertools.pairwise(history))  # climbing
        assert max(history) < 15.0  # never above it
    finally:
        app.close()
