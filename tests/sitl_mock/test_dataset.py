"""``sitl-mock dataset``: image/mask pairs in the layout the trainer reads."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from companion.perception import data as pdata
from sitl_mock.cli import main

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
