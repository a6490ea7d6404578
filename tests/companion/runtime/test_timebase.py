"""PoseBuffer (interpolation, span, reboot, latest) and ClockOffset (one-way TIMESYNC).

Times are vehicle seconds, positions metres, angles radians unless named ``_deg``.
"""

from __future__ import annotations

import math
import random

import pytest

from companion.runtime.timebase import (
    AttitudeSample,
    ClockOffset,
    PoseBuffer,
    PositionSample,
)


def pos(t_s: float, north_m: float = 0.0, east_m: float = 0.0, down_m: float = -10.0,
        vn_m_s: float = 0.0) -> PositionSample:  # fmt: skip
    """A position sample at ``t_s`` vehicle seconds."""
    return PositionSample(t_s, north_m, east_m, down_m, vn_m_s, 0.0, 0.0)


def att(t_s: float, yaw_deg: float = 0.0, roll_deg: float = 0.0) -> AttitudeSample:
    """An attitude sample at ``t_s`` vehicle seconds, angles given in degrees."""
    return AttitudeSample(t_s, math.radians(roll_deg), 0.0, math.radians(yaw_deg), 0.0)


def angle_diff_deg(a_rad: float, b_deg: float) -> float:
    """|a - b| wrapped to [0, 180] degrees."""
    d = math.degrees(a_rad) - b_deg
    return abs((d + 180.0) % 360.0 - 180.0)


# ------------------------------------------------------------------ PoseBuffer.at


def test_position_and_velocity_interpolate_linearly() -> None:
    buf = PoseBuffer()
    buf.add_position(PositionSample(10.0, 0.0, 4.0, -10.0, 1.0, 2.0, 0.0))
    buf.add_position(PositionSample(11.0, 2.0, 0.0, -20.0, 3.0, 0.0, -1.0))
    buf.add_attitude(att(10.0))
    buf.add_attitude(att(11.0))
    for w in (0.0, 0.25, 0.5, 0.9, 1.0):
        est = buf.at(10.0 + w)
        assert est is not None
        assert est.time_s == pytest.approx(10.0 + w)
        assert est.pose_ned.north_m == pytest.approx(2.0 * w)
        assert est.pose_ned.east_m == pytest.approx(4.0 - 4.0 * w)
        assert est.pose_ned.down_m == pytest.approx(-10.0 - 10.0 * w)
        assert est.vn_m_s == pytest.approx(1.0 + 2.0 * w)
        assert est.ve_m_s == pytest.approx(2.0 - 2.0 * w)
        assert est.vd_m_s == pytest.approx(-w)


def test_interpolation_picks_the_bracketing_pair() -> None:
    buf = PoseBuffer()
    for k in range(5):  # north = 10 k at t = k, but with a kink at t = 2
        buf.add_position(pos(float(k), north_m=10.0 * k if k <= 2 else 20.0 + 1.0 * (k - 2)))
        buf.add_attitude(att(float(k)))
    assert buf.at(1.5).pose_ned.north_m == pytest.approx(15.0)  # type: ignore[union-attr]
    assert buf.at(2.5).pose_ned.north_m == pytest.approx(20.5)  # type: ignore[union-attr]
    assert buf.at(3.0).pose_ned.north_m == pytest.approx(21.0)  # type: ignore[union-attr]


@pytest.mark.parametrize(
    ("yaw0_deg", "yaw1_deg", "w", "expected_deg"),
    [
        (179.0, -179.0, 0.5, 180.0),  # across the wrap: +-180, not 0
        (-179.0, 179.0, 0.5, 180.0),
        (170.0, -170.0, 0.25, 175.0),
        (170.0, -170.0, 0.75, -175.0),
        (-10.0, 10.0, 0.5, 0.0),  # across zero: plain
        (10.0, 50.0, 0.25, 20.0),
    ],
)
def test_yaw_interpolates_the_short_way_round(
    yaw0_deg: float, yaw1_deg: float, w: float, expected_deg: float
) -> None:
    buf = PoseBuffer()
    buf.add_position(pos(0.0))
    buf.add_position(pos(1.0))
    buf.add_attitude(att(0.0, yaw_deg=yaw0_deg))
    buf.add_attitude(att(1.0, yaw_deg=yaw1_deg))
    est = buf.at(w)
    assert est is not None
    assert angle_diff_deg(est.pose_ned.yaw_rad, expected_deg) < 1e-9
    assert -math.pi <= est.pose_ned.yaw_rad <= math.pi


