"""The keyframe gate's training label (Canh et al., section III-A): was a frame worth segmenting?

What segmenting a frame is worth to the planner depends on what the cost map
already holds, so the rule is defined on the map. Integrate the frame's true
labels into the cost map built from the keyframes so far; the frame is a
keyframe ("yes") when the mean cost of at least ``min_changed_share`` of the
cells it covers moves by more than ``cost_delta``. Unseen cells move from the
prior, so new ground counts. The gate itself (:mod:`companion.perception.gate`)
never sees the map.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from companion.core.camera_model import CameraModel, Pose
from companion.mapping.config import CostMapConfig
from companion.mapping.costs import CostProfile
from companion.mapping.fusion import CostMap, integrate, project_mask


@dataclass(frozen=True)
class LabelRule:
    """``cost_delta``: change of a cell's mean cost that matters; ``min_changed_share``:
    share of the frame's cells that must change for it to be a keyframe."""

    cost_delta: float = 0.1
    min_changed_share: float = 0.25


def mean_cost(cmap: CostMap, config: CostMapConfig) -> npt.NDArray[np.float32]:
    """Per-cell mean cost with the prior blended in (unseen cells hold the prior)."""
    w = config.prior_weight
    return ((cmap.cost_sum + config.prior_cost * w) / (cmap.weight + w)).astype(np.float32)


def changed_share(
    cmap: CostMap,
    labels: npt.NDArray[np.integer],
    pose: Pose,
    camera: CameraModel,
    profile: CostProfile,
    config: CostMapConfig,
    time_s: float,
    rule: LabelRule,
) -> tuple[float, CostMap]:
    """Share of the frame's cells whose mean cost moves by more than ``rule.cost_delta``,
    and the map with the frame integrated."""
    after = integrate(cmap, labels, pose, camera, profile, config, time_s)
    i, j, _ = project_mask(labels, pose, camera, cmap.grid, config)
    covered = np.zeros((cmap.grid.rows, cmap.grid.cols), bool)
    covered[i, j] = True
    if not covered.any():
        return 0.0, after
    moved = np.abs(mean_cost(after, config) - mean_cost(cmap, config)) > rule.cost_delta
    return float(moved[covered].mean()), after


def keyframe_label(
    cmap: CostMap,
    labels: npt.NDArray[np.integer],
    pose: Pose,
    camera: CameraModel,
    profile: CostProfile,
    config: CostMapConfig,
    time_s: float,
    rule: LabelRule,
) -> tuple[bool, CostMap]:
    """Whether the frame is worth segmenting, and the map to carry on with: the map with
    the frame integrated when it is a keyframe, the map unchanged when not."""
    share, after = changed_share(cmap, labels, pose, camera, profile, config, time_s, rule)
    if share >= rule.min_changed_share:
        return True, after
    return False, cmap
