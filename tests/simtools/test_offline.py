"""``companion plan`` and the offline flights over the default worlds (issue 11)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from companion.cli import main
from companion.core.sitemap import load_world
from companion.planning.planner import PlannerConfig, RecoveryConfig
from mission.model import parse_mission
from simtools.cli import default_worlds
from simtools.offline import evaluate, mission_obstacles, prepare_site

# Three start/goal pairs per default world (world metres), across the site.
PAIRS = {
    "baxall": [((10, 10), (150, 150)), ((150, 10), (20, 140)), ((80, 5), (80, 155))],
    "singapore": [((20, 20), (300, 330)), ((380, 20), (40, 300)), ((200, 10), (200, 330))],
}
STUCK_S = PlannerConfig().recovery.stuck_after_s


def _world(name: str) -> Path:
    return next(w for w in default_worlds() if w.name == name)


def test_plan_prints_the_bound_and_the_avoided_share(tmp_path: Path, capsys) -> None:
    rc = main(
        [
            "plan",
            "--world",
            str(_world("baxall")),
            "--start",
            "10,10",
            "--goal",
            "40,60",
            "--planner",
            "hierarchical",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert re.fullmatch(r"flight_m=[\d.]+ unreliable_m=[\d.]+ reached=(true|false)", lines[-1])
    assert lines[-1].endswith("reached=true")
    text = "\n".join(lines)
    assert re.search(r"^bound: flight_m=[\d.]+ unreliable_m=[\d.]+ ", text, re.M)
    assert re.search(r"^dwa: flight_m=[\d.]+ unreliable_m=[\d.]+ .*flown in this run", text, re.M)
    assert re.search(r"^avoided=(-?[\d.]+|nan) ", text, re.M)
    assert (tmp_path / "trajectory.csv").exists() and (tmp_path / "plan.png").exists()
    # The bound at the planner's own k (20) beside the k = 10.
    assert re.search(
        r"^bound at the planner's k=20: flight_m=[\d.]+ unreliable_m=[\d.]+ ", text, re.M
    )


def test_plan_local_recovery_flies_no_global_path(monkeypatch, tmp_path: Path) -> None:
    from companion.planning import planner as planner_mod

    kinds = []
    real = planner_mod.plan_path

    def spy(*args, **kwargs):
        kinds.append(args[3].cost_weight)
        return real(*args, **kwargs)

    monkeypatch.setattr(planner_mod, "plan_path", spy)
    args = ["plan", "--world", str(_world("baxall")), "--start", "10,10", "--goal", "40,60"]
    args += ["--planner", "semantic-dwa", "--local-recovery", "--out", str(tmp_path)]
    assert main(args) == 0
    # Only the dwa baseline (k = 0) may plan a path; semantic-dwa (k = 20) never does.
    assert all(k == 0.0 for k in kinds), kinds


def test_mission_geofence_and_no_fly_become_obstacles() -> None:
    world = load_world(_world("baxall"))
    mission = parse_mission(
        "name: x\ngoal: [10, 10]\n"
        "geofence: {polygon: [[-5, -5], [-5, 100], [100, 100], [100, -5]]}\n"
        "no_fly: [[[20, 20], [20, 40], [40, 40], [40, 20]]]\n"
    )
    static = mission_obstacles(world, mission, home_ne_m=(10.0, 10.0))
    site = prepare_site(world, "default", static_obstacles=static)
    i, j, _ = site.pmap.grid.cells(np.array([40.0, 150.0, 20.0]), np.array([40.0, 150.0, 20.0]))
    assert site.pmap.obstacles[i[0], j[0]]  # inside the no-fly zone (home-relative 30, 30)
    assert site.pmap.obstacles[i[1], j[1]]  # outside the geofence
    assert not site.pmap.obstacles[i[2], j[2]]


@pytest.mark.slow
@pytest.mark.parametrize("world", sorted(PAIRS))
def test_no_flight_on_a_default_world_stalls(world: str) -> None:
    site = prepare_site(load_world(_world(world)), "default")
    alone = PlannerConfig(recovery=RecoveryConfig(global_path=False))
    for start, goal in PAIRS[world]:
        dwa = None
        for kind in ("dwa", "semantic-dwa", "hierarchical", "semantic-dwa-alone"):
            if kind == "semantic-dwa-alone":  # no global search anywhere
                report = evaluate(site, start, goal, "semantic-dwa", 400.0, dwa=dwa, config=alone)
            else:
                report = evaluate(site, start, goal, kind, max_time_s=400.0, dwa=dwa)
            dwa, f = report.dwa, report.flight
            where = (world, start, goal, kind)
            assert f.reached, where
            # A hover never outlasts the stuck detector (and the spin that follows).
            assert f.longest_hover_s < STUCK_S + 2.0, (where, f.longest_hover_s)
            assert f.flight_m < 1.5 * report.straight_m, (where, f.flight_m)
