"""The camera's mount tilt: reach ahead against mask quality and far-edge error.

For each tilt (degrees forward from nadir) and altitude (the mission's default
and the evaluation's, plus any given), prints one markdown row: where the
footprint's near and far edges lie along the heading (level, at the mock's
steady-cruise pitch and at full forward acceleration), how far the far edge's
ground point moves for a 1 degree pitch error and a 1 m altitude error, and
the shipped segmentation's unreliable-group IoU and mIoU against the mock's
true labels on renders of both default worlds at that tilt (whole image and
far third; n/a where the whole view cannot fit inside a world). See
:mod:`simtools.tilt`.

    .venv/bin/python bench/bench_tilt.py [--tilts 0,15,30,40,45,50]
        [--altitudes 20,25] [--frames 12] [--weights PATH.onnx]
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from companion.core.camera_model import CameraModel
from companion.perception.segmenter import Segmenter
from companion.runtime.config import WEIGHTS_DIR, CameraConfig
from mission.model import MISSION_ALTITUDE_M, MISSION_CRUISE_M_S
from simtools.evaluation.lockstep import EVAL_ALTITUDE_M
from simtools.tilt import MaskQuality, mask_quality, table, tilt_row

WORLDS = Path(__file__).resolve().parents[1] / "sitl_mock" / "worlds"


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x.strip()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tilts", type=_floats, default=[0, 15, 30, 40, 45, 50])
    parser.add_argument("--altitudes", type=_floats, default=[MISSION_ALTITUDE_M, EVAL_ALTITUDE_M])
    parser.add_argument("--frames", type=int, default=12, help="renders per world and row")
    parser.add_argument("--weights", type=Path, default=WEIGHTS_DIR / "canh-sim.onnx")
    parser.add_argument("--no-masks", action="store_true", help="geometry only")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    base: CameraModel = CameraConfig().model()
    worlds = [WORLDS / "baxall", WORLDS / "singapore"]
    segmenter = None if args.no_masks else Segmenter(args.weights, "onnx", 2)

    def quality(camera: CameraModel, altitude_m: float) -> MaskQuality | None:
        assert segmenter is not None
        try:
            return mask_quality(worlds, camera, altitude_m, segmenter, args.frames, args.seed)
        except ValueError:  # the view cannot fit inside one of the worlds: n/a
            return None

    started = time.monotonic()
    rows = [
        tilt_row(base, t, h, MISSION_CRUISE_M_S, None if segmenter is None else quality)
        for h in args.altitudes
        for t in args.tilts
    ]
    print(
        f"camera {base.width_px}x{base.height_px}, hfov "
        f"{math.degrees(base.hfov_rad):.0f} deg; cruise {MISSION_CRUISE_M_S} m/s; "
        f"weights {args.weights.name}; {args.frames} frames per world and row "
        f"(baxall, singapore), seed {args.seed}"
    )
    print("\n".join(table(rows)))
    print(f"({time.monotonic() - started:.0f} s)")


if __name__ == "__main__":
    main()
