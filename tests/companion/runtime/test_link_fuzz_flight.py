"""A million fuzzed MAVLink bytes into the companion's link while it flies a mission
(issue 19, fuzzing): no crash, no hang, the mission flown as without them.

The bytes (``simtools.fuzz``: noise, well-formed messages of random content from
another system id, and their mutations) reach the companion's MAVLink socket as
datagrams from the vehicle's side of the relay, paced over the transit.
"""

from __future__ import annotations

import asyncio
import itertools
import math
import time
from pathlib import Path

import pytest

from simtools.demo import FlightHandles
from simtools.fuzz import fuzz_chunks
from tests.companion.runtime.test_flights import OFFBOARD, crossing, fly, truth_track, wait_for_mode

pytestmark = [pytest.mark.integration, pytest.mark.slow]

TOTAL_BYTES = 1_000_000
SPREAD_S = 12.0  # the crossing's transit takes about 20 s


def _inject_all(handles: FlightHandles, chunks: list[bytes], sent: list[int]) -> None:
    start = time.monotonic()
    total = 0
    for chunk in chunks:
        handles.mavlink.inject(chunk)
        total += len(chunk)
        ahead_s = start + SPREAD_S * total / TOTAL_BYTES - time.monotonic()
        if ahead_s > 0:
            time.sleep(ahead_s)  # a worker thread of its own: pacing, not the event loop
    sent.append(total)


async def test_a_mission_is_flown_through_a_million_fuzzed_bytes(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    # Made before the flight: the generator is Python, and this process is the companion's.
    chunks = list(fuzz_chunks(seed=1, total_bytes=TOTAL_BYTES))
    sent: list[int] = []

    async def fuzz(handles: FlightHandles) -> None:
        await wait_for_mode(handles, OFFBOARD, 60.0)
        await asyncio.to_thread(_inject_all, handles, chunks, sent)

    mission = crossing()
    result = await fly(tmp_path, "ardupilot", mission, during=fuzz)
    assert sent == [TOTAL_BYTES], "the fuzz did not finish within the flight"
    assert result.run.mission_state == "done", result.run.events
    end_n, end_e, _, _ = truth_track(result)[-1]
    goal = mission.goal
    assert math.hypot(end_n - goal.north_m, end_e - goal.east_m) < mission.goal_tolerance_m + 2.0
    # The setpoint stream held its deadline at the vehicle through the fuzz.
    times = [s.time_s for s in result.setpoints_at_vehicle]
    assert len(times) > 100
    assert max(1000.0 * (b - a) for a, b in itertools.pairwise(times)) < 100.0
    # MAVSDK's log of the peer's garbage went to the logger, not to stdout (a line
    # that fails to decode used to be printed by MAVSDK itself).
    out = capfd.readouterr()
    assert "Error in log callback" not in out.out + out.err
    assert "MAVLink: emergency" not in out.out
