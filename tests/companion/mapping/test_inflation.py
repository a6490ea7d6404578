"""The static layer and obstacle inflation into a planning map."""

import pytest

from companion.core.grid import GridSpec
from companion.mapping.config import CostMapConfig
from companion.mapping.costs import get_profile
from companion.mapping.fusion import empty_costmap
from companion.mapping.inflation import to_planning_map
from companion.mapping.static import static_layer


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
