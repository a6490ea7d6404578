import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.core.sitemap import load_world, save_world
from companion.core.taxonomy import INDEX
from sitl_mock.worldgen import generate

WORLDS = Path(__file__).resolve().parents[2] / "sitl_mock" / "worlds"


def digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


@pytest.mark.parametrize(("preset", "size"), [("baxall", 160.0), ("singapore", 400.0)])
def test_checked_in_worlds_regenerate_bit_for_bit(tmp_path: Path, preset: str, size: float):
    save_world(generate(preset, 1, size), tmp_path / preset)
    assert digest(tmp_path / preset) == digest(WORLDS / preset)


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
    assert 0.0 <= float(fields["unreliable_m"]) <= float(fields["flight_m"])
    assert (tmp_path / "plan.png").stat().st_size > 1000
    assert (tmp_path / "trajectory.csv").read_text().startswith("time_s,north_m,east_m")
