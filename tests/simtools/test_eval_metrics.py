"""Scoring of evaluation flights against numbers computed by hand (issue 13)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from companion.core.camera_model import CameraModel, Pose
from companion.core.grid import GridSpec
from companion.runtime.config import WEIGHTS_DIR
from simtools.evaluation.lockstep import GatePolicy, footprint_moved_share
from simtools.evaluation.metrics import (
    bootstrap_mean,
    corridor_mask,
    map_error,
    pareto_front,
    score_track,
)
from simtools.evaluation.run import gate_data_config, relative
from simtools.evaluation.suite import spread


def test_a_crafted_track_scores_as_computed_by_hand() -> None:
    # Segments 3-4-5, 0-6 and 3-4-5 triangles: 5 + 6 + 5 = 16 m; the points at index 1
    # and 3 lie on unreliable ground, so the segments ending there (5 m each) count.
    times = np.array([0.0, 1.0, 2.0, 3.0])
    true = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 10.0], [6.0, 14.0]])
    # The estimate is off by 0, 3, 4 and 0 m: RMS sqrt((0 + 9 + 16 + 0) / 4) = 2.5 m.
    est = true + np.array([[0.0, 0.0], [0.0, 3.0], [4.0, 0.0], [0.0, 0.0]])
    bad = np.array([False, True, False, True])
    s = score_track(times, true, est, bad)
    assert s.flight_m == pytest.approx(16.0)
    assert s.unreliable_m == pytest.approx(10.0)
    assert s.rms_error_m == pytest.approx(2.5)
    assert s.final_error_m == pytest.approx(0.0)
    assert s.duration_s == pytest.approx(3.0)


def test_the_first_point_never_counts_as_unreliable_distance() -> None:
    times = np.array([0.0, 1.0])
    true = np.array([[0.0, 0.0], [0.0, 2.0]])
    s = score_track(times, true, true + 1.0, np.array([True, False]))
    assert s.unreliable_m == 0.0
    assert s.rms_error_m == pytest.approx(math.sqrt(2.0))


def test_score_track_names_the_field_with_the_wrong_shape() -> None:
    with pytest.raises(ValueError, match="est_ne_m"):
        score_track(np.zeros(3), np.zeros((3, 2)), np.zeros((2, 2)), np.zeros(3, bool))


def test_map_error_is_the_mean_absolute_difference_over_the_mask() -> None:
    est = np.array([[0.2, 0.9], [0.5, 0.0]])
    true = np.array([[0.0, 1.0], [0.5, 1.0]])
    mask = np.array([[True, True], [False, False]])
    assert map_error(est, true, mask) == pytest.approx((0.2 + 0.1) / 2)
    assert math.isnan(map_error(est, true, np.zeros((2, 2), bool)))


def test_the_corridor_holds_the_cells_within_the_radius_of_the_track() -> None:
    grid = GridSpec(0.0, 0.0, 1.0, 20, 20)  # cell centres at 0.5, 1.5, ...
    track = np.array([[10.5, 0.5 + k * 0.5] for k in range(39)])  # along row 10
    near = corridor_mask(grid, track, 3.0)
    assert near[10].all() and near[7].all() and near[13].all()
    assert not near[6].any() and not near[14].any()


def test_pareto_front_keeps_the_points_nothing_dominates() -> None:
    points = [(10.0, 0.5), (20.0, 0.2), (30.0, 0.3), (10.0, 0.6)]
    assert pareto_front(points) == [True, True, False, False]


def test_the_bootstrap_interval_repeats_for_its_seed_and_brackets_the_mean() -> None:
    values = [1.0, 2.0, 3.0, 4.0, 10.0, math.nan]
    a, b = bootstrap_mean(values, seed=3), bootstrap_mean(values, seed=3)
    assert a == b
    assert a.n == 5 and a.mean == pytest.approx(4.0)
    assert a.low < a.mean < a.high
    assert a.std == pytest.approx(float(np.std([1, 2, 3, 4, 10], ddof=1)))


def test_the_overlap_gate_measures_how_much_of_the_footprint_is_new() -> None:
    camera = CameraModel(mount_pitch_rad=0.0)  # nadir: the footprint by hand below
    here = Pose(0.0, 0.0, -25.0)
    # Footprint from 25 m with a 70 degree lens: 35 m wide (east), 26.3 m long (north).
    assert footprint_moved_share(camera, here, None) == 1.0
    assert footprint_moved_share(camera, here, here) == 0.0
    assert footprint_moved_share(camera, Pose(100.0, 0.0, -25.0), here) == 1.0
    # Half the footprint's length north: the northern half of the 6 sample rows is new.
    half = Pose(26.25 / 2, 0.0, -25.0)
    assert footprint_moved_share(camera, half, here) == pytest.approx(0.5)


def test_gate_policies_refuse_bad_settings_with_the_field() -> None:
    with pytest.raises(ValueError, match="kind"):
        GatePolicy("sometimes")
    with pytest.raises(ValueError, match="every_k"):
        GatePolicy("every-k", every_k=0)
    assert GatePolicy("every-k", every_k=7).label == "every-7"


def test_relative_words_the_sign_of_the_change() -> None:
    assert relative(0.7, 1.0) == "30 % below"
    assert relative(1.03, 1.0) == "3 % above"
    assert relative(1.0, 0.0) == "n/a"


def test_spread_gives_the_mean_and_the_range_over_seeds() -> None:
    assert spread([1.0, 3.0, math.nan], 1) == "2.0 [1.0, 3.0]"
    assert spread([2.5], 2) == "2.50"
    assert spread([math.nan], 2) == "nan"


def test_the_gate_data_config_is_rebuilt_from_every_saved_field() -> None:
    raw = {
        "flights_per_world": 8,
        "frames_per_flight": 12,
        "frame_interval_s": 0.25,
        "altitude_m": [30.0, 35.0],
        "speed_m_s": [1.0, 2.0],
        "seed": 7,
        "rule": {"cost_delta": 0.2, "min_changed_share": 0.4},
        "mount_pitch_deg": 12.5,
    }
    c = gate_data_config(raw)
    assert c.mount_pitch_deg == 12.5
    assert (c.flights_per_world, c.frames_per_flight, c.seed) == (8, 12, 7)
    assert c.frame_interval_s == 0.25
    assert c.altitude_m == (30.0, 35.0) and c.speed_m_s == (1.0, 2.0)
    assert (c.rule.cost_delta, c.rule.min_changed_share) == (0.2, 0.4)
    with pytest.raises(ValueError, match="missing \\['seed'\\]"):
        gate_data_config({k: v for k, v in raw.items() if k != "seed"})


def test_the_shipped_gate_metadata_holds_every_data_config_field() -> None:
    raw = json.loads((WEIGHTS_DIR / "gate.json").read_text())["meta"]["data_config"]
    assert gate_data_config(raw).seed == raw["seed"]
    # The shipped gate was trained looking straight down; its flights are rebuilt so.
    assert gate_data_config(raw).mount_pitch_deg == 0.0