def test_roll_interpolates_too() -> None:
    buf = PoseBuffer()
    buf.add_position(pos(0.0))
    buf.add_position(pos(1.0))
    buf.add_attitude(att(0.0, roll_deg=-4.0))
    buf.add_attitude(att(1.0, roll_deg=8.0))
    est = buf.at(0.25)
    assert est is not None
    assert math.degrees(est.pose_ned.roll_rad) == pytest.approx(-1.0)


def test_none_outside_the_span_and_before_any_sample() -> None:
    buf = PoseBuffer()
    assert buf.at(5.0) is None
    assert buf.latest() is None
    assert buf.newest_time_s() is None
    for t in (5.0, 5.5, 6.0):
        buf.add_position(pos(t))
        buf.add_attitude(att(t))
    assert buf.at(4.999) is None  # before the first sample
    assert buf.at(6.001) is None  # after the newest: never extrapolated
    assert buf.at(5.0) is not None
    assert buf.at(6.0) is not None


def test_none_when_only_one_stream_covers_the_time() -> None:
    buf = PoseBuffer()
    for t in (0.0, 1.0, 2.0):
        buf.add_position(pos(t))
    buf.add_attitude(att(0.0))
    buf.add_attitude(att(1.0))
    assert buf.at(0.5) is not None
    assert buf.at(1.5) is None  # position covers it, attitude does not


def test_samples_older_than_span_are_dropped() -> None:
    buf = PoseBuffer(span_s=3.0)
    for k in range(101):  # 0 .. 10 s at 10 Hz
        t = k / 10.0
        buf.add_position(pos(t, north_m=t))
        buf.add_attitude(att(t))
    assert buf.newest_time_s() == pytest.approx(10.0)
    assert buf.at(6.8) is None  # older than 10 - 3 s: gone
    assert buf.at(7.05) is not None
    assert buf.at(7.05).pose_ned.north_m == pytest.approx(7.05)  # type: ignore[union-attr]
    assert len(buf._positions) <= 31
    assert len(buf._attitudes) <= 31
    assert buf._positions[0].time_s >= 10.0 - 3.0 - 1e-9


def test_duplicate_and_slightly_late_samples_are_ignored() -> None:
    buf = PoseBuffer()
    buf.add_position(pos(1.0, north_m=1.0))
    buf.add_position(pos(2.0, north_m=2.0))
    buf.add_position(pos(2.0, north_m=99.0))  # same time again
    buf.add_position(pos(1.5, north_m=99.0))  # late, less than a second back
    buf.add_attitude(att(1.0))
    buf.add_attitude(att(2.0))
    assert [p.north_m for p in buf._positions] == [1.0, 2.0]
    assert buf.at(1.5).pose_ned.north_m == pytest.approx(1.5)  # type: ignore[union-attr]


def test_clock_restart_clears_the_old_history() -> None:
    """The autopilot rebooted: its time_boot_ms starts again near zero."""
    buf = PoseBuffer()
    for k in range(21):  # 100 .. 102 s
        t = 100.0 + k / 10.0
        buf.add_position(pos(t, north_m=50.0))
        buf.add_attitude(att(t, yaw_deg=90.0))
    assert buf.at(101.0) is not None
    for k in range(6):  # reboot: 0.0 .. 0.5 s
        t = k / 10.0
        buf.add_position(pos(t, north_m=k * 1.0))
        buf.add_attitude(att(t, yaw_deg=0.0))
    assert buf.newest_time_s() == pytest.approx(0.5)
    assert buf.at(101.0) is None  # the old boot's samples are gone
    est = buf.at(0.25)
    assert est is not None
    assert est.pose_ned.north_m == pytest.approx(2.5)
    assert angle_diff_deg(est.pose_ned.yaw_rad, 0.0) < 1e-9
    assert all(p.time_s <= 0.5 for p in buf._positions)
    assert all(a.time_s <= 0.5 for a in buf._attitudes)
    latest = buf.latest()
    assert latest is not None and latest.time_s == pytest.approx(0.5)
    assert latest.pose_ned.north_m == pytest.approx(5.0)


# ------------------------------------------------------------------ PoseBuffer.latest


def test_latest_is_the_newest_position_when_attitude_is_newer() -> None:
    buf = PoseBuffer()
    buf.add_position(pos(1.0, north_m=1.0, vn_m_s=1.0))
    buf.add_position(pos(2.0, north_m=3.0, vn_m_s=2.0))
    buf.add_attitude(att(1.0, yaw_deg=0.0))
    buf.add_attitude(att(3.0, yaw_deg=20.0))
    est = buf.latest()
    assert est is not None
    assert est.time_s == pytest.approx(2.0)
    assert est.pose_ned.north_m == pytest.approx(3.0)
    assert math.degrees(est.pose_ned.yaw_rad) == pytest.approx(10.0)  # attitude at t = 2
    assert est.forward_m_s == pytest.approx(2.0 * math.cos(math.radians(10.0)))


