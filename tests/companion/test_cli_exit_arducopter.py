"""``companion run`` against the real ArduCopter SITL (``../shared/sitl/``, default
parameters) ends with its documented exit code: 0 done, 4 aborted by a failsafe, 2
refused mission file; never a signal.

Before the fix, an abort against it (a video file as the camera) ended with "FATAL:
exception not rethrown" (SIGABRT, exit 134). The ArduCopter is started by the
harness the whole-mission flights use (``simtools.arducopter``).
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from simtools.arducopter import BINARY, arducopter
from tests.companion.test_cli_exit import FAR, assert_exited, companion_run, looping_video

pytestmark = [pytest.mark.integration, pytest.mark.slow]

needs_arducopter = pytest.mark.skipif(
    not BINARY.is_file(),
    reason=f"no ArduCopter SITL binary at {BINARY} (shared/ beside the clone)",
)

# 150 m north; the SITL battery falls about 1 % every 5 s in flight, so the
# companion's low-battery failsafe at 94.9 % sends it home in the transit.
VERY_FAR = FAR.replace("goal: [50, 0]", "goal: [150, 0]")
LOW_BATTERY_CONFIG = "failsafe:\n  low_battery_pct: 94.9\n"


@pytest.fixture
async def exit_arducopter(tmp_path: Path) -> AsyncIterator[str]:
    """A fresh ArduCopter SITL (``simtools.arducopter``: wiped parameters, real time, a
    free instance); yields the companion's ``--connect`` URL. It needs 30-40 s before
    it can arm; the companion waits."""
    async with arducopter(tmp_path / "sitl") as sitl:
        yield f"tcpout://127.0.0.1:{sitl.ports.serial0}"


# A mission that ends done exits 0 against ArduCopter in the flights of
# tests/simtools/test_arducopter_flights.py (each asserts the exit code).


@needs_arducopter
async def test_a_mission_aborted_by_a_failsafe_exits_4(
    tmp_path: Path, exit_arducopter: str
) -> None:
    config = tmp_path / "low-battery.yaml"
    config.write_text(LOW_BATTERY_CONFIG)
    video = str(looping_video(tmp_path / "loop.avi"))
    done = await asyncio.to_thread(
        companion_run, tmp_path, VERY_FAR, exit_arducopter, video, "--config", str(config)
    )
    assert_exited(done, 4)
    assert done.stdout.splitlines()[-1].startswith("mission=aborted")
    assert "transit -> failsafe (low battery" in done.stderr, done.stderr[-3000:]
    # The camera task reopened the 1-s file in flight; every source was closed.
    opened = done.stderr.count(f"{video}: opened, paced")
    assert opened >= 3 and done.stderr.count(f"{video}: closed") == opened


@needs_arducopter
async def test_a_refused_mission_file_exits_2(tmp_path: Path, exit_arducopter: str) -> None:
    bad = "name: bad\ngoal: [12, 0]\nplanner: astar-magic\n"
    done = await asyncio.to_thread(companion_run, tmp_path, bad, exit_arducopter, "0")
    assert_exited(done, 2)
    assert "planner: " in done.stderr
    assert done.stdout == ""
