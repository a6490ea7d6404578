"""Scores: confusion matrix, IoU, mIoU ignoring unlabeled, cost groups."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from companion.perception.metrics import confusion, confusion_png, scores


def test_iou_and_miou_on_a_known_case() -> None:
    truth = np.array([[1, 1, 3, 3], [0, 0, 5, 5]])
    pred = np.array([[1, 3, 3, 3], [9, 9, 5, 1]])
    cm = confusion(truth, pred)
    assert cm.sum() == 6  # the unlabeled pixels are not scored, whatever was predicted there
    result = scores(cm, {"unreliable": frozenset({1, 5})})
    # class 1: tp 1, fp 1, fn 1 -> 1/3; class 3: tp 2, fp 1 -> 2/3; class 5: tp 1, fn 1 -> 1/2
    assert np.isclose(result.iou[1], 1 / 3) and np.isclose(result.iou[3], 2 / 3)
    assert np.isclose(result.iou[5], 1 / 2)
    assert np.isclose(result.miou, (1 / 3 + 2 / 3 + 1 / 2) / 3)
    # group {1, 5}: truth in group at 4 pixels, predicted in group at 3, both at 3 -> 3 / 4
    assert np.isclose(result.group_iou["unreliable"], 3 / 4)
    assert result.lines()[-1] == f"mIoU={result.miou:.4f}"


def test_confusion_png(tmp_path: Path) -> None:
    cm = confusion(np.arange(23).repeat(4), np.arange(23).repeat(4))
    confusion_png(cm, str(tmp_path / "cm.png"))
    image = cv2.imread(str(tmp_path / "cm.png"))
    assert image is not None and image.shape[0] > 23 * 20