def test_latest_when_attitude_lags_is_one_consistent_instant() -> None:
    """Attitude newest at 1.9 s, position at 2.0 s: the estimate lies between the two
    and its position is the one interpolated at its own time (no mixed instants)."""
    buf = PoseBuffer()
    for t, n in ((1.0, 0.0), (1.5, 5.0), (2.0, 10.0)):
        buf.add_position(pos(t, north_m=n))
    buf.add_attitude(att(1.0, yaw_deg=30.0))
    buf.add_attitude(att(1.9, yaw_deg=30.0))
    est = buf.latest()
    assert est is not None
    assert 1.9 - 1e-9 <= est.time_s <= 2.0 + 1e-9
    assert est.pose_ned.north_m == pytest.approx(10.0 * (est.time_s - 1.0))
    assert math.degrees(est.pose_ned.yaw_rad) == pytest.approx(30.0)


def test_latest_needs_both_streams() -> None:
    buf = PoseBuffer()
    buf.add_position(pos(1.0))
    assert buf.latest() is None
    buf.add_attitude(att(1.0))
    assert buf.latest() is not None


# ------------------------------------------------------------------ ClockOffset


def test_clock_offset_none_before_the_first_message() -> None:
    clock = ClockOffset()
    assert clock.offset_s is None
    assert clock.to_vehicle(123.0) is None


def test_clock_offset_is_the_smallest_bound_within_the_smallest_delay() -> None:
    """local = vehicle + offset + delay, delay > 0 random: the estimate is
    offset + min(delay), so it is off by less than the smallest delay, never below."""
    rng = random.Random(7)
    true_offset_s = 1234.567  # local monotonic clock minus vehicle clock
    clock = ClockOffset(window=200)
    delays = []
    for k in range(200):
        vehicle_s = 5.0 + k * 0.05
        delay_s = 0.002 + rng.expovariate(1 / 0.02)  # 2 ms floor, 20 ms mean jitter
        delays.append(delay_s)
        clock.observe(vehicle_s, vehicle_s + true_offset_s + delay_s)
    est = clock.offset_s
    assert est is not None
    error_s = est - true_offset_s
    assert 0.0 <= error_s <= min(delays) + 1e-9
    assert error_s == pytest.approx(min(delays), abs=1e-9)
    # local -> vehicle: off by the same small error, early (never late)
    local_s = 9000.0
    vehicle_s = clock.to_vehicle(local_s)
    assert vehicle_s is not None
    expected_s = local_s - true_offset_s
    assert 0.0 <= expected_s - vehicle_s <= min(delays) + 1e-9


def test_clock_offset_window_slides() -> None:
    """An old, small bound leaves the window: the estimate follows the newer ones."""
    clock = ClockOffset(window=10)
    clock.observe(0.0, 100.0)  # bound 100.0
    for k in range(1, 10):
        clock.observe(float(k), 100.5 + k)  # bound 100.5
    assert clock.offset_s == pytest.approx(100.0)
    clock.observe(10.0, 110.5)  # the 100.0 bound falls out
    assert clock.offset_s == pytest.approx(100.5)
    assert clock.to_vehicle(200.5) == pytest.approx(100.0)


def test_clock_offset_follows_a_vehicle_reboot() -> None:
    """The autopilot rebooted (time_boot_ms restarts): local - vehicle jumps up by the
    old boot's uptime. The old, smaller bounds belong to a clock that no longer exists;
    kept in the window they would map local time onto the old boot's timeline for the
    next ``window`` messages, where no pose of the PoseBuffer (which clears on a
    restart) can be found."""
    clock = ClockOffset(window=200)
    offset_before_s = 1000.0
    for k in range(100):  # 600 s of uptime before the reboot
        vehicle_s = 600.0 + k * 0.05
        clock.observe(vehicle_s, vehicle_s + offset_before_s + 0.001)
    # Rebooted at local 1605.0 s: the vehicle clock starts again at 0.
    offset_after_s = 1605.0
    for k in range(5):
        vehicle_s = k * 0.05
        clock.observe(vehicle_s, vehicle_s + offset_after_s + 0.001)
    assert clock.offset_s == pytest.approx(offset_after_s + 0.001)
    assert clock.to_vehicle(offset_after_s + 0.3) == pytest.approx(0.3 - 0.001)
