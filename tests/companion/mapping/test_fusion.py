"""Fusion of segmented keyframes into per-cell evidence, and the rolling window."""

import math
from dataclasses import replace

import numpy as np
import numpy.typing as npt
import pytest

from companion.core.camera_model import CameraModel, Pose
from companion.core.grid import GridSpec
from companion.mapping.config import CostMapConfig
from companion.mapping.costs import CostProfile, get_profile
from companion.mapping.fusion import CostMap, empty_costmap, integrate, recentre
from companion.mapping.inflation import to_planning_map
from companion.mapping.static import static_layer
from sitl_mock.render import render
from tests.worlds import flat_world

PATCH = ("water", 30.0, 34.0, 10.0, 16.0)
POSES = [
    Pose(32.0, 13.0, -20.0),
    Pose(28.0, 18.0, -25.0, roll_rad=0.05, pitch_rad=-0.04, yaw_rad=math.radians(37)),
    Pose(36.0, 9.0, -18.0, roll_rad=-0.06, pitch_rad=0.05, yaw_rad=math.radians(-120)),
]


@pytest.mark.parametrize("pose", POSES)
@pytest.mark.parametrize("mount_pitch_deg", [0.0, 15.0])
def test_rendered_patch_marks_the_right_cells(pose: Pose, mount_pitch_deg: float) -> None:
    world = flat_world(patches=(PATCH,))
    camera = CameraModel(640, 480, math.radians(70), math.radians(mount_pitch_deg))
    frame = render(world, pose, camera)
    grid = GridSpec(0.0, 0.0, 0.5, 100, 100)
    cfg = CostMapConfig(pixel_stride=2)
    cmap = integrate(
        empty_costmap(grid), frame.labels, pose, camera, get_profile("default"), cfg, time_s=0.0
    )
    seen = cmap.weight > 0
    marked = seen & (cmap.cost_sum / np.maximum(cmap.weight, 1e-9) > 0.5)
    n, e = grid.centre(np.arange(100)[:, None], np.arange(100)[None, :])
    _, n0, n1, e0, e1 = PATCH
    truth = (n >= n0) & (n < n1) & (e >= e0) & (e < e1)
    near = (n >= n0 - 0.5) & (n < n1 + 0.5) & (e >= e0 - 0.5) & (e < e1 + 0.5)
    assert marked.sum() > 0.8 * (truth & seen).sum()
    assert not (marked & ~near).any(), "marked cells more than one cell from the patch"
    assert (truth & seen & ~marked).sum() <= 2


# Hand-worked fusion. A nadir camera 15 m above cell (20, 20) sees about 21 m x 16 m
# of ground, so with a frame of one class every cell near the centre sees only that
# class: the frame's mean for the cell is that class's cost, whatever the pixel count.
# The costs are this test's own (not the default table): water 0.8, grass 0.2, roof 0.6
# (roof flagged as an obstacle class).
HAND = CostProfile.from_names("hand", {"water": 0.8, "grass": 0.2, "roof": 0.6}, obstacle=("roof",))
CENTRE = (20, 20)
WATER, GRASS, ROOF = 5, 3, 9  # SDD class indices (rows of its class_dict.csv)


def _frame(label: int) -> npt.NDArray[np.uint8]:
    return np.full((120, 160), label, np.uint8)


def _fuse(frames: list[tuple[int, float]], cfg: CostMapConfig) -> CostMap:
    cmap = empty_costmap(GridSpec(0.0, 0.0, 1.0, 40, 40))
    for label, t in frames:
        cmap = integrate(
            cmap,
            _frame(label),
            Pose(20.0, 20.0, -15.0),
            CameraModel(160, 120, mount_pitch_rad=0.0),
            HAND,
            cfg,
            t,
        )
    return cmap


def test_two_observations_of_a_cell_fuse_to_the_hand_worked_decaying_mean() -> None:
    cfg = CostMapConfig(
        prior_cost=0.3, prior_weight=0.75, half_life_s=10.0, inflation_m=0.0, unseen_cost="prior"
    )
    before = empty_costmap(GridSpec(0.0, 0.0, 1.0, 40, 40))
    first = integrate(
        before,
        _frame(WATER),
        Pose(20.0, 20.0, -15.0),
        CameraModel(160, 120, mount_pitch_rad=0.0),
        HAND,
        cfg,
        0.0,
    )
    assert before.weight.sum() == 0 and before.frames == 0  # the input is untouched
    # Water at t = 0 s, grass at t = 20 s: two half-lives, so the water's weight is
    # 0.5**2 = 0.25 and the grass's 1 (one observation per cell per frame):
    #   weight   = 0.25 + 1               = 1.25
    #   cost_sum = 0.25 * 0.8 + 1 * 0.2   = 0.4     (mean 0.4 / 1.25 = 0.32)
    # The planning map adds the prior (cost 0.3, worth 0.75 of an observation):
    #   cost     = (0.4 + 0.3 * 0.75) / (1.25 + 0.75) = 0.625 / 2 = 0.3125
    # and an unseen cell holds the prior, 0.3.
    second = _fuse([(WATER, 0.0), (GRASS, 20.0)], cfg)
    assert first.weight[CENTRE] == pytest.approx(1.0)
    assert first.cost_sum[CENTRE] == pytest.approx(0.8)
    assert second.weight[CENTRE] == pytest.approx(1.25, rel=1e-6)
    assert second.cost_sum[CENTRE] == pytest.approx(0.4, rel=1e-6)
    assert (second.time_s, second.frames) == (20.0, 2)
    pm = to_planning_map(second, HAND, cfg)
    assert pm.cost[CENTRE] == pytest.approx(0.3125, rel=1e-6)
    assert pm.cost[0, 0] == pytest.approx(0.3)  # 20 m from the centre: never seen
    with pytest.raises(ValueError):
        second.cost_sum[0, 0] = 1.0


