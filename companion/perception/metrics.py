"""Segmentation scores: confusion matrix, per-class IoU, mIoU and cost-group IoU."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from companion.core.taxonomy import NAMES, NUM_CLASSES, index_to_rgb

IGNORE = 0  # unlabeled pixels are not scored


def confusion(
    truth: npt.NDArray[np.integer], pred: npt.NDArray[np.integer], num_classes: int = NUM_CLASSES
) -> npt.NDArray[np.int64]:
    """(C, C) counts, rows = truth, columns = prediction; unlabeled truth pixels left out."""
    t = truth.reshape(-1).astype(np.int64)
    p = pred.reshape(-1).astype(np.int64)
    keep = (t != IGNORE) & (t < num_classes) & (p >= 0) & (p < num_classes)
    return np.bincount(t[keep] * num_classes + p[keep], minlength=num_classes**2).reshape(
        num_classes, num_classes
    )


@dataclass(frozen=True)
class Scores:
    """``iou``: per class, NaN where the class is neither in the truth nor predicted."""

    iou: npt.NDArray[np.float64]
    miou: float
    pixel_accuracy: float
    group_iou: Mapping[str, float]

    def lines(self) -> list[str]:
        out = [
            f"{NAMES[c]:>12s}  IoU={self.iou[c]:.3f}"
            for c in range(1, len(self.iou))
            if np.isfinite(self.iou[c])
        ]
        out += [f"group {g:>10s}  IoU={v:.3f}" for g, v in self.group_iou.items()]
        out.append(f"pixel_accuracy={self.pixel_accuracy:.3f}")
        out.append(f"mIoU={self.miou:.4f}")
        return out


def iou_from_confusion(cm: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
    tp = np.diag(cm).astype(np.float64)
    union = cm.sum(0) + cm.sum(1) - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, tp / union, np.nan)


def group_confusion(cm: npt.NDArray[np.int64], members: frozenset[int]) -> npt.NDArray[np.int64]:
    """2x2 confusion of "in the group" vs "not" (labelled pixels only)."""
    inside = np.zeros(cm.shape[0], bool)
    inside[list(members)] = True
    out = np.zeros((2, 2), np.int64)
    for ti, t_mask in enumerate((~inside, inside)):
        for pi, p_mask in enumerate((~inside, inside)):
            out[ti, pi] = cm[np.ix_(t_mask, p_mask)].sum()
    return out


def scores(cm: npt.NDArray[np.int64], groups: Mapping[str, frozenset[int]]) -> Scores:
    """mIoU over classes 1..C-1 that occur in the truth or the prediction."""
    iou = iou_from_confusion(cm)
    iou[IGNORE] = np.nan
    miou = float(np.nanmean(iou[1:])) if np.isfinite(iou[1:]).any() else 0.0
    group_iou = {
        name: float(iou_from_confusion(group_confusion(cm, m))[1]) for name, m in groups.items()
    }
    total = cm.sum()
    accuracy = float(np.trace(cm) / total) if total else 0.0
    return Scores(iou, miou, accuracy, group_iou)


def confusion_png(cm: npt.NDArray[np.int64], path: str, cell_px: int = 24) -> None:
    """Row-normalised confusion matrix as a heat map with class colour keys."""
    n = cm.shape[0]
    rows = cm.sum(1, keepdims=True).astype(np.float64)
    norm = np.divide(cm, rows, out=np.zeros_like(cm, dtype=np.float64), where=rows > 0)
    heat = cv2.applyColorMap((norm * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    heat = cv2.resize(heat, (n * cell_px, n * cell_px), interpolation=cv2.INTER_NEAREST)
    label_w = 110
    canvas = np.full((n * cell_px + label_w, n * cell_px + label_w, 3), 255, np.uint8)
    canvas[label_w:, label_w:] = heat
    colours = index_to_rgb(np.arange(n))[:, ::-1]
    for c in range(n):
        y = label_w + c * cell_px
        canvas[y : y + cell_px, label_w - 10 : label_w] = colours[c]
        canvas[label_w - 10 : label_w, y : y + cell_px] = colours[c]
        cv2.putText(
            canvas, NAMES[c][:12], (2, y + cell_px - 7), cv2.FONT_HERSHEY_PLAIN, 0.8, (0, 0, 0), 1
        )
        if norm[c, c] > 0:
            cv2.putText(
                canvas,
                f"{round(norm[c, c] * 100)}",
                (y + 2, label_w + c * cell_px + cell_px - 7),
                cv2.FONT_HERSHEY_PLAIN,
                0.7,
                (255, 255, 255),
                1,
            )
    cv2.putText(
        canvas,
        "rows: truth, columns: prediction",
        (label_w, 20),
        cv2.FONT_HERSHEY_PLAIN,
        1.0,
        (0, 0, 0),
        1,
    )
    if not cv2.imwrite(path, canvas):
        raise OSError(f"{path}: could not write the confusion matrix")
