import csv
import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from companion.core.grid import from_north_up
from companion.core.reliability import SITES
from companion.core.sitemap import load_world, save_world
from companion.core.taxonomy import INDEX
from companion.mapping.costs import get_profile
from simtools.simulate import over_unreliable, path_lengths
from sitl_mock.worldgen import generate
from tests.worlds import flat_world

WORLDS = Path(__file__).resolve().parents[2] / "sitl_mock" / "worlds"


def digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


@pytest.mark.parametrize(("preset", "size"), [("baxall", 160.0), ("singapore", 400.0)])
def test_checked_in_worlds_regenerate_bit_for_bit(tmp_path: Path, preset: str, size: float):
    save_world(generate(preset, 1, size), tmp_path / preset)
    assert digest(tmp_path / preset) == digest(WORLDS / preset)


@pytest.mark.parametrize("preset", ["baxall", "singapore"])
def test_world_and_profile_take_reliability_from_the_one_definition(preset: str):
    site = SITES[preset]
    world = load_world(WORLDS / preset)
    assert world.unreliable_classes == site.unreliable_classes
    assert world.shadow_height_m == site.gps_shadow_min_height_m
    assert world.shadow_radius_m == site.gps_shadow_radius_m
    profile = get_profile(preset)
    assert profile.unreliable_classes == site.unreliable_classes
    assert profile.shadow_radius_m == site.gps_shadow_radius_m


def test_a_world_file_without_reliability_settings_gets_the_papers(tmp_path: Path):
    save_world(flat_world(), tmp_path)
    meta = yaml.safe_load((tmp_path / "world.yaml").read_text())
    del meta["unreliable_classes"], meta["gps_shadow"]
    (tmp_path / "world.yaml").write_text(yaml.safe_dump(meta))
    world = load_world(tmp_path)
    assert world.unreliable_classes == {INDEX[n] for n in ("water", "pool", "paved-area", "car")}
    assert (world.shadow_height_m, world.shadow_radius_m) == (40.0, 0.0)


def test_other_seed_other_world():
    a, b = generate("baxall", 1, 80.0), generate("baxall", 2, 80.0)
    assert not np.array_equal(a.labels, b.labels)


def shares(labels):
    return np.bincount(labels.ravel(), minlength=23) / labels.size


def test_baxall_holds_a_village():
    w = load_world(WORLDS / "baxall")
    s = shares(w.labels)
    for name in (
        "grass",
        "paved-area",
        "car",
        "roof",
        "wall",
        "window",
        "tree",
        "vegetation",
        "fence",
        "water",
        "dirt",
        "gravel",
        "person",
    ):
        assert s[INDEX[name]] > 0, name
    assert s[INDEX["grass"]] > 0.4
    assert 0.04 < s[INDEX["paved-area"]] < 0.25
    assert w.unreliable_classes == {INDEX["paved-area"], INDEX["car"]}
    assert 0.04 < w.unreliable_mask().mean() < 0.3


def test_singapore_holds_a_bay_with_high_rises():
    w = load_world(WORLDS / "singapore")
    s = shares(w.labels)
    assert s[INDEX["water"]] > 0.15
    for name in ("paved-area", "roof", "pool", "grass", "tree"):
        assert s[INDEX[name]] > 0, name
    assert 60.0 <= w.heights_m.max() <= 200.0
    assert all(60.0 <= b.height_m <= 200.0 for b in w.buildings)
    shadow_only = w.shadow_mask() & (w.heights_m == 0)
    assert shadow_only.any(), "GPS shadow reaches beyond the towers"
    assert w.unreliable_mask().mean() > s[INDEX["water"]] + s[INDEX["paved-area"]]


def test_plan_cli_prints_the_scores(tmp_path: Path):
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "companion",
            "plan",
            "--world",
            str(WORLDS / "baxall"),
            "--start",
            "10,10",
            "--goal",
            "60,40",
            "--planner",
            "hierarchical",
            "--cost-profile",
            "baxall",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    last = out.stdout.strip().splitlines()[-1]
    fields = dict(kv.split("=") for kv in last.split())
    assert set(fields) == {"flight_m", "unreliable_m", "reached"}
    assert fields["reached"] == "true"
    assert float(fields["flight_m"]) >= float(np.hypot(50, 30)) - 2.5
    assert (tmp_path / "plan.png").stat().st_size > 1000
    # The printed scores are the trajectory's: its length, and the length of the steps
    # that end on ground the world calls unreliable (looked up here by hand, pixel
    # (row, col) = (H - 1 - floor(north / mpp), floor(east / mpp))).
    with (tmp_path / "trajectory.csv").open() as f:
        rows = list(csv.DictReader(f))
    ne = np.array([(float(r["north_m"]), float(r["east_m"])) for r in rows])
    world = load_world(WORLDS / "baxall")
    h = world.labels.shape[0]
    rr = h - 1 - np.floor(ne[:, 0] / world.metres_per_pixel).astype(int)
    cc = np.floor(ne[:, 1] / world.metres_per_pixel).astype(int)
    bad = world.unreliable_mask()[rr, cc]
    assert [int(r["unreliable"]) for r in rows] == bad.astype(int).tolist()
    seg = np.hypot(*np.diff(ne, axis=0).T)
    # The CSV holds millimetres, the printed scores decimetres.
    assert float(fields["flight_m"]) == pytest.approx(seg.sum(), abs=0.06)
    assert float(fields["unreliable_m"]) == pytest.approx(seg[bad[1:]].sum(), abs=0.06)
    assert float(fields["unreliable_m"]) > 0.0  # the route crosses the village road


def test_flight_scores_by_hand_on_a_crafted_path() -> None:
    # 100 m square of grass, a water band (the test world's unreliable class) from
    # north 30 m to 50 m, off-centre so that a north-south flip would move it. The
    # path, in 1 m steps, no point on the band's edges: north along east 25 m to
    # north 40.5, east 10 m inside the band, north again along east 35 m to 99.5.
    world = flat_world(size_px=400, mpp=0.25, patches=(("water", 30, 50, 0, 100),))
    leg_a = [(n + 0.5, 25.0) for n in range(0, 41)]  # 40 steps; 11 end in the band (30.5..40.5)
    leg_b = [(40.5, 25.0 + k) for k in range(1, 11)]  # 10 steps, all in the band
    leg_c = [(n + 0.5, 35.0) for n in range(41, 100)]  # 59 steps; 9 in the band (41.5..49.5)
    path = np.array(leg_a + leg_b + leg_c, dtype=np.float64)
    # Scored as `companion plan` scores a flight: the world's own unreliable mask.
    bad = over_unreliable(world.grid, from_north_up(world.unreliable_mask()), path)
    flight_m, unreliable_m = path_lengths(path, bad)
    assert flight_m == pytest.approx(40 + 10 + 59)
    assert unreliable_m == pytest.approx(11 + 10 + 9)
