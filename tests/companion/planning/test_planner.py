import numpy as np
import pytest

from companion.planning import planner as planner_mod
from companion.planning.dwa import DwaState
from companion.planning.planner import PlannerConfig, PlannerInputs, PlannerState, step
from simtools.simulate import fly
from tests.companion.planning.helpers import make_map


def test_offline_flight_repeats_exactly():
    pmap = make_map(100.0, 0.5, high=(slice(80, 120), slice(0, 130)))
    runs = [
        fly(
            pmap,
            pmap.cost > 0.5,
            (10.0, 40.0),
            (90.0, 40.0),
            PlannerConfig(kind="hierarchical"),
            max_time_s=60,
        )
        for _ in range(2)
    ]
    assert np.array_equal(runs[0].positions_ne_m, runs[1].positions_ne_m)


def test_budget_times_the_local_planner_only(monkeypatch: pytest.MonkeyPatch):
    now = [0.0]

    def clock() -> float:
        now[0] += 0.001
        return now[0]

    real_plan_path = planner_mod.plan_path

    def slow_plan_path(*args, **kwargs):  # a replan that takes 5 s of the fake clock
        now[0] += 5.0
        return real_plan_path(*args, **kwargs)

    monkeypatch.setattr(planner_mod, "plan_path", slow_plan_path)
    cfg = PlannerConfig(kind="hierarchical", deadline_s=0.05)
    inputs = PlannerInputs(DwaState(10, 10, 0.0, 1.0), make_map(60.0, 1.0), (50, 50), 0.0)
    out = step(PlannerState(), inputs, cfg, clock=clock)
    assert out.replanned and out.global_s >= 5.0
    assert out.cycle_s < 0.01
    assert out.state.samples is not None and out.state.samples >= cfg.dwa.samples
