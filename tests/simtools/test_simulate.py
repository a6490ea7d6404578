"""The offline simulator (simtools/simulate.py) flies the app's own step: an altitude
error is corrected by the app's altitude hold (its sign was inverted here once:
starting 0.5 m low, the vehicle ended metres off instead of at the altitude)."""

from __future__ import annotations

import itertools

import pytest

from companion.planning.planner import PlannerConfig
from simtools.simulate import fly
from tests.companion.planning.helpers import make_map


def test_an_altitude_error_is_corrected() -> None:
    """0.5 m low at 20 m. The hold is 0.8 /s per metre of error; with the mock's 0.15 s
    velocity lag the loop is 0.15 s^2 + s + 0.8 = 0 (both roots real: -0.93 and -5.74
    /s), so it climbs without overshoot and is within 0.5 x 1.19 x e^(-0.93 x 5) =
    0.006 m after 5 s in theory; 0.05 m allows for the 10 Hz hold and the jerk limit.
    An inverted sign would end metres low instead."""
    pmap = make_map(60.0, 0.5, base_cost=0.1)
    cfg = PlannerConfig(kind="dwa")
    f = fly(
        pmap, pmap.cost > 0.5, (10.0, 10.0), (50.0, 50.0), cfg, 20.0, 5.0, start_altitude_m=19.5
    )
    assert f.altitude_m[0] == pytest.approx(19.5)
    assert f.duration_s == pytest.approx(5.0, abs=0.11)  # not at the goal yet
    assert abs(f.altitude_m[-1] - 20.0) < 0.05
    assert max(f.altitude_m) < 20.0 + 1e-3  # no overshoot
    assert all(b >= a - 1e-9 for a, b in itertools.pairwise(f.altitude_m))  # climbing only


def test_an_altitude_held_from_the_start_stays_held() -> None:
    pmap = make_map(60.0, 0.5, base_cost=0.1)
    f = fly(pmap, pmap.cost > 0.5, (10.0, 10.0), (50.0, 50.0), PlannerConfig(kind="dwa"), 20.0, 3.0)
    assert max(abs(a - 20.0) for a in f.altitude_m) < 1e-9
