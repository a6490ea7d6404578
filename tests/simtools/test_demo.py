"""The main job, end to end: a mission flown by MAVSDK against the mock."""

from pathlib import Path

import pytest

from simtools.demo import run_demo

pytestmark = [pytest.mark.integration, pytest.mark.slow]


async def test_demo_flies_a_mission(tmp_path: Path) -> None:
    mission = tmp_path / "short.yaml"
    mission.write_text(
        "name: short\naltitude_m: 6\ncruise_m_s: 3\n"
        "waypoints: [[8, 0]]\ngoal: [8, 8]\ngoal_tolerance_m: 1.0\n"
    )
    result = await run_demo(mission, "px4")
    assert result.reached
    assert result.final_error_m < 1.0
    # Straight legs of 8 m each, stopping inside the 1 m tolerance of each target.
    assert 13.0 < result.flight_m < 18.0
