"""``companion run`` end to end: the mock vehicle in its own process over the Baxall
world, MAVLink over UDP and the MJPEG camera over HTTP (both through relays that
can fail on purpose), the whole pipeline in this process.

Each test flies a short crossing (about 85 m at 4 m/s, 15 m up) with a no-fly
square across the straight line, and checks the outcome against the mock's truth
log, the setpoints the relay passed to the vehicle, and the flight log.
"""

from __future__ import annotations

import asyncio
import itertools
import math
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

import companion.runtime.steps as steps_module
from companion.runtime.config import AppConfig, FailsafeConfig
from companion.runtime.flightlog import read_log
from mission.model import Mission, PointNE, parse_mission, point_in_polygon
from simtools.demo import DemoResult, FlightHandles, demo_config, run_demo

pytestmark = [pytest.mark.integration, pytest.mark.slow]

NO_FLY = [[26.0, 24.0], [26.0, 36.0], [34.0, 36.0], [34.0, 24.0]]
FENCE = [[-8.0, -8.0], [-8.0, 75.0], [75.0, 75.0], [75.0, -8.0]]


def crossing(planner: str = "hierarchical", end_action: str = "hold") -> Mission:
    return parse_mission(
        f"""
name: test-crossing
altitude_m: 15
cruise_m_s: 4
planner: {planner}
cost_profile: baxall
goal: [60, 60]
goal_tolerance_m: 3
geofence: {{polygon: {FENCE}, max_altitude_m: 40}}
no_fly: [{NO_FLY}]
end_action: {end_action}
"""
    )


def fast_config(**failsafe: float) -> AppConfig:
    return replace(demo_config(), failsafe=replace(FailsafeConfig(), **failsafe))


async def fly(
    tmp_path: Path, flavour: str, mission: Mission, config: AppConfig | None = None, **kw: object
) -> DemoResult:
    return await run_demo(
        Path("unused.yaml"),
        flavour,
        tmp_path,
        mission=mission,
        config=config or fast_config(),
        **kw,  # type: ignore[arg-type]
    )


def truth_track(result: DemoResult) -> list[tuple[float, float, float, str]]:
    import csv

    with result.truth_log.open(newline="") as f:
        return [
            (
                float(r["true_north_m"]),
                float(r["true_east_m"]),
                -float(r["true_down_m"]),
                r["mode"],
            )
            for r in csv.DictReader(f)
        ]


