"""Worlds built in memory for tests."""

from __future__ import annotations

import numpy as np

from companion.core.sitemap import DriftParams, World
from companion.core.taxonomy import INDEX, PALETTE_RGB


def flat_world(
    size_px: int = 200,
    mpp: float = 0.25,
    base: str = "grass",
    patches: tuple[tuple[str, float, float, float, float], ...] = (),
) -> World:
    """``patches``: (class, north_min, north_max, east_min, east_max) in metres."""
    labels = np.full((size_px, size_px), INDEX[base], np.uint8)
    for name, n0, n1, e0, e1 in patches:
        r0, r1 = round(size_px - n1 / mpp), round(size_px - n0 / mpp)
        c0, c1 = round(e0 / mpp), round(e1 / mpp)
        labels[r0:r1, c0:c1] = INDEX[name]
    rng = np.random.default_rng(0)
    ortho = np.clip(
        PALETTE_RGB[labels].astype(np.int16) + rng.integers(-20, 20, (*labels.shape, 3)), 0, 255
    ).astype(np.uint8)
    return World(
        "test",
        mpp,
        0.0,
        0.0,
        0.0,
        frozenset({INDEX["water"]}),
        40.0,
        0.0,
        DriftParams(),
        labels,
        ortho,
        np.zeros(labels.shape, np.float32),
    )
