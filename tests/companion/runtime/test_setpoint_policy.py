"""Application.setpoint_for (companion/runtime/steps.py ``setpoint`` over the app's
slots and ages): what goes to the autopilot, from the command's and the
camera's ages, and the altitude hold.

The application is built without a vehicle: ``setpoint_for`` reads only the pose
buffer, the command slot, the camera's last-frame time, the config and the
mission. Times are local monotonic seconds chosen so that their differences are
exact in binary (the boundaries are compared exactly).
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from dataclasses import replace

import pytest

from companion.runtime.app import Application
from companion.runtime.autopilot import BodyVelocity
from companion.runtime.config import AppConfig, FailsafeConfig
from companion.runtime.mission_runner import Phase
from companion.runtime.timebase import AttitudeSample, PositionSample
from tests.companion.runtime.helpers import command, make_app

TTL_S = 0.25  # exact in binary
CAMERA_ZERO_S = 0.5
NOW_S = 100.0
TINY_S = 2.0**-20  # about 1 microsecond, exact


@pytest.fixture
def app() -> Iterator[Application]:
    config = replace(
        AppConfig(),
        failsafe=FailsafeConfig(
            command_ttl_s=TTL_S, hold_after_s=2.0, camera_zero_after_s=CAMERA_ZERO_S
        ),
    )
    application = make_app(config)
    # In transit, with the perception worker keeping up (the camera's age is what
    # these tests vary; perception staleness has tests of its own below).
    application.runner.phase = Phase.TRANSIT
    application.last_perception_s = NOW_S + 1e6
    try:
        yield application
    finally:
        application.perception_pool.shutdown(wait=False)
        application.planner_pool.shutdown(wait=False)


def at_altitude(app: Application, altitude_m: float, t_s: float = 10.0) -> None:
    """A pose sample pair at ``altitude_m`` above home (vehicle time ``t_s``)."""
    app.poses.add_position(PositionSample(t_s, 5.0, 5.0, -altitude_m, 0.0, 0.0, 0.0))
    app.poses.add_attitude(AttitudeSample(t_s, 0.0, 0.0, 0.3, 0.0))


def fresh(app: Application, forward_m_s: float = 2.5, yaw_deg_s: float = 12.0) -> None:
    """A command and a camera frame, both just now."""
    app.commands.publish(command(forward_m_s, yaw_deg_s, NOW_S))
    app.last_frame_local_s = NOW_S


# ------------------------------------------------------------------ planner branch


def test_fresh_command_and_camera_give_the_planner_command(app: Application) -> None:
    at_altitude(app, 15.0)
    app.commands.publish(command(2.5, 12.0, NOW_S - 0.1))
    app.last_frame_local_s = NOW_S - 0.1
    setpoint, source, age = app.setpoint_for(NOW_S)
    assert source == "planner"
    assert age == pytest.approx(0.1)
    assert setpoint.forward_m_s == 2.5
    assert setpoint.right_m_s == 0.0
    assert setpoint.down_m_s == pytest.approx(0.0)
    assert setpoint.yawspeed_deg_s == pytest.approx(12.0)  # radians in, degrees out


def test_negative_yaw_rate_keeps_its_sign(app: Application) -> None:
    at_altitude(app, 15.0)
    fresh(app, forward_m_s=1.0, yaw_deg_s=-30.0)
    setpoint, source, _ = app.setpoint_for(NOW_S)
    assert source == "planner"
    assert setpoint.yawspeed_deg_s == pytest.approx(-30.0)


def test_the_newest_command_is_used(app: Application) -> None:
    at_altitude(app, 15.0)
    app.last_frame_local_s = NOW_S
    app.commands.publish(command(1.0, 5.0, NOW_S - 1.0))  # stale
    app.commands.publish(command(2.0, -7.0, NOW_S - 0.05))  # fresh, newest
    setpoint, source, age = app.setpoint_for(NOW_S)
    assert (source, setpoint.forward_m_s) == ("planner", 2.0)
    assert setpoint.yawspeed_deg_s == pytest.approx(-7.0)
    assert age == pytest.approx(0.05)


def test_an_older_command_published_last_still_wins_and_is_judged_by_its_age(
    app: Application,
) -> None:
    at_altitude(app, 15.0)
    app.last_frame_local_s = NOW_S
    app.commands.publish(command(2.0, 0.0, NOW_S))
    app.commands.publish(command(1.0, 0.0, NOW_S - 1.0))  # newest in the slot, but stale
    setpoint, source, age = app.setpoint_for(NOW_S)
    assert source == "zero"
    assert setpoint.forward_m_s == 0.0
    assert age == 1.0


# ------------------------------------------------------------------ command TTL


def test_no_command_yet_is_zero(app: Application) -> None:
    # 1 m low: zero horizontally, and still the hold's climb of 0.8 /s x 1 m (exact).
    at_altitude(app, 14.0)
    app.last_frame_local_s = NOW_S
    setpoint, source, age = app.setpoint_for(NOW_S)
    assert source == "zero"
    assert age is None
    assert setpoint == BodyVelocity(0.0, 0.0, -0.8, 0.0)


def test_command_exactly_at_the_ttl_is_still_used(app: Application) -> None:
    at_altitude(app, 15.0)
    app.commands.publish(command(2.0, 10.0, NOW_S))
    app.last_frame_local_s = NOW_S + TTL_S
    setpoint, source, age = app.setpoint_for(NOW_S + TTL_S)
    assert age == TTL_S  # exact
    assert source == "planner"
    assert setpoint.forward_m_s == 2.0


def test_command_just_over_the_ttl_is_zero(app: Application) -> None:
    at_altitude(app, 15.0)
    app.commands.publish(command(2.0, 10.0, NOW_S))
    now = NOW_S + TTL_S + TINY_S
    app.last_frame_local_s = now
    setpoint, source, age = app.setpoint_for(now)
    assert age is not None and age > TTL_S
    assert age == pytest.approx(TTL_S + TINY_S, abs=1e-12)
    assert source == "zero"
    assert setpoint.forward_m_s == 0.0
    assert setpoint.right_m_s == 0.0
    assert setpoint.yawspeed_deg_s == 0.0


def test_default_ttl_boundary() -> None:
    """With the shipped 0.3 s: exactly 0.3 s old is used, a microsecond more is not."""
    application = make_app(AppConfig())
    application.runner.phase = Phase.TRANSIT
    application.last_perception_s = 1e6
    try:
        at_altitude(application, 15.0)
        application.commands.publish(command(1.5, 0.0, 0.0))
        application.last_frame_local_s = 0.3
        assert application.setpoint_for(0.3)[1] == "planner"
        application.last_frame_local_s = 0.300001
        assert application.setpoint_for(0.300001)[1] == "zero"
    finally:
        application.perception_pool.shutdown(wait=False)
        application.planner_pool.shutdown(wait=False)


# ------------------------------------------------------------------ camera age


def test_no_camera_frame_ever_is_zero(app: Application) -> None:
    at_altitude(app, 15.0)
    app.commands.publish(command(2.0, 10.0, NOW_S))
    assert app.last_frame_local_s is None
    setpoint, source, age = app.setpoint_for(NOW_S)
    assert source == "zero"
    assert age == 0.0  # the command is fresh: the camera alone stops it
    assert (setpoint.forward_m_s, setpoint.yawspeed_deg_s) == (0.0, 0.0)


def test_camera_exactly_at_zero_after_is_still_flown(app: Application) -> None:
    at_altitude(app, 15.0)
    now = NOW_S + CAMERA_ZERO_S
    app.commands.publish(command(2.0, 10.0, now))
    app.last_frame_local_s = NOW_S
    setpoint, source, _ = app.setpoint_for(now)
    assert source == "planner"
    assert setpoint.forward_m_s == 2.0


def test_camera_just_over_zero_after_is_zero(app: Application) -> None:
    at_altitude(app, 15.0)
    now = NOW_S + CAMERA_ZERO_S + TINY_S
    app.commands.publish(command(2.0, 10.0, now))
    app.last_frame_local_s = NOW_S
    setpoint, source, age = app.setpoint_for(now)
    assert source == "zero"
    assert age == 0.0
    assert (setpoint.forward_m_s, setpoint.yawspeed_deg_s) == (0.0, 0.0)


# ------------------------------------------------------------------ altitude hold


@pytest.mark.parametrize(
    ("altitude_m", "down_m_s"),
    [
        (15.0, 0.0),  # at the mission altitude
        (14.0, -0.8),  # 1 m low: climb at gain x error
        (14.5, -0.4),
        (10.0, -1.5),  # 5 m low: climb, capped at max_climb_m_s
        (0.0, -1.5),
        (16.0, 0.8),  # 1 m high: descend
        (30.0, 1.5),  # far too high: descend, capped
    ],
)
def test_altitude_hold(app: Application, altitude_m: float, down_m_s: float) -> None:
    at_altitude(app, altitude_m)
    fresh(app)
    setpoint, source, _ = app.setpoint_for(NOW_S)
    assert source == "planner"
    assert setpoint.down_m_s == pytest.approx(down_m_s)


def test_altitude_hold_goes_on_while_commands_are_stale(app: Application) -> None:
    at_altitude(app, 10.0)
    app.last_frame_local_s = NOW_S
    setpoint, source, _ = app.setpoint_for(NOW_S)  # no command at all
    assert source == "zero"
    assert setpoint.down_m_s == pytest.approx(-1.5)
    app.commands.publish(command(2.0, 0.0, NOW_S - 10.0))
    setpoint, source, _ = app.setpoint_for(NOW_S)  # stale command
    assert source == "zero"
    assert setpoint.down_m_s == pytest.approx(-1.5)


def test_no_pose_yet_means_no_vertical_speed(app: Application) -> None:
    fresh(app)
    setpoint, source, _ = app.setpoint_for(NOW_S)
    assert source == "planner"
    assert setpoint.down_m_s == 0.0


def test_climb_cap_and_gain_come_from_the_config() -> None:
    config = replace(AppConfig(), max_climb_m_s=0.5, altitude_gain_per_s=0.2)
    application = make_app(config)
    try:
        at_altitude(application, 12.0)  # 3 m low: 0.2 x 3 = 0.6, capped at 0.5
        fresh(application)
        assert application.setpoint_for(NOW_S)[0].down_m_s == pytest.approx(-0.5)
        at_altitude(application, 14.0, t_s=11.0)  # 1 m low: 0.2 m/s
        assert application.setpoint_for(NOW_S)[0].down_m_s == pytest.approx(-0.2)
    finally:
        application.perception_pool.shutdown(wait=False)
        application.planner_pool.shutdown(wait=False)


def test_setpoint_for_does_not_consume_the_command(app: Application) -> None:
    """Asking twice at the same instant gives the same answer (nothing is used up)."""
    at_altitude(app, 15.0)
    fresh(app)
    first = app.setpoint_for(NOW_S)
    second = app.setpoint_for(NOW_S)
    assert first == second
    assert first[1] == "planner"


# ------------------------------------------------------------------ pose at capture time
# (found while benchmarking: the perception task fuses each frame at this pose)


async def test_pose_at_waits_for_the_attitude_that_brackets_the_capture(
    app: Application,
) -> None:
    """LOCAL_POSITION_NED and ATTITUDE arrive separately. When the position after a
    frame's capture time is in but the attitude after it is not yet, the pose is
    about to be known: ``_pose_at`` must keep waiting, not give the frame up."""
    app.poses.add_position(PositionSample(10.00, 0.0, 0.0, -15.0, 0.0, 0.0, 0.0))
    app.poses.add_attitude(AttitudeSample(10.00, 0.0, 0.0, 0.0, 0.0))
    app.poses.add_position(PositionSample(10.10, 1.0, 0.0, -15.0, 0.0, 0.0, 0.0))
    # the attitude at 10.10 s is still on its way
    waiter = asyncio.ensure_future(app._pose_at(10.05, wait_s=0.5))
    await asyncio.sleep(0.03)
    app.poses.add_attitude(AttitudeSample(10.10, 0.0, 0.0, 0.2, 0.0))
    pose = await asyncio.wait_for(waiter, 1.0)
    assert pose is not None
    assert pose.pose_ned.north_m == pytest.approx(0.5)
    assert pose.pose_ned.yaw_rad == pytest.approx(0.1)


async def test_pose_at_gives_up_on_a_time_older_than_the_history(app: Application) -> None:
    for k in range(3):
        t = 10.0 + 0.1 * k
        app.poses.add_position(PositionSample(t, 0.0, 0.0, -15.0, 0.0, 0.0, 0.0))
        app.poses.add_attitude(AttitudeSample(t, 0.0, 0.0, 0.0, 0.0))
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    assert await app._pose_at(9.0, wait_s=0.5) is None
    assert loop.time() - t0 < 0.2  # at once: it can never be found


async def test_pose_at_times_out_when_telemetry_stops(app: Application) -> None:
    app.poses.add_position(PositionSample(10.0, 0.0, 0.0, -15.0, 0.0, 0.0, 0.0))
    app.poses.add_attitude(AttitudeSample(10.0, 0.0, 0.0, 0.0, 0.0))
    assert await app._pose_at(10.5, wait_s=0.05) is None


def test_outside_transit_only_zero_is_sent(app: Application) -> None:
    fresh(app)
    at_altitude(app, 15.0)
    app.runner.phase = Phase.FAILSAFE
    setpoint, source, _ = app.setpoint_for(NOW_S + 0.01)
    assert source == "zero" and setpoint.forward_m_s == 0.0 and setpoint.yawspeed_deg_s == 0.0


def test_a_stuck_perception_worker_means_zero(app: Application) -> None:
    fresh(app)
    at_altitude(app, 15.0)
    app.last_perception_s = NOW_S - CAMERA_ZERO_S  # exactly at the limit: still flown
    assert app.setpoint_for(NOW_S)[1] == "planner"
    app.last_perception_s = NOW_S - CAMERA_ZERO_S - TINY_S
    assert app.setpoint_for(NOW_S)[1] == "zero"
