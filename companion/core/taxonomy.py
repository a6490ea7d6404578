"""The 23-class taxonomy of the TU Graz Semantic Drone Dataset (SDD).

Index = row of the dataset's class_dict.csv. The dataset's 24th colour,
``conflicting`` (255, 0, 0), never occurs in the data and maps to 0
(unlabeled), so models have 23 classes, 0..22, as in the paper.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True)
class SemanticClass:
    index: int
    name: str
    rgb: tuple[int, int, int]


CLASSES: tuple[SemanticClass, ...] = tuple(
    SemanticClass(i, name, rgb)
    for i, (name, rgb) in enumerate(
        [
            ("unlabeled", (0, 0, 0)),
            ("paved-area", (128, 64, 128)),
            ("dirt", (130, 76, 0)),
            ("grass", (0, 102, 0)),
            ("gravel", (112, 103, 87)),
            ("water", (28, 42, 168)),
            ("rocks", (48, 41, 30)),
            ("pool", (0, 50, 89)),
            ("vegetation", (107, 142, 35)),
            ("roof", (70, 70, 70)),
            ("wall", (102, 102, 156)),
            ("window", (254, 228, 12)),
            ("door", (254, 148, 12)),
            ("fence", (190, 153, 153)),
            ("fence-pole", (153, 153, 153)),
            ("person", (255, 22, 96)),
            ("dog", (102, 51, 0)),
            ("car", (9, 143, 150)),
            ("bicycle", (119, 11, 32)),
            ("tree", (51, 51, 0)),
            ("bald-tree", (190, 250, 190)),
            ("ar-marker", (112, 150, 146)),
            ("obstacle", (2, 135, 115)),
        ]
    )
)
NUM_CLASSES = len(CLASSES)
CONFLICTING_RGB = (255, 0, 0)
NAMES: tuple[str, ...] = tuple(c.name for c in CLASSES)
INDEX: dict[str, int] = {c.name: c.index for c in CLASSES}
PALETTE_RGB: npt.NDArray[np.uint8] = np.array([c.rgb for c in CLASSES], dtype=np.uint8)


def class_index(name: str) -> int:
    """Index of a class by name; KeyError lists the names."""
    try:
        return INDEX[name]
    except KeyError:
        raise KeyError(f"unknown class {name!r}; known: {', '.join(NAMES)}") from None


def rgb_to_index(mask_rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    """Colour-coded SDD mask (H, W, 3 RGB) to class indices (H, W).

    ``conflicting`` and any colour not in the table become 0 (unlabeled).
    """
    if mask_rgb.ndim != 3 or mask_rgb.shape[2] != 3:
        raise ValueError(f"mask_rgb: expected (H, W, 3), got {mask_rgb.shape}")
    code = (
        mask_rgb[..., 0].astype(np.int32) << 16
        | mask_rgb[..., 1].astype(np.int32) << 8
        | mask_rgb[..., 2].astype(np.int32)
    )
    keys = (
        PALETTE_RGB[:, 0].astype(np.int32) << 16
        | PALETTE_RGB[:, 1].astype(np.int32) << 8
        | PALETTE_RGB[:, 2].astype(np.int32)
    )
    order = np.argsort(keys)
    sorted_keys = keys[order]
    pos = np.clip(np.searchsorted(sorted_keys, code), 0, len(keys) - 1)
    found = sorted_keys[pos] == code
    return np.where(found, order[pos], 0).astype(np.uint8)


def index_to_rgb(mask: npt.NDArray[np.integer]) -> npt.NDArray[np.uint8]:
    """Class indices (H, W) to the SDD colours (H, W, 3 RGB); out-of-range -> black."""
    safe = np.where((mask >= 0) & (mask < NUM_CLASSES), mask, 0)
    return PALETTE_RGB[safe]
