"""``sitl-mock dataset``: image/mask pairs in the layout the trainer reads."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from companion.core.camera_model import DEFAULT_MOUNT_PITCH_DEG, CameraModel, Pose
from companion.core.sitemap import load_world
from companion.perception import data as pdata
from sitl_mock.cli import main
from sitl_mock.render import render_clean

BAXALL = Path(__file__).resolve().parents[2] / "sitl_mock" / "worlds" / "baxall"


def test_dataset_command_writes_pairs_the_trainer_reads(tmp_path: Path) -> None:
    out = tmp_path / "ds"
    assert (
        main(
            [
                "dataset",
                "--world",
                str(BAXALL),
                "--frames",
                "6",
                "--out",
                str(out),
                "--camera-size",
                "192x128",
                "--seed",
                "4",
            ]
        )
        == 0
    )
    assert pdata.layout_of(out) == "sim"
    ids = pdata.list_ids(out)
    assert ids == ("000", "001", "002", "003", "004", "005")
    image, label = pdata.read_pair(out, "003")
    assert image.shape == (128, 192, 3) and label.shape == (128, 192)
    assert len(np.unique(label)) >= 2 and label.max() < 23
    with (out / "poses.csv").open() as f:
        poses = list(csv.DictReader(f))
    altitudes = [-float(p["down_m"]) for p in poses]
    assert all(20.0 <= a <= 40.0 for a in altitudes)
    assert all(
        abs(float(p["roll_deg"])) <= 8.0 and abs(float(p["pitch_deg"])) <= 8.0 for p in poses
    )
    yaws = [math.radians(float(p["yaw_deg"])) for p in poses]
    assert max(yaws) - min(yaws) > 1.0  # any yaw, not one heading


def test_dataset_repeats_for_a_seed(tmp_path: Path) -> None:
    for name in ("a", "b"):
        main(
            [
                "dataset",
                "--world",
                str(BAXALL),
                "--frames",
                "2",
                "--out",
                str(tmp_path / name),
                "--camera-size",
                "96x64",
                "--seed",
                "9",
            ]
        )
    for sub in ("images/001.jpg", "labels/001.png", "poses.csv"):
        assert (tmp_path / "a" / sub).read_bytes() == (tmp_path / "b" / sub).read_bytes()


def _dataset(out: Path, *extra: str) -> None:
    args = ["dataset", "--world", str(BAXALL), "--frames", "5", "--out", str(out)]
    assert main([*args, "--camera-size", "96x64", "--seed", "3", *extra]) == 0


def test_the_dataset_renders_at_the_given_tilt_and_records_it(tmp_path: Path) -> None:
    _dataset(tmp_path / "t", "--camera-pitch-deg", "30", "--altitude-m", "20,30")
    meta = json.loads((tmp_path / "t" / "dataset.json").read_text())
    assert meta["camera"] == {
        "width_px": 96,
        "height_px": 64,
        "hfov_deg": 70.0,
        "mount_pitch_deg": 30.0,
    }
    assert (meta["world"], meta["frames"], meta["seed"]) == ("baxall", 5, 3)
    assert meta["altitude_m"] == [20.0, 30.0] and meta["max_tilt_deg"] == 8.0
    world = load_world(BAXALL)
    with (tmp_path / "t" / "poses.csv").open() as f:
        poses = list(csv.DictReader(f))
    for p in poses:
        pose = Pose(
            float(p["north_m"]),
            float(p["east_m"]),
            float(p["down_m"]),
            *(math.radians(float(p[k])) for k in ("roll_deg", "pitch_deg", "yaw_deg")),
        )
        _, label = pdata.read_pair(tmp_path / "t", p["id"])
        # The labels are the clean view at the recorded pose from the camera at the GIVEN tilt
        # (30 degrees, not the default)
        # (the pose is rounded to a millimetre in the CSV: a few edge pixels may move).
        tilted = render_clean(world, pose, CameraModel(96, 64, math.radians(70), math.radians(30)))
        nadir = render_clean(world, pose, CameraModel(96, 64, math.radians(70), 0.0))
        assert np.mean(label == tilted.labels) > 0.99
        assert np.mean(label == nadir.labels) < 0.9
        # The whole tilted view lies inside the world: no off-world (0) pixel.
        assert (label > 0).all()


def test_the_dataset_defaults_to_the_default_camera_tilt(tmp_path: Path) -> None:
    _dataset(tmp_path / "d")
    meta = json.loads((tmp_path / "d" / "dataset.json").read_text())
    assert meta["camera"]["mount_pitch_deg"] == DEFAULT_MOUNT_PITCH_DEG


def test_a_view_that_cannot_fit_the_world_is_refused(tmp_path: Path) -> None:
    # 59 degrees of tilt plus the 8 degree attitude range from 40 m cannot fit 160 m.
    args = ["--camera-pitch-deg", "59", "--altitude-m", "40,40"]
    out = tmp_path / "x"
    argv = ["dataset", "--world", str(BAXALL), "--frames", "1", "--out", str(out), *args]
    assert main(argv) == 2
