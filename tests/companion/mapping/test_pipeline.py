"""One perception step: gate, segment, fuse, and leave the inputs alone."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from companion.core.camera_model import CameraModel, Pose
from companion.core.grid import GridSpec
from companion.core.sitemap import load_world
from companion.mapping.config import CostMapConfig
from companion.mapping.costs import get_profile
from companion.mapping.fusion import empty_costmap
from companion.mapping.pipeline import PerceptionConfig, PerceptionState, perceive
from companion.perception.gate import GateConfig, GateWeights
from companion.perception.segmenter import Segmenter
from sitl_mock.render import render

ROOT = Path(__file__).resolve().parents[3]
CAMERA = CameraModel(384, 256, math.radians(70.0), 0.0)
CONFIG = PerceptionConfig(CAMERA, get_profile("baxall"), CostMapConfig(half_life_s=None))


def start_state() -> PerceptionState:
    return PerceptionState(empty_costmap(GridSpec.covering(0.0, 0.0, 160.0, 160.0, 1.0)))


def test_a_skipped_frame_leaves_the_map_and_a_keyframe_fills_it() -> None:
    world = load_world(ROOT / "sitl_mock" / "worlds" / "baxall")
    pose = Pose(80.0, 80.0, -30.0)
    frame = render(world, pose, CAMERA)
    bgr = np.ascontiguousarray(frame.rgb[..., ::-1])
    config = GateConfig()
    never = GateWeights(config, np.zeros(config.features, np.float32), -10.0)
    always = GateWeights(config, np.zeros(config.features, np.float32), 10.0)
    state = start_state()

    skipped, result = perceive(state, bgr, pose, 0.0, never, lambda b: frame.labels, CONFIG)
    assert not result.keyframe and result.mask is None
    assert skipped.cmap is state.cmap and skipped.frames == 1 and skipped.keyframes == 0

    before = bgr.copy()
    taken, result = perceive(skipped, bgr, pose, 0.5, always, lambda b: frame.labels, CONFIG)
    assert result.keyframe and result.mask is not None and taken.keyframes == 1
    assert taken.keyframe_pooled is not None
    assert np.array_equal(bgr, before) and float(state.cmap.weight.sum()) == 0.0
    seen = taken.cmap.weight > 0
    assert 500 < int(seen.sum()) < 3000  # a 42 m x 28 m footprint at 1 m cells


@pytest.mark.slow
def test_sim_weights_in_the_loop_map_unreliable_ground_where_the_world_has_it() -> None:
    world = load_world(ROOT / "sitl_mock" / "worlds" / "baxall")
    segmenter = Segmenter(ROOT / "companion" / "data" / "weights" / "canh-sim.pt", threads=1)
    gate = GateWeights.load(ROOT / "companion" / "data" / "weights" / "gate.json")
    state = start_state()
    taken = []
    for k in range(12):
        # 9 m steps north under a 28 m deep footprint: each frame overlaps the last by 2/3.
        pose = Pose(30.0 + 9.0 * k, 80.0, -30.0, 0.0, 0.0, 0.0)
        frame = render(world, pose, CAMERA)
        state, result = perceive(
            state,
            np.ascontiguousarray(frame.rgb[..., ::-1]),
            pose,
            0.5 * k,
            gate,
            segmenter,
            CONFIG,
        )
        taken.append(result.keyframe)
    # The first frame has no keyframe before it and must be taken; the gate skips some
    # of the overlapping rest; the map holds exactly the frames the gate took.
    assert taken[0], taken
    assert not all(taken), taken
    assert state.frames == 12
    assert state.keyframes == sum(taken) == state.cmap.frames
    seen = state.cmap.weight > 0
    mapped_cost = state.cmap.cost_sum[seen] / state.cmap.weight[seen]
    # The world's class at each map cell's centre.
    grid = state.cmap.grid
    north_m, east_m = grid.centre(*np.indices((grid.rows, grid.cols)))
    r, c, inside = world.pixel_of(north_m, east_m)
    assert inside.all()
    true_cost = CONFIG.profile.cost_of(world.labels[r, c])[seen]
    # The map made from the network's masks follows the world's true costs.
    assert float(np.corrcoef(mapped_cost, true_cost)[0, 1]) > 0.6