async def wait_for_mode(handles: FlightHandles, modes: tuple[str, ...], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if handles.mode() in modes:
            return
        await asyncio.sleep(0.1)
    raise AssertionError(f"mode never became {modes}; last {handles.mode()}")


OFFBOARD = ("OFFBOARD", "GUIDED")


# The PX4 flavour flies the 190 m example mission (mission/examples/baxall-crossing.yaml)
# through `companion demo` (tests/simtools/test_demo.py); the ArduPilot flavour flies this
# 85 m crossing over the same world, landing at its end (CI's time: 65 s against 150 s).
@pytest.mark.parametrize("flavour", ["ardupilot"])
async def test_the_pipeline_flies_a_crossing_around_the_no_fly_zone_and_lands(
    tmp_path: Path, flavour: str
) -> None:
    mission = crossing(end_action="land")
    assert mission.geofence is not None and mission.no_fly
    result = await fly(tmp_path, flavour, mission)
    assert result.run.mission_state == "done", result.run.events
    track = truth_track(result)
    goal = mission.goal
    # At the goal (the truth, not the estimate: the tolerance plus the mock's drift);
    # the last rows are after landing, which happens where it arrived.
    end_n, end_e, _, _ = track[-1]
    assert math.hypot(end_n - goal.north_m, end_e - goal.east_m) < mission.goal_tolerance_m + 2.0
    zone = mission.no_fly[0]
    fence = mission.geofence.polygon
    assert not any(point_in_polygon(PointNE(n, e), zone) for n, e, _, _ in track)
    assert all(point_in_polygon(PointNE(n, e), fence) for n, e, _, _ in track)
    assert max(alt for _, _, alt, _ in track) < mission.geofence.max_altitude_m
    # Setpoints on their way to the vehicle, at the kernel's receive time in the relay
    # (the companion's send time over loopback), while it flew under the companion.
    times = [s.time_s for s in result.setpoints_at_vehicle]
    assert len(times) > 100
    gaps_ms = [1000.0 * (b - a) for a, b in itertools.pairwise(times)]
    assert max(gaps_ms) < 100.0, where_gaps(times, gaps_ms)
    # MAVSDK's native threads re-send the last setpoint on their own, so the
    # companion's own sends are checked too, from its log, while segmentation ran in
    # transit. Their bound says how stale the command the vehicle flies can get: 150
    # ms is three periods at 20 Hz, half the 300 ms command TTL, and far inside what
    # the autopilots enforce (PX4 COM_OF_LOSS_T 1 s, ArduPilot GUID_TIMEOUT 3 s).
    records = list(read_log(result.flight_log))
    transit = [
        r.time_s for r in records if r.channel == "/mission" and r.payload["to_state"] == "transit"
    ]
    segmented = [r.time_s for r in records if r.channel == "/keyframes" and r.payload["keyframe"]]
    sent = [r.time_s for r in records if r.channel == "/setpoints" and r.time_s > transit[0]]
    assert sum(1 for t in segmented if sent[0] < t < sent[-1]) > 10
    own_gaps_ms = sorted(1000.0 * (b - a) for a, b in itertools.pairwise(sent))
    assert own_gaps_ms[int(0.99 * len(own_gaps_ms))] < 75.0
    # The log stamps vehicle time through the clock-offset estimate; beside its gaps,
    # the largest on this computer's own clock (RunResult), to tell the two apart.
    assert own_gaps_ms[-1] < 150.0, (own_gaps_ms[-5:], result.run.setpoint_gap_ms_max)
    assert 0 < result.run.keyframes < result.run.frames
    check_report(result, tmp_path / "report")


def where_gaps(times: list[float], gaps_ms: list[float]) -> str:
    """The largest gaps at the vehicle and where they fall in the stream (seconds after
    its first and before its last setpoint)."""
    worst = sorted(range(len(gaps_ms)), key=gaps_ms.__getitem__)[-3:]
    return "; ".join(
        f"{gaps_ms[k]:.1f} ms at +{times[k] - times[0]:.1f} s / -{times[-1] - times[k]:.1f} s "
        f"(setpoint {k} of {len(times)})"
        for k in reversed(worst)
    )


def check_report(result: DemoResult, out: Path) -> None:
    """``companion report`` on the flight: its distance matches the log's within 1 %."""
    import re
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-m", "companion", "report", str(result.flight_log), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert (out / "report.png").stat().st_size > 10_000
    summary = (out / "summary.md").read_text()
    m = re.search(r"flight distance[^|]*\| ([0-9.]+) m", summary)
    assert m, summary[:500]
    # The same distance straight from the log: armed /telemetry positions, horizontal.
    track = [
        (r.payload["north_m"], r.payload["east_m"])
        for r in read_log(result.flight_log)
        if r.channel == "/telemetry" and r.payload["armed"]
    ]
    logged_m = sum(math.dist(a, b) for a, b in itertools.pairwise(track))
    assert logged_m > 50.0
    assert abs(float(m.group(1)) - logged_m) <= 0.01 * logged_m


async def test_a_dead_camera_means_zero_velocity_then_the_end_action(tmp_path: Path) -> None:
    stopped: list[float] = []

    async def kill_camera(handles: FlightHandles) -> None:
        await wait_for_mode(handles, OFFBOARD, 90.0)
        await asyncio.sleep(4.0)  # flying by now
        handles.camera.stop()
        assert handles.camera.stopped_at_s is not None
        stopped.append(handles.camera.stopped_at_s)

    config = fast_config(camera_end_after_s=4.0)
    mission = crossing(end_action="land")
    result = await fly(tmp_path, "px4", mission, config, during=kill_camera)
    assert stopped, "the camera was never stopped"
    t_stop = stopped[0]
    after = [s for s in result.setpoints_at_vehicle if s.time_s > t_stop]
    moving_before = [s for s in result.setpoints_at_vehicle if s.time_s <= t_stop][-20:]
    assert any(s.horizontal_m_s > 0.5 for s in moving_before), "it was not flying"
    first_zero = next(s.time_s for s in after if s.horizontal_m_s < 1e-3)
    assert first_zero - t_stop < 1.1
    # From then on the companion only ever asks for zero horizontal velocity.
    assert all(s.horizontal_m_s < 1e-3 for s in after if s.time_s >= first_zero)
    assert result.run.mission_state == "aborted"
    assert any("camera" in e for e in result.run.events)
    assert "AUTO.LAND" in {m for *_, m in truth_track(result)}
    # The end action came after camera_end_after_s without frames, not before.
    records = list(read_log(result.flight_log))
    stale = [r for r in records if r.channel == "/events" and r.payload["kind"] == "camera stale"]
    ended = [
        r for r in records if r.channel == "/mission" and r.payload["to_state"] == "end_action"
    ]
    frames = [r.time_s for r in records if r.channel == "/keyframes"]
    assert stale and ended
    assert ended[0].time_s - frames[-1] >= config.failsafe.camera_end_after_s - 0.5


class Stall:
    """Replace ``steps_module.<name>`` by a wrapper that blocks once ``moved(args)`` holds,
    and notes when the real step last returned before that (the last good output)."""

    def __init__(
        self, monkeypatch: pytest.MonkeyPatch, name: str, moved: Callable[[tuple[Any, ...]], bool]
    ) -> None:
        real_step = getattr(steps_module, name)
        self.started = threading.Event()
        self.release = threading.Event()
        self.last_return: list[float] = []

        def stalling_step(*args: Any, **kw: Any) -> object:
            if moved(args):
                self.started.set()
                self.release.wait(30.0)
            out = real_step(*args, **kw)
            if not self.started.is_set():
                self.last_return.append(time.monotonic())
            return out

        monkeypatch.setattr(steps_module, name, stalling_step)


def first_zero_after_moving(result: DemoResult, t_last: float) -> float:
    """Seconds from ``t_last`` to the first zero horizontal setpoint at the vehicle,
    after checking the vehicle was being flown before it."""
    before = [s for s in result.setpoints_at_vehicle if s.time_s <= t_last][-20:]
    assert any(s.horizontal_m_s > 0.5 for s in before), "it was not flying"
    after = [s for s in result.setpoints_at_vehicle if s.time_s > t_last]
    return next(s.time_s for s in after if s.horizontal_m_s < 1e-3) - t_last


async def test_a_stalled_planner_means_zero_velocity_within_the_ttl(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The planner's input north of 15 m: well into the transit.
    stall = Stall(monkeypatch, "planner_step", lambda args: args[1].vehicle.north_m > 15.0)
    config = fast_config()
    try:
        result = await fly(tmp_path, "px4", crossing(), config)
    finally:
        stall.release.set()
    assert stall.started.is_set(), "the planner never stalled"
    assert first_zero_after_moving(result, stall.last_return[-1]) < (
        config.failsafe.command_ttl_s + 0.1
    )
    assert result.run.mission_state == "aborted"
    assert any("planner stalled" in e for e in result.run.events)


async def test_a_cut_link_stops_commanding_and_the_vehicle_holds_when_it_is_back(
    tmp_path: Path,
) -> None:
    cut_at: list[float] = []

    async def cut(handles: FlightHandles) -> None:
        await wait_for_mode(handles, OFFBOARD, 90.0)
        await asyncio.sleep(3.0)
        cut_at.append(time.monotonic())
        handles.mavlink.cut(5.0)

    result = await fly(tmp_path, "px4", crossing(), during=cut)
    assert cut_at
    events = result.run.events
    assert any(e.startswith("link lost") for e in events), events
    assert result.run.mission_state == "aborted"
    # The companion sent nothing while it saw the link down (from the first tick after
    # it saw the loss to the status poll that saw it back).
    records = list(read_log(result.flight_log))
    lost = [
        r.time_s
        for r in records
        if r.channel == "/mission" and r.payload["to_state"] == "link_lost"
    ]
    back = [
        r.time_s for r in records if r.channel == "/events" and r.payload["kind"] == "link back"
    ]
    assert lost and back and back[0] - lost[0] > 1.0  # a real window to look into
    sent_meanwhile = [
        r
        for r in records
        if r.channel == "/setpoints"
        and r.payload["source"] != "zero"
        and lost[0] < r.time_s < back[0]
    ]
    assert sent_meanwhile == []
    quiet = [
        r for r in records if r.channel == "/setpoints" and lost[0] + 0.1 < r.time_s < back[0] - 0.6
    ]
    assert quiet == []
    # On the wire once the link is back: zero horizontal velocity only (MAVSDK's own
    # re-send repeats the zero the companion sent when it saw the loss).
    after_cut = [s for s in result.setpoints_at_vehicle if s.time_s > cut_at[0] + 5.0]
    assert after_cut and all(s.horizontal_m_s < 1e-3 for s in after_cut)
    # Back on the link, the vehicle was told to hold: the truth log ends in HOLD.
    assert truth_track(result)[-1][3] == "AUTO.LOITER"


async def test_low_battery_returns_to_launch(tmp_path: Path) -> None:
    config = fast_config(low_battery_pct=93.0)
    result = await fly(
        tmp_path, "px4", crossing(), config, mock_args=("--param", "BAT1_CAPACITY=600")
    )
    assert result.run.mission_state == "aborted"
    assert any(e.startswith("low battery") for e in result.run.events), result.run.events
    assert "AUTO.RTL" in {m for *_, m in truth_track(result)}


async def test_a_stuck_perception_worker_means_zero_velocity_then_hold(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The frame's pose north of 15 m: well into the transit.
    stall = Stall(monkeypatch, "perception_step", lambda args: args[2].north_m > 15.0)
    config = fast_config()
    try:
        result = await fly(tmp_path, "px4", crossing(), config)
    finally:
        stall.release.set()
    assert stall.started.is_set(), "perception never stalled"
    assert first_zero_after_moving(result, stall.last_return[-1]) < (
        config.failsafe.camera_zero_after_s + 0.15
    )
    assert result.run.mission_state == "aborted"
    assert any("perception stalled" in e for e in result.run.events), result.run.events
    assert truth_track(result)[-1][3] == "AUTO.LOITER"
