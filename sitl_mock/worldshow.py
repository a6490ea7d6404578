"""``sitl-mock world show``: orthophoto beside colour-coded labels, legend and scale bar."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from companion.core.sitemap import World
from companion.core.taxonomy import CLASSES, PALETTE_RGB


def show(world: World, out: Path, max_side_px: int = 800) -> None:
    scale = min(1.0, max_side_px / max(world.labels.shape))
    size = (int(world.labels.shape[1] * scale), int(world.labels.shape[0] * scale))
    ortho = cv2.resize(world.ortho, size, interpolation=cv2.INTER_AREA)
    labels: npt.NDArray[np.uint8] = cv2.resize(
        world.labels, size, interpolation=cv2.INTER_NEAREST
    ).astype(np.uint8, copy=False)
    coloured = PALETTE_RGB[labels]
    present = [c for c in CLASSES if (world.labels == c.index).any()]
    legend = np.full((size[1], 210, 3), 255, np.uint8)
    for k, c in enumerate(present):
        y = 14 + 20 * k
        cv2.rectangle(legend, (8, y - 10), (24, y + 4), tuple(int(v) for v in c.rgb), -1)
        cv2.putText(
            legend, c.name, (32, y + 2), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA
        )
    img = np.concatenate([ortho, np.full((size[1], 8, 3), 255, np.uint8), coloured, legend], 1)
    metres = 50.0 if world.size_east_m >= 150 else 20.0
    bar = int(metres / world.metres_per_pixel * scale)
    y = size[1] - 16
    cv2.rectangle(img, (12, y - 4), (12 + bar, y + 4), (255, 255, 255), -1)
    cv2.rectangle(img, (12, y - 4), (12 + bar, y + 4), (0, 0, 0), 1)
    cv2.putText(
        img,
        f"{metres:.0f} m",
        (16 + bar, y + 5),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.5,
        (255, 255, 255),
        1,
        cv2.LINE_AA,
    )
    cv2.putText(
        img,
        f"{world.name} (N up)",
        (12, 22),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.6,
        (255, 255, 255),
        2,
        cv2.LINE_AA,
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
