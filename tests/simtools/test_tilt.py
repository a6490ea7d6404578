"""The tilt measurement (issue 21, point 2): its figures against hand-worked geometry."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import simtools.tilt as tilt
from companion.core.camera_model import CameraModel
from companion.core.reliability import DEFAULT_UNRELIABLE

BAXALL = Path(__file__).resolve().parents[2] / "sitl_mock" / "worlds" / "baxall"
G = 9.80665
# The app's camera: 640 x 480, 70 degree horizontal field. fx = 320 / tan(35 deg), so
# tan(half vertical field) = 240 / fx = 0.75 tan(35 deg): 27.705 degrees.
HALF_V = math.atan(0.75 * math.tan(math.radians(35.0)))
APP = CameraModel(640, 480, math.radians(70.0), 0.0)


def test_half_vertical_field_by_hand() -> None:
    assert tilt.half_vfov_rad(APP) == pytest.approx(HALF_V, abs=1e-12)
    assert math.degrees(HALF_V) == pytest.approx(27.70, abs=0.01)


@pytest.mark.parametrize("tilt_deg", [0.0, 15.0, 30.0, 40.0, 45.0, 50.0])
@pytest.mark.parametrize("altitude_m", [20.0, 25.0])
def test_reach_ahead_is_h_tan_tilt_plus_half_vfov(tilt_deg: float, altitude_m: float) -> None:
    t = math.radians(tilt_deg)
    row = tilt.tilt_row(APP, tilt_deg, altitude_m, cruise_m_s=3.0)
    assert row.reach_m == pytest.approx(altitude_m * math.tan(t + HALF_V), rel=1e-9)
    assert row.near_m == pytest.approx(altitude_m * math.tan(t - HALF_V), rel=1e-9)
    # Steady cruise at 3 m/s with the mock's drag 0.15/s: nose down atan(0.45 / g), which
    # turns the optical axis back by that angle.
    cruise = math.atan(0.15 * 3.0 / G)
    assert row.reach_cruise_m == pytest.approx(altitude_m * math.tan(t + HALF_V - cruise))
    # Full forward acceleration (the mock's 3 m/s^2) on top of the drag.
    accel = math.atan((3.0 + 0.45) / G)
    assert row.reach_accel_m == pytest.approx(altitude_m * math.tan(t + HALF_V - accel))
    # A nose-up error of 1 degree moves the far edge to h tan(t + v + 1 deg); one more
    # metre of height moves it by tan(t + v).
    far = t + HALF_V
    err = altitude_m * (math.tan(far + math.radians(1.0)) - math.tan(far))
    assert row.err_1deg_m == pytest.approx(err, rel=1e-9)
    assert row.err_1m_alt_m == pytest.approx(math.tan(far), rel=1e-9)


def test_a_few_figures_worked_out_by_hand() -> None:
    # 20 m, straight down: 20 tan(27.70) = 10.50 m ahead (the "10.5 m at 20 m").
    assert tilt.tilt_row(APP, 0.0, 20.0, 3.0).reach_m == pytest.approx(10.50, abs=0.01)
    # 40 degrees at 20 m: 20 tan(67.705) = 20 x 2.4390 = 48.78 m.
    assert tilt.tilt_row(APP, 40.0, 20.0, 3.0).reach_m == pytest.approx(48.78, abs=0.01)


def test_the_far_edge_looks_past_the_horizon_as_infinite() -> None:
    steep = CameraModel(640, 480, math.radians(70.0), math.radians(59.0))
    near, far = tilt.edge_ground_m(steep, 20.0, math.radians(10.0))  # 59 + 27.7 + 10 > 90
    assert far == math.inf and near > 0


def _recording_render(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    frames: list[Any] = []
    real = tilt.render

    def render(*args: Any, **kw: Any) -> Any:
        frame = real(*args, **kw)
        frames.append(frame)
        return frame

    monkeypatch.setattr(tilt, "render", render)
    return frames


def test_mask_quality_of_a_perfect_and_of_a_constant_segmenter(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    frames = _recording_render(monkeypatch)
    cam = CameraModel(160, 120, math.radians(70.0), math.radians(40.0))
    perfect = tilt.mask_quality([BAXALL], cam, 20.0, lambda _: frames[-1].labels, 3)
    assert perfect == tilt.MaskQuality(1.0, 1.0, 1.0, 1.0)
    frames.clear()
    paved = min(DEFAULT_UNRELIABLE)
    const = tilt.mask_quality(
        [BAXALL], cam, 20.0, lambda bgr: np.full(bgr.shape[:2], paved, np.uint8), 3
    )
    # Predicting one unreliable class everywhere: the group's IoU is the share of the
    # labelled pixels that truly are unreliable, over the image and over its top third.
    labels = np.stack([f.labels for f in frames])
    for rows, got in (
        (slice(None), const.unreliable_iou),
        (slice(0, 40), const.unreliable_iou_far),
    ):
        sub = labels[:, rows]
        share = np.isin(sub, list(DEFAULT_UNRELIABLE)).sum() / (sub > 0).sum()
        assert got == pytest.approx(float(share))
    assert 0.0 < const.unreliable_iou < 1.0 and const.miou < 0.5


def test_the_table_has_one_row_per_tilt_with_every_column() -> None:
    rows = [tilt.tilt_row(APP, t, 20.0, 3.0) for t in (0.0, 40.0)]
    lines = tilt.table(rows)
    assert len(lines) == 4
    assert all(line.count("|") == 13 for line in lines)
    assert lines[3].startswith("| 40 | 20 | 4.4 | 48.8 |")
