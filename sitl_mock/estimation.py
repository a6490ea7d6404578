"""True state versus the published estimate, and the truth log for evaluation.

The vehicle never publishes its truth. What goes out in LOCAL_POSITION_NED,
GLOBAL_POSITION_INT and GPS_RAW_INT is the truth plus an error produced by an
:class:`EstimationErrorModel`. The truth and the estimate are written side by
side to a CSV file so that a flight can be scored afterwards.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, TextIO

import numpy as np

from sitl_mock.dynamics import Vec3, VehicleState, _vec


@dataclass(frozen=True)
class EstimateError:
    """Error of the published estimate at one instant.

    Attributes:
        position_offset_ned_m: estimate minus truth, metres, NED.
        gps_eph_m: horizontal accuracy the GPS claims (1-sigma), metres.
        gps_epv_m: vertical accuracy the GPS claims, metres.
        satellites: satellites the GPS reports visible.
        vo_quality: 0 (visual odometry blind) to 1 (good texture); None means
            the model does not know what the camera sees.
    """

    position_offset_ned_m: Vec3 = field(default_factory=lambda: _vec((0.0, 0.0, 0.0)))
    gps_eph_m: float = 0.7
    gps_epv_m: float = 1.1
    satellites: int = 14
    vo_quality: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "position_offset_ned_m", _vec(self.position_offset_ned_m))
        if not np.all(np.isfinite(self.position_offset_ned_m)):
            raise ValueError("EstimateError.position_offset_ned_m: must be finite")
        if not (self.gps_eph_m > 0 and self.gps_epv_m > 0):
            raise ValueError("EstimateError.gps_eph_m/gps_epv_m: must be > 0")


class EstimationErrorModel(Protocol):
    """Produces the estimate's error as the vehicle flies.

    ``step`` is called once a physics tick with the new true state; it may keep
    its own state (a random walk does).
    """

    def step(self, truth: VehicleState, dt_s: float) -> EstimateError: ...


class ZeroError:
    """The default: the estimate is the truth, with a healthy GPS."""

    def step(self, truth: VehicleState, dt_s: float) -> EstimateError:
        return EstimateError()


TRUTH_LOG_COLUMNS = (
    "time_s",
    "true_north_m",
    "true_east_m",
    "true_down_m",
    "true_vn_m_s",
    "true_ve_m_s",
    "true_vd_m_s",
    "true_yaw_deg",
    "est_north_m",
    "est_east_m",
    "est_down_m",
    "error_m",
    "gps_eph_m",
    "vo_quality",
    "mode",
    "armed",
)


class TruthLog:
    """CSV log of truth beside estimate, one row per ``interval_s`` of vehicle time."""

    def __init__(self, path: Path, interval_s: float = 0.1) -> None:
        if not interval_s > 0:
            raise ValueError(f"TruthLog.interval_s: must be > 0, got {interval_s}")
        self.path = path
        self._interval_s = interval_s
        self._next_s = 0.0
        self._file: TextIO | None = None
        self._writer: csv.DictWriter[str] | None = None

    def __enter__(self) -> TruthLog:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("w", newline="", buffering=io.DEFAULT_BUFFER_SIZE)
        self._writer = csv.DictWriter(self._file, fieldnames=TRUTH_LOG_COLUMNS)
        self._writer.writeheader()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
            self._writer = None

    def record(
        self, t_s: float, truth: VehicleState, error: EstimateError, mode: str, armed: bool
    ) -> None:
        """Write a row if ``interval_s`` has passed since the last one."""
        if self._writer is None or t_s < self._next_s:
            return
        self._next_s = t_s + self._interval_s
        p, v, off = truth.position_ned_m, truth.velocity_ned_m_s, error.position_offset_ned_m
        est = p + off
        self._writer.writerow(
            {
                "time_s": f"{t_s:.3f}",
                "true_north_m": f"{p[0]:.4f}",
                "true_east_m": f"{p[1]:.4f}",
                "true_down_m": f"{p[2]:.4f}",
                "true_vn_m_s": f"{v[0]:.4f}",
                "true_ve_m_s": f"{v[1]:.4f}",
                "true_vd_m_s": f"{v[2]:.4f}",
                "true_yaw_deg": f"{math.degrees(truth.yaw_rad):.3f}",
                "est_north_m": f"{est[0]:.4f}",
                "est_east_m": f"{est[1]:.4f}",
                "est_down_m": f"{est[2]:.4f}",
                "error_m": f"{float(np.linalg.norm(off[:2])):.4f}",
                "gps_eph_m": f"{error.gps_eph_m:.3f}",
                "vo_quality": "" if error.vo_quality is None else f"{error.vo_quality:.3f}",
                "mode": mode,
                "armed": int(armed),
            }
        )
        if self._file is not None:
            self._file.flush()


def read_truth_log(path: Path) -> list[dict[str, str]]:
    """Rows of a truth log as dictionaries of strings."""
    with path.open(newline="") as f:
        return list(csv.DictReader(f))
