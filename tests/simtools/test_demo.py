"""The main job, end to end: ``companion demo`` as a user runs it."""

from __future__ import annotations

import contextlib
import csv
import itertools
import math
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from companion.runtime.flightlog import read_log
from mission.model import PointNE, load_mission, point_in_polygon
from tests.companion.runtime.test_notify import bind, drain

ROOT = Path(__file__).resolve().parents[2]

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_companion_demo_flies_the_crossing_and_reports(tmp_path: Path) -> None:
    """The whole program, as a user (and systemd) runs it: one flight checked for
    its result line, its files, the truth, its own setpoints, the map it built, its
    terminal output and the systemd notifications it sent."""
    out = tmp_path / "demo"
    sock, address = bind(tmp_path, "path")
    sock.settimeout(0.05)
    got: list[tuple[float, str]] = []
    stop = threading.Event()

    def listen() -> None:  # the fake service manager, beside the flight
        while not stop.is_set():
            with contextlib.suppress(TimeoutError):
                data = sock.recv(4096)  # stamped once it arrived, not before the wait
                got.append((time.monotonic(), data.decode()))

    listener = threading.Thread(target=listen, name="fake-systemd")
    listener.start()
    env = {**os.environ, "NOTIFY_SOCKET": address, "WATCHDOG_USEC": "2000000"}
    env.pop("WATCHDOG_PID", None)
    try:
        done = subprocess.run(
            [sys.executable, "-m", "companion", "demo", "--out", str(out)],
            capture_output=True,
            text=True,
            timeout=420,
            env=env,
        )
    finally:
        stop.set()
        listener.join()
        got += [(time.monotonic(), m) for m in drain(sock)]
        sock.close()
    assert done.returncode == 0, done.stdout + done.stderr
    check_notifications(got)
    last = done.stdout.strip().splitlines()[-1]
    m = re.fullmatch(r"reached=true flight_m=(\S+) unreliable_m=(\S+) keyframes=(\d+)/(\d+)", last)
    assert m, last
    flight_m, unreliable_m = float(m.group(1)), float(m.group(2))
    keyframes, frames = int(m.group(3)), int(m.group(4))
    # Home (0, 0) to the goal (135, 135): the straight line is 190.9 m.
    assert 190.9 - 3.0 - 1.0 < flight_m < 1.5 * 190.9  # stops within the 3 m tolerance
    # The roads cross the whole site, so some unreliable ground must be crossed; the
    # straight line crosses about 20 m of it and the semantic planner keeps well under.
    assert 2.0 < unreliable_m < 30.0
    assert 0 < keyframes < frames
    for name in ("flight.mcap", "truth.csv", "report.png", "summary.md"):
        assert (out / name).stat().st_size > 0, name
    # From the mock's truth: inside the fence throughout, never in the no-fly square
    # that lies across the straight line, and at the goal at the end.
    mission = load_mission(ROOT / "mission" / "examples" / "baxall-crossing.yaml")
    assert mission.geofence is not None and len(mission.no_fly) == 1
    with (out / "truth.csv").open(newline="") as f:
        track = [(float(r["true_north_m"]), float(r["true_east_m"])) for r in csv.DictReader(f)]
    zone, fence = mission.no_fly[0], mission.geofence.polygon
    assert not any(point_in_polygon(PointNE(n, e), zone) for n, e in track)
    assert all(point_in_polygon(PointNE(n, e), fence) for n, e in track)
    end = track[-1]
    assert math.hypot(end[0] - 135.0, end[1] - 135.0) < mission.goal_tolerance_m + 2.0
    # The companion's own setpoints in transit, while segmentation ran (MAVSDK's
    # automatic re-send would hide a stalled sender at the vehicle).
    records = list(read_log(out / "flight.mcap"))
    transit = next(
        r.time_s for r in records if r.channel == "/mission" and r.payload["to_state"] == "transit"
    )
    sent = [r.time_s for r in records if r.channel == "/setpoints" and r.time_s > transit]
    gaps_ms = sorted(1000.0 * (b - a) for a, b in itertools.pairwise(sent))
    assert len(sent) > 200 and gaps_ms[int(0.99 * len(gaps_ms))] < 75.0
    check_final_map(records)
    # Only what the user needs on stdout: no MAVSDK debug or info line.
    assert not re.search(r"\|\s*(Debug|Info)\s*\]", done.stdout + done.stderr)
    assert not re.search(r"(DEBUG|INFO) mavsdk:", done.stdout + done.stderr)


def check_notifications(got: list[tuple[float, str]]) -> None:
    """READY=1 once the link is up, WATCHDOG=1 from the loop throughout (every 1 s,
    half of WATCHDOG_USEC), STATUS= per mission transition, then STOPPING=1."""
    messages = [m for _, m in got]
    ready, stopping = messages.index("READY=1"), messages.index("STOPPING=1")
    assert ready < stopping
    pings = [t for t, m in got[ready:stopping] if m == "WATCHDOG=1"]
    assert len(pings) >= 3
    gaps = [b - a for a, b in itertools.pairwise(pings)]
    assert max(gaps) < 2.0, max(gaps)  # never a gap the watchdog would kill for
    statuses = [m for m in messages if m.startswith("STATUS=mission ")]
    assert any(m.startswith("STATUS=mission transit") for m in statuses), statuses
    assert statuses[-1].startswith("STATUS=mission done"), statuses


def check_final_map(records: list[Any]) -> None:
    """The cost map the camera built: it covers ground along the flight, and the
    world's unreliable ground (roads) costs clearly more there than the rest."""
    import numpy as np

    from companion.core.sitemap import load_world
    from companion.runtime.flightlog_schema import decode_png_b64

    last = max((r for r in records if r.channel == "/costmap"), key=lambda r: r.time_s)
    p = last.payload
    cost = decode_png_b64(p["cost_png_b64"]).astype(np.float64) / 255.0
    assert cost.shape == (p["rows"], p["cols"])
    ii, jj = np.mgrid[0 : p["rows"], 0 : p["cols"]]
    north = p["origin_north_m"] + (ii + 0.5) * p["resolution_m"] + 10.0  # home at world (10, 10)
    east = p["origin_east_m"] + (jj + 0.5) * p["resolution_m"] + 10.0
    world = load_world(ROOT / "sitl_mock" / "worlds" / "baxall")
    row, col, inside = world.pixel_of(north, east)
    seen = inside & (np.abs(cost - 0.5) > 0.05)  # moved away from the prior
    assert seen.mean() > 0.05, seen.mean()
    bad = np.zeros_like(seen)
    bad[inside] = world.unreliable_mask()[row[inside], col[inside]]
    assert (seen & bad).sum() > 20 and (seen & ~bad).sum() > 20
    assert cost[seen & bad].mean() > cost[seen & ~bad].mean() + 0.2
