import math

import numpy as np
import pytest

from companion.core.camera_model import CameraModel, Pose
from companion.planning.costmap import (
    CostMapConfig,
    GridSpec,
    empty_costmap,
    integrate,
    recentre,
    static_layer,
    to_planning_map,
)
from companion.planning.costs import PROFILES, get_profile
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
    assert not (truth & seen & ~marked).any() or (truth & seen & ~marked).sum() <= 2


def test_fusion_is_a_decaying_mean_and_inputs_are_untouched() -> None:
    grid = GridSpec(0.0, 0.0, 1.0, 40, 40)
    camera = CameraModel(160, 120)
    pose = Pose(20.0, 20.0, -15.0)
    water = np.full((120, 160), 5, np.uint8)
    grass = np.full((120, 160), 3, np.uint8)
    cfg = CostMapConfig(half_life_s=10.0, pixel_stride=4)
    prof = get_profile("default")
    m0 = empty_costmap(grid)
    m1 = integrate(m0, water, pose, camera, prof, cfg, 0.0)
    assert m0.weight.sum() == 0 and m0.frames == 0
    m2 = integrate(m1, grass, pose, camera, prof, cfg, 10.0)
    centre = (20, 20)
    # One water observation decayed to half, one grass observation at full weight.
    expected = (0.5 * 1.0 + 1.0 * 0.1) / 1.5
    assert m2.cost_sum[centre] / m2.weight[centre] == pytest.approx(expected, rel=1e-5)
    pm = to_planning_map(m2, prof, cfg)
    prior_mixed = (m2.cost_sum[centre] + cfg.prior_cost * cfg.prior_weight) / (
        m2.weight[centre] + cfg.prior_weight
    )
    assert pm.cost[centre] == pytest.approx(prior_mixed, rel=1e-5)
    assert pm.cost[0, 0] == pytest.approx(cfg.prior_cost)  # unseen -> prior
    with pytest.raises(ValueError):
        m2.cost_sum[0, 0] = 1.0


def test_static_layer_geofence_no_fly_and_inflation() -> None:
    grid = GridSpec(0.0, 0.0, 1.0, 50, 50)
    fence = [(5, 5), (5, 45), (45, 45), (45, 5)]
    no_fly = ([(20, 20), (20, 30), (30, 30), (30, 20)],)
    static = static_layer(grid, fence, no_fly)
    assert static[0, 0] and static[25, 25] and not static[10, 10]
    pm = to_planning_map(
        empty_costmap(grid, static), get_profile("default"), CostMapConfig(inflation_m=2.0)
    )
    assert pm.obstacles[19, 25] and not pm.obstacles[15, 25]  # 1 m and 5 m from the zone
    assert pm.clearance_m[15, 25] == pytest.approx(5.0, abs=0.6)


def test_profiles() -> None:
    assert set(PROFILES) >= {"default", "baxall", "singapore", "paper-literal"}
    d = get_profile("default").costs
    names = {
        "water": 5,
        "pool": 7,
        "paved": 1,
        "car": 17,
        "window": 11,
        "grass": 3,
        "dirt": 2,
        "gravel": 4,
        "vegetation": 8,
        "marker": 21,
    }
    high = [d[names[k]] for k in ("water", "pool", "paved", "car", "window")]
    low = [d[names[k]] for k in ("grass", "dirt", "gravel", "vegetation")]
    assert min(high) > max(low)
    assert d[names["marker"]] == d.min()
    assert get_profile("paper-literal").costs[22] == 1.0
    assert get_profile("paper-literal").costs[11] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="cost_profile"):
        get_profile("nope")


def test_rolling_window_keeps_evidence_in_its_world_cells() -> None:
    grid = GridSpec(0.0, 0.0, 1.0, 40, 40)
    camera = CameraModel(160, 120)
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
