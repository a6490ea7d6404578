"""Vehicle time and the pose history: a frame is fused at the pose of its capture time.

The autopilot stamps LOCAL_POSITION_NED and ATTITUDE with ``time_boot_ms``;
:class:`PoseBuffer` keeps a couple of seconds of them and interpolates the
estimated pose at any vehicle time inside that span. :class:`ClockOffset` maps
this computer's monotonic clock to vehicle time for cameras that send no
capture time of their own: each stamped message gives an upper bound of
``local_receive - vehicle_time`` (the link only adds delay), and the smallest
bound over a sliding window is the offset (a one-way TIMESYNC).
"""

from __future__ import annotations

import bisect
import math
import threading
from collections import deque
from dataclasses import dataclass

from companion.core.camera_model import Pose


@dataclass(frozen=True)
class PositionSample:
    """LOCAL_POSITION_NED: the estimate, metres and m/s, at ``time_s`` vehicle seconds."""

    time_s: float
    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float


@dataclass(frozen=True)
class AttitudeSample:
    """ATTITUDE at ``time_s`` vehicle seconds; radians (converted to degrees only at the
    log and the user's boundary)."""

    time_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    yawspeed_rad_s: float


@dataclass(frozen=True)
class PoseEstimate:
    """The estimated pose and velocity at one vehicle time (NED, metres, radians)."""

    time_s: float
    pose_ned: Pose
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float
    yawspeed_rad_s: float

    @property
    def forward_m_s(self) -> float:
        """Horizontal speed along the heading, m/s."""
        yaw = self.pose_ned.yaw_rad
        return self.vn_m_s * math.cos(yaw) + self.ve_m_s * math.sin(yaw)


def _lerp(a: float, b: float, w: float) -> float:
    return a + (b - a) * w


def _lerp_angle(a: float, b: float, w: float) -> float:
    d = math.atan2(math.sin(b - a), math.cos(b - a))
    return math.atan2(math.sin(a + d * w), math.cos(a + d * w))


def _bracket(times: list[float], t: float) -> tuple[int, int, float] | None:
    if not times or t < times[0] or t > times[-1]:
        return None
    k = bisect.bisect_left(times, t)
    if times[k] == t or k == 0:
        return k, k, 0.0
    span = times[k] - times[k - 1]
    return k - 1, k, 0.0 if span <= 0 else (t - times[k - 1]) / span


class PoseBuffer:
    """A short time-indexed history of position and attitude (thread-safe).

    ``span_s``: how much history is kept, vehicle seconds.
    """

    def __init__(self, span_s: float = 3.0) -> None:
        self.span_s = span_s
        self._lock = threading.Lock()
        self._positions: deque[PositionSample] = deque()
        self._attitudes: deque[AttitudeSample] = deque()

    def add_position(self, sample: PositionSample) -> None:
        with self._lock:
            if self._positions and sample.time_s <= self._positions[-1].time_s:
                if sample.time_s < self._positions[-1].time_s - 1.0:
                    self._positions.clear()  # the autopilot rebooted: its clock restarted
                else:
                    return
            self._positions.append(sample)
            while self._positions and self._positions[0].time_s < sample.time_s - self.span_s:
                self._positions.popleft()

    def add_attitude(self, sample: AttitudeSample) -> None:
        with self._lock:
            if self._attitudes and sample.time_s <= self._attitudes[-1].time_s:
                if sample.time_s < self._attitudes[-1].time_s - 1.0:
                    self._attitudes.clear()
                else:
                    return
            self._attitudes.append(sample)
            while self._attitudes and self._attitudes[0].time_s < sample.time_s - self.span_s:
                self._attitudes.popleft()

    def newest_time_s(self) -> float | None:
        """Vehicle time of the newest position sample; None before the first."""
        with self._lock:
            return self._positions[-1].time_s if self._positions else None

    def covered_until_s(self) -> float | None:
        """Vehicle time up to which both streams have samples (the older of the two newest)."""
        with self._lock:
            if not self._positions or not self._attitudes:
                return None
            return min(self._positions[-1].time_s, self._attitudes[-1].time_s)

    def latest(self) -> PoseEstimate | None:
        """The newest instant both streams cover: the newest position, or the newest
        attitude's time when the attitude lags (one consistent instant either way)."""
        with self._lock:
            if not self._positions or not self._attitudes:
                return None
            t = self._positions[-1].time_s
        t_att = min(t, self._attitudes[-1].time_s)
        return self.at(max(t_att, self._attitudes[0].time_s)) or self.at(t)

    def at(self, time_s: float) -> PoseEstimate | None:
        """The pose interpolated at ``time_s``; None outside the buffered span."""
        with self._lock:
            positions = list(self._positions)
            attitudes = list(self._attitudes)
        p_br = _bracket([p.time_s for p in positions], time_s)
        a_br = _bracket([a.time_s for a in attitudes], time_s)
        if p_br is None or a_br is None:
            return None
        p0, p1, wp = positions[p_br[0]], positions[p_br[1]], p_br[2]
        a0, a1, wa = attitudes[a_br[0]], attitudes[a_br[1]], a_br[2]
        pose = Pose(
            _lerp(p0.north_m, p1.north_m, wp),
            _lerp(p0.east_m, p1.east_m, wp),
            _lerp(p0.down_m, p1.down_m, wp),
            _lerp_angle(a0.roll_rad, a1.roll_rad, wa),
            _lerp_angle(a0.pitch_rad, a1.pitch_rad, wa),
            _lerp_angle(a0.yaw_rad, a1.yaw_rad, wa),
        )
        return PoseEstimate(
            time_s,
            pose,
            _lerp(p0.vn_m_s, p1.vn_m_s, wp),
            _lerp(p0.ve_m_s, p1.ve_m_s, wp),
            _lerp(p0.vd_m_s, p1.vd_m_s, wp),
            _lerp(a0.yawspeed_rad_s, a1.yawspeed_rad_s, wa),
        )


class ClockOffset:
    """Local monotonic seconds -> vehicle seconds, from stamped messages (thread-safe).

    ``window``: how many of the newest bounds the minimum is taken over (a
    sliding minimum follows slow drift of the two clocks).
    """

    def __init__(self, window: int = 200) -> None:
        self._lock = threading.Lock()
        self._bounds: deque[float] = deque(maxlen=window)
        self._last_vehicle_s: float | None = None

    def observe(self, vehicle_time_s: float, local_receive_s: float) -> None:
        with self._lock:
            last = self._last_vehicle_s
            if last is not None and vehicle_time_s < last - 1.0:
                self._bounds.clear()  # the autopilot rebooted: its clock restarted
            self._last_vehicle_s = vehicle_time_s
            self._bounds.append(local_receive_s - vehicle_time_s)

    @property
    def offset_s(self) -> float | None:
        """local - vehicle, seconds; None before the first stamped message."""
        with self._lock:
            return min(self._bounds) if self._bounds else None

    def to_vehicle(self, local_s: float) -> float | None:
        """Vehicle time of a local monotonic instant; None without an estimate yet."""
        offset = self.offset_s
        return None if offset is None else local_s - offset