def test_a_cell_is_an_obstacle_while_most_of_its_decayed_weight_says_so() -> None:
    cfg = CostMapConfig(half_life_s=10.0, inflation_m=0.0)
    # Roof (an obstacle class) at 0 s and 10 s, grass at 10 s, grass again at 20 s:
    #                 obstacle_sum               weight                     > weight / 2?
    #   roof  @ 0 s   1                          1
    #   roof  @ 10 s  1 * 0.5 + 1   = 1.5        1 * 0.5 + 1   = 1.5
    #   grass @ 10 s  1.5 * 1 + 0   = 1.5        1.5 * 1 + 1   = 2.5        1.5 > 1.25: yes
    #   grass @ 20 s  1.5 * 0.5 + 0 = 0.75       2.5 * 0.5 + 1 = 2.25       0.75 > 1.125: no
    three = _fuse([(ROOF, 0.0), (ROOF, 10.0), (GRASS, 10.0)], cfg)
    assert three.obstacle_sum[CENTRE] == pytest.approx(1.5, rel=1e-6)
    assert three.weight[CENTRE] == pytest.approx(2.5, rel=1e-6)
    assert to_planning_map(three, HAND, cfg).obstacles[CENTRE]
    four = _fuse([(ROOF, 0.0), (ROOF, 10.0), (GRASS, 10.0), (GRASS, 20.0)], cfg)
    assert four.obstacle_sum[CENTRE] == pytest.approx(0.75, rel=1e-6)
    assert four.weight[CENTRE] == pytest.approx(2.25, rel=1e-6)
    assert not to_planning_map(four, HAND, cfg).obstacles[CENTRE]


def test_rolling_window_keeps_evidence_in_its_world_cells() -> None:
    grid = GridSpec(0.0, 0.0, 1.0, 40, 40)
    camera = CameraModel(160, 120, mount_pitch_rad=0.0)
    cfg = CostMapConfig(pixel_stride=4)
    prof = get_profile("default")
    water = np.full((120, 160), 5, np.uint8)
    m1 = integrate(empty_costmap(grid), water, Pose(20.0, 20.0, -10.0), camera, prof, cfg, 0.0)
    assert recentre(m1, (20.0, 20.0), 5.0) is m1  # well inside: nothing moves
    fence = [(-100, -100), (-100, 100), (100, 100), (100, -100)]
    m2 = recentre(m1, (37.3, 21.0), 5.0, static=lambda g: static_layer(g, fence))
    assert m2.grid.origin_north_m == 17.0 and m2.grid.origin_east_m == 1.0
    n, e = np.broadcast_arrays(*grid.centre(np.arange(40)[:, None], np.arange(40)[None, :]))
    i2, j2, inside = m2.grid.cells(n, e)
    both = inside & (m1.weight > 0)
    assert both.any()
    assert np.array_equal(m2.weight[i2[both], j2[both]], m1.weight[both])
    assert np.array_equal(m2.cost_sum[i2[both], j2[both]], m1.cost_sum[both])
    assert m2.weight[-17:, :].sum() == 0  # entered the window: no evidence yet
    assert not m2.static_obstacles.any()
    assert m1.grid.origin_north_m == 0.0  # input untouched


def test_unseen_ground_is_priced_at_the_running_mean_of_what_was_seen() -> None:
    # One frame of water (cost 0.8 in HAND) over the footprint around (20, 20): n cells
    # seen, each with observed mean 0.8. With the base rate 0.3 worth 100 cells, the
    # unseen price is (0.8 n + 0.3 * 100) / (n + 100); a seen cell, with the price worth
    # 0.5 of an observation: (0.8 + 0.5 price) / 1.5.
    cfg = CostMapConfig(prior_cost=0.3, prior_weight=0.5, seen_mean_cells=100.0, inflation_m=0.0)
    cmap = _fuse([(WATER, 0.0)], cfg)
    n = int((cmap.weight > 0).sum())
    assert 50 < n < 1600  # the footprint, not the whole grid
    price = (0.8 * n + 0.3 * 100) / (n + 100)
    pm = to_planning_map(cmap, HAND, cfg)
    assert pm.unseen_cost == pytest.approx(price, rel=1e-6)
    assert pm.cost[0, 0] == pytest.approx(price, rel=1e-6)
    assert pm.cost[CENTRE] == pytest.approx((0.8 + 0.5 * price) / 1.5, rel=1e-6)
    assert pm.seen is not None and pm.seen[CENTRE] and not pm.seen[0, 0]
    flat = to_planning_map(cmap, HAND, replace(cfg, unseen_cost="prior"))
    assert flat.cost[0, 0] == pytest.approx(0.3)
    # Nothing seen yet: the base rate.
    empty = to_planning_map(empty_costmap(cmap.grid), HAND, cfg)
    assert empty.unseen_cost == pytest.approx(0.3)
