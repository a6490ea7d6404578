"""The keyframe gate's training label, defined on the map."""

from __future__ import annotations

import numpy as np

from companion.core.camera_model import CameraModel, Pose
from companion.core.grid import GridSpec
from companion.mapping.config import CostMapConfig
from companion.mapping.costs import get_profile
from companion.mapping.fusion import empty_costmap
from companion.mapping.keyframe_label import LabelRule, keyframe_label


def test_label_rule_new_ground_is_a_keyframe_the_same_view_again_is_not() -> None:
    profile = get_profile("default")
    config = CostMapConfig(half_life_s=None)
    cmap = empty_costmap(GridSpec.covering(0.0, 0.0, 100.0, 100.0, 1.0))
    camera = CameraModel(160, 120, mount_pitch_rad=0.0)
    labels = np.full((120, 160), 1, np.uint8)  # paved area: far from the 0.5 prior
    pose = Pose(50.0, 50.0, -20.0)
    rule = LabelRule()
    first, cmap = keyframe_label(cmap, labels, pose, camera, profile, config, 0.0, rule)
    again, same = keyframe_label(cmap, labels, pose, camera, profile, config, 0.5, rule)
    assert first and not again
    assert same is cmap  # a frame that is not a keyframe leaves the map alone
    moved, _ = keyframe_label(
        cmap, labels, Pose(50.0, 80.0, -20.0), camera, profile, config, 1.0, rule
    )
    assert moved
