"""``companion run`` refuses bad input before anything flies: field path, reason, exit code."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

FENCE = "geofence: {polygon: [[0, 0], [0, 50], [50, 50], [50, 0]], max_altitude_m: 30}"


def run_cli(
    tmp_path: Path, mission_text: str, camera: str = "0"
) -> subprocess.CompletedProcess[str]:
    mission = tmp_path / "m.yaml"
    mission.write_text(mission_text)
    # Nothing listens on this port: every refusal must come before connecting.
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "companion",
            "run",
            "--connect",
            "udpin://127.0.0.1:9",
            "--camera",
            camera,
            "--mission",
            str(mission),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )


@pytest.mark.parametrize(
    ("body", "field", "reason"),
    [
        (f"goal: [80, 10]\n{FENCE}", "goal", "outside the geofence"),
        (
            "goal: [20, 20]\nno_fly: [[[10, 10], [10, 30], [30, 30], [30, 10]]]",
            "goal",
            "inside no_fly[0]",
        ),
        ("goal: [20, 20]\nplanner: astar-magic", "planner", "must be one of"),
        ("goal: [20, 20]\naltitude_m: -5", "altitude_m", "greater than or equal to 2"),
        (f"goal: [20, 20]\naltitude_m: 45\n{FENCE}", "altitude_m", "above geofence.max_altitude_m"),
        ("goal: [20, 20]\nend_action: crash", "end_action", "must be one of"),
        ("goal: [20, 20]\nwaypionts: [[1, 1]]", "waypionts", "unknown key"),
    ],
)
def test_a_bad_mission_is_refused_with_its_field(
    tmp_path: Path, body: str, field: str, reason: str
) -> None:
    done = run_cli(tmp_path, f"name: bad\n{body}\n")
    assert done.returncode != 0
    assert done.stdout == ""  # no result line: nothing flew
    assert f"{field}: " in done.stderr and reason in done.stderr, done.stderr


def test_an_unreadable_camera_is_refused_before_connecting(tmp_path: Path) -> None:
    missing = tmp_path / "no-such-video.mp4"
    done = run_cli(tmp_path, "name: ok\ngoal: [20, 20]\n", camera=str(missing))
    assert done.returncode != 0
    assert done.stdout == ""
    assert str(missing) in done.stderr and "cannot open the camera" in done.stderr, done.stderr
    assert "Traceback" not in done.stderr
