"""The main job, end to end: ``companion demo`` as a user runs it."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_companion_demo_flies_the_crossing_and_reports(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    done = subprocess.run(
        [sys.executable, "-m", "companion", "demo", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=420,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    last = done.stdout.strip().splitlines()[-1]
    m = re.fullmatch(r"reached=true flight_m=(\S+) unreliable_m=(\S+) keyframes=(\d+)/(\d+)", last)
    assert m, last
    flight_m, unreliable_m = float(m.group(1)), float(m.group(2))
    keyframes, frames = int(m.group(3)), int(m.group(4))
    # Home (0, 0) to the goal (135, 135): at least the straight line, 190.9 m.
    assert 190.0 < flight_m < 1.5 * 190.9
    # The roads cross the whole site, so some unreliable ground must be crossed; the
    # straight line crosses about 20 m of it and the semantic planner keeps well under.
    assert 2.0 < unreliable_m < 30.0
    assert 0 < keyframes < frames
    for name in ("flight.mcap", "truth.csv", "report.png", "summary.md"):
        assert (out / name).stat().st_size > 0, name
    # Only what the user needs on stdout: no MAVSDK debug or info line.
    assert not re.search(r"\|\s*(Debug|Info)\s*\]", done.stdout + done.stderr)
