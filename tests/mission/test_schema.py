"""The checked-in JSON Schema, the example missions, and the names the model shares
with the companion."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from companion.core.sitemap import load_world
from companion.mapping.costs import PROFILES
from companion.planning.critic_weights import CriticWeights
from companion.runtime.config import FailsafeConfig
from mission.cli import main as mission_main
from mission.cli import schema_text
from mission.model import (
    Mission,
    MissionFailsafe,
    PlannerWeights,
    PointNE,
    load_mission,
    point_in_polygon,
)

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "mission" / "examples"
SCHEMA = ROOT / "mission" / "mission.schema.json"
WORLD_HOME_NE_M = (10.0, 10.0)  # where simtools/demo.py puts the vehicle's home


def test_the_checked_in_schema_is_what_mission_schema_prints(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert mission_main(["schema"]) == 0
    printed = capsys.readouterr().out
    assert printed == schema_text() and printed.endswith("}\n")
    assert SCHEMA.read_text(encoding="utf-8") == printed, (
        "mission/mission.schema.json is out of date: regenerate it with\n"
        "    .venv/bin/python -m mission schema > mission/mission.schema.json"
    )


def test_the_schema_gives_units_enums_and_both_point_forms() -> None:
    schema = json.loads(schema_text())
    props = schema["properties"]
    assert schema["additionalProperties"] is False and schema["required"] == ["name", "goal"]
    assert "metres above home" in props["altitude_m"]["description"]
    assert "m/s" in props["cruise_m_s"]["description"]
    assert props["planner"]["enum"] == ["dwa", "semantic-dwa", "hierarchical"]
    profiles = ["default", "baxall", "singapore", "paper-literal"]
    assert props["cost_profile"]["enum"] == profiles and list(PROFILES) == profiles
    assert props["end_action"]["enum"] == ["land", "rtl", "hold"]
    point = schema["$defs"]["PointNE"]
    kinds = {alt["type"] for alt in point["anyOf"]}
    assert kinds == {"object", "array"}
    assert "oneOf" not in SCHEMA.read_text(encoding="utf-8")  # [a, b] fits both point kinds


def test_the_model_names_what_the_companion_defines() -> None:
    failsafe_fields = {f.name for f in dataclasses.fields(FailsafeConfig)}
    assert set(MissionFailsafe.model_fields) <= failsafe_fields
    critic_fields = {f.name for f in dataclasses.fields(CriticWeights)}
    assert set(PlannerWeights.model_fields) - {"discount_per_s"} <= critic_fields


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.yaml")), ids=lambda p: p.name)
def test_every_example_is_valid(path: Path) -> None:
    m = load_mission(path)
    assert isinstance(m, Mission)  # the targets' order: tests/mission/test_model.py
    assert mission_main(["validate", str(path)]) == 0


@pytest.mark.parametrize("world_name", ["baxall", "singapore"])
def test_each_default_world_has_a_local_example_that_fits_it(world_name: str) -> None:
    """The fence lies inside the world (home at world 10, 10 m), and the straight
    line from home to the goal crosses no tower taller than the flight altitude
    outside the no-fly zones."""
    world = load_world(ROOT / "sitl_mock" / "worlds" / world_name)
    m = load_mission(EXAMPLES / f"{world_name}-crossing.yaml")
    assert m.cost_profile == world_name and m.geofence is not None
    hn, he = WORLD_HOME_NE_M
    for p in m.geofence.polygon:
        assert 0.0 < p.north_m + hn < world.size_north_m
        assert 0.0 < p.east_m + he < world.size_east_m
    assert m.geofence.max_altitude_m >= m.altitude_m
    for t in np.linspace(0.0, 1.0, 400):
        here = PointNE(t * m.goal.north_m, t * m.goal.east_m)
        if any(point_in_polygon(here, zone) for zone in m.no_fly):
            continue
        row, col, inside = world.pixel_of(here.north_m + hn, here.east_m + he)
        assert bool(inside)
        assert float(world.heights_m[row, col]) < m.altitude_m, (t, here)
