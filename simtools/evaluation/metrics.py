"""Scoring of one flight and of sets of flights: pure functions of arrays.

Distances are metres along the true track; a segment counts as unreliable when
its end point lies on unreliable ground (as :func:`simtools.demo.truth_distances`
and :func:`simtools.simulate.path_lengths`). Localisation error is the horizontal
distance between the estimate and the truth at each recorded instant.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from companion.core.grid import GridSpec

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class TrackScore:
    """``flight_m``/``unreliable_m``: metres flown (truth), in all and over unreliable
    ground; ``rms_error_m``/``final_error_m``: horizontal estimate-minus-truth error,
    metres, root mean square over the recorded instants and at the last one;
    ``duration_s``: seconds from the first to the last instant."""

    flight_m: float
    unreliable_m: float
    rms_error_m: float
    final_error_m: float
    duration_s: float


def score_track(
    times_s: Array,
    true_ne_m: Array,
    est_ne_m: Array,
    unreliable: npt.NDArray[np.bool_],
) -> TrackScore:
    """Score a track: ``times_s`` (N,), ``true_ne_m``/``est_ne_m`` (N, 2) north/east
    metres, ``unreliable`` (N,) whether each true point lies on unreliable ground."""
    n = len(times_s)
    for name, arr, shape in (
        ("true_ne_m", true_ne_m, (n, 2)),
        ("est_ne_m", est_ne_m, (n, 2)),
        ("unreliable", unreliable, (n,)),
    ):
        if arr.shape != shape:
            raise ValueError(f"score_track.{name}: shape {arr.shape}, expected {shape}")
    if n == 0:
        raise ValueError("score_track.times_s: empty track")
    seg = np.hypot(*np.diff(true_ne_m, axis=0).T)
    error = np.hypot(*(est_ne_m - true_ne_m).T)
    return TrackScore(
        float(seg.sum()),
        float(seg[unreliable[1:]].sum()),
        float(math.sqrt(float(np.mean(error**2)))),
        float(error[-1]),
        float(times_s[-1] - times_s[0]),
    )


def corridor_mask(grid: GridSpec, track_ne_m: Array, radius_m: float) -> npt.NDArray[np.bool_]:
    """Cells of ``grid`` whose centre lies within ``radius_m`` metres of the track
    (``track_ne_m`` (N, 2) metres, its points closer together than a cell; points off
    the grid are ignored)."""
    i, j, inside = grid.cells(track_ne_m[:, 0], track_ne_m[:, 1])
    on_track = np.ones((grid.rows, grid.cols), np.uint8)
    on_track[i[inside], j[inside]] = 0
    if on_track.all():
        return np.zeros((grid.rows, grid.cols), bool)
    dist = cv2.distanceTransform(on_track, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return np.asarray(dist * grid.resolution_m <= radius_m, bool)


def map_error(
    estimated_cost: npt.NDArray[np.floating],
    true_cost: npt.NDArray[np.floating],
    mask: npt.NDArray[np.bool_],
) -> float:
    """Mean absolute cost difference (0..1) over the cells of ``mask``; nan if none."""
    if not mask.any():
        return math.nan
    diff = np.abs(estimated_cost.astype(np.float64) - true_cost.astype(np.float64))
    return float(diff[mask].mean())


@dataclass(frozen=True)
class Interval:
    """Mean of a sample with a two-sided ``level`` bootstrap percentile interval and the
    sample's standard deviation (spread)."""

    mean: float
    low: float
    high: float
    std: float
    n: int
    level: float = 0.95


def bootstrap_mean(
    values: Sequence[float], seed: int = 0, resamples: int = 2000, level: float = 0.95
) -> Interval:
    """Seeded percentile bootstrap of the mean (nan values dropped; nan when none left)."""
    x = np.asarray([v for v in values if not math.isnan(v)], np.float64)
    if len(x) == 0:
        return Interval(math.nan, math.nan, math.nan, math.nan, 0, level)
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, len(x), (resamples, len(x)))].mean(axis=1)
    tail = (1.0 - level) / 2.0
    low, high = np.quantile(means, [tail, 1.0 - tail])
    std = float(x.std(ddof=1)) if len(x) > 1 else 0.0
    return Interval(float(x.mean()), float(low), float(high), std, len(x), level)


def pareto_front(points: Sequence[tuple[float, float]]) -> list[bool]:
    """For each (a, b) point, lower better in both: whether no other point is at least as
    good in both and strictly better in one."""
    out = []
    for i, (a, b) in enumerate(points):
        dominated = any(
            (a2 <= a and b2 <= b and (a2 < a or b2 < b))
            for j, (a2, b2) in enumerate(points)
            if j != i
        )
        out.append(not dominated)
    return out
