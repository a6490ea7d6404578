"""Data folders: the split cache follows the files it was decoded from."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from companion.perception.data import list_ids, load_split


def write_pair(root: Path, image_id: str, label_value: int) -> None:
    (root / "images").mkdir(parents=True, exist_ok=True)
    (root / "labels").mkdir(parents=True, exist_ok=True)
    image = np.full((32, 48, 3), 20 * label_value, np.uint8)
    assert cv2.imwrite(str(root / "images" / f"{image_id}.jpg"), image)
    label = np.full((32, 48), label_value, np.uint8)
    assert cv2.imwrite(str(root / "labels" / f"{image_id}.png"), label)


def test_replacing_a_label_invalidates_the_cached_split(tmp_path: Path) -> None:
    data, cache = tmp_path / "data", tmp_path / "cache"
    write_pair(data, "000", 3)
    write_pair(data, "001", 4)
    ids = list_ids(data)
    first = load_split(data, ids, (16, 24), cache)
    assert sorted(np.unique(first.labels).tolist()) == [3, 4]
    again = load_split(data, ids, (16, 24), cache)
    assert np.array_equal(again.labels, first.labels)
    assert len(list(cache.glob("split-*.npz"))) == 1, "the second load reads the cache"

    write_pair(data, "001", 9)
    label_path = data / "labels" / "001.png"
    stat = label_path.stat()
    # A coarse file-system clock could leave the time unchanged; move it on.
    os.utime(label_path, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000_000))
    fresh = load_split(data, ids, (16, 24), cache)
    assert sorted(np.unique(fresh.labels).tolist()) == [3, 9]
