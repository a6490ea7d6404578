"""Golden outputs of the shipped weights on pinned frames.

The frame is a clean render of the checked-in Baxall world (no SDD image may be
committed), by the default camera (its mount tilt: what the app flies).
``UPDATE_GOLDEN=1 pytest tests/companion/perception/test_golden.py`` rewrites the
pinned masks after a deliberate retraining.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from companion.core.camera_model import DEFAULT_MOUNT_PITCH_DEG, CameraModel, Pose
from companion.core.sitemap import load_world
from companion.perception.segmenter import Segmenter
from sitl_mock.render import render

ROOT = Path(__file__).resolve().parents[3]
WEIGHTS = ROOT / "companion" / "data" / "weights"
GOLDEN = Path(__file__).resolve().parent / "golden"
POSE = Pose(70.0, 90.0, -30.0, 0.02, -0.03, 0.6)


def pinned_frame() -> tuple[np.ndarray, np.ndarray]:
    world = load_world(ROOT / "sitl_mock" / "worlds" / "baxall")
    frame = render(world, POSE, CameraModel(384, 256, math.radians(70.0)))
    return np.ascontiguousarray(frame.rgb[..., ::-1]), frame.labels


@pytest.mark.parametrize("name", ["canh-sim", "canh-sdd"])
def test_shipped_weights_reproduce_the_pinned_mask(name: str) -> None:
    bgr, _ = pinned_frame()
    mask = Segmenter(WEIGHTS / f"{name}.pt", "torch", threads=1)(bgr)
    golden_png = GOLDEN / f"{name}-baxall.png"
    if os.environ.get("UPDATE_GOLDEN") == "1":
        cv2.imwrite(str(golden_png), mask)
        counts = {int(c): int(n) for c, n in zip(*np.unique(mask, return_counts=True), strict=True)}
        (GOLDEN / f"{name}-baxall.json").write_text(
            json.dumps({"pose": POSE.__dict__, "counts": counts}) + "\n"
        )
    pinned = cv2.imread(str(golden_png), cv2.IMREAD_GRAYSCALE)
    assert pinned is not None, f"{golden_png} missing: run with UPDATE_GOLDEN=1"
    # A few pixels on class boundaries may flip with the CPU's float rounding.
    assert float(np.mean(mask == pinned)) >= 0.995


def test_sim_weights_segment_their_own_world() -> None:
    bgr, truth = pinned_frame()
    mask = Segmenter(WEIGHTS / "canh-sim.pt", "torch", threads=1)(bgr)
    labelled = truth > 0
    assert float(np.mean(mask[labelled] == truth[labelled])) > 0.7


@pytest.mark.parametrize("name", ["canh-sim", "canh-sdd"])
def test_shipped_weights_carry_their_metadata(name: str) -> None:
    meta = json.loads((WEIGHTS / f"{name}.json").read_text())
    for key in (
        "arch",
        "data",
        "split",
        "epochs_done",
        "train_wall_s",
        "val_miou_at_input_size",
        "command",
    ):
        assert key in meta, key
    assert meta["arch"] == "canh" and 0.0 < meta["val_miou_at_input_size"] <= 1.0


def test_the_sim_weights_were_trained_at_the_default_cameras_tilt() -> None:
    # The mock renders and the app projects at the default tilt: the network that flies
    # against it must have been trained on renders at that tilt (its data's dataset.json).
    meta = json.loads((WEIGHTS / "canh-sim.json").read_text())
    assert meta["camera_mount_pitch_deg"] == DEFAULT_MOUNT_PITCH_DEG
    assert all(
        cam["mount_pitch_deg"] == DEFAULT_MOUNT_PITCH_DEG for cam in meta["data_cameras"].values()
    )
