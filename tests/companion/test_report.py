"""``companion report`` on a synthetic log whose figures are known by hand."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from companion.core.sitemap import World, save_world
from companion.report import (
    PANEL_H_PX,
    PANEL_W_PX,
    CostSnapshot,
    FlightSummary,
    add_report_parser,
    render_report,
    summarise,
    write_report,
)
from companion.runtime.flightlog import FlightLog, LogRecord, read_log
from companion.runtime.flightlog_schema import encode_png_b64
from tests.worlds import flat_world

# The flight: 30 m north, then 40 m east, at 2 m/s sampled at 10 Hz (0.2 m steps).
STEP_M = 0.2
ARM_T_S = 1.0
# An 80 m world with a water strip 5 m wide across the east leg: world east [30, 35).
STRIP_EAST_M = (30.0, 35.0)
# Home in world metres. The 0.1 m offset keeps every sample 0.1 m from the strip's
# edges (multiples of 0.2 m apart from them), so which samples fall on it is exact.
HOME_NE_M = (10.1, 10.1)
FLIGHT_M = 70.0
UNRELIABLE_M = STRIP_EAST_M[1] - STRIP_EAST_M[0]
ARMED_DURATION_S = FLIGHT_M / STEP_M * 0.1  # 350 segments of 0.1 s

SEGMENT_MS = [10.0 * (k + 1) for k in range(15)]  # one per keyframe: 10, 20, ... 150 ms
CYCLE_MS = [5.0 + k for k in range(11)]  # 5 ... 15 ms
SETPOINT_DT_S = 0.05


def strip_world() -> World:
    return flat_world(
        size_px=320, mpp=0.25, patches=(("water", 0.0, 80.0, *STRIP_EAST_M),)
    )  # flat_world's unreliable classes: water


def path_ne_m() -> list[tuple[float, float]]:
    north = [(STEP_M * k, 0.0) for k in range(150)]
    east = [(30.0, STEP_M * k) for k in range(201)]
    return north + east  # 351 samples, 350 segments of 0.2 m


def telemetry(t: float, n: float, e: float, armed: bool, down: float = -10.0) -> dict[str, object]:
    return {
        "north_m": n,
        "east_m": e,
        "down_m": down,
        "vn_m_s": 2.0 if armed else 0.0,
        "ve_m_s": 0.0,
        "vd_m_s": 0.0,
        "roll_deg": 0.0,
        "pitch_deg": 0.0,
        "yaw_deg": 0.0,
        "battery_pct": 80.0,
        "mode": "OFFBOARD" if armed else "HOLD",
        "armed": armed,
        "connected": True,
    }


def write_synthetic_log(path: Path) -> None:
    with FlightLog(path) as log:
        # Before arming: a 50 m jump of the estimate that must not count as flown.
        log.write("/telemetry", 0.0, telemetry(0.0, -50.0, 0.0, False))
        log.write("/telemetry", 0.5, telemetry(0.5, 0.0, 0.0, False))
        for k, (n, e) in enumerate(path_ne_m()):
            t = ARM_T_S + 0.1 * k
            # Climbing and sinking: vertical motion is not horizontal distance.
            log.write("/telemetry", t, telemetry(t, n, e, True, down=-10.0 - 5.0 * math.sin(k)))
        end_t = ARM_T_S + 0.1 * 350
        # After disarming: another jump, again not flown.
        log.write("/telemetry", end_t + 0.1, telemetry(end_t + 0.1, 100.0, 100.0, False))
        for k in range(60):  # every 4th frame a keyframe: 15 of 60
            keep = k % 4 == 0
            log.write(
                "/keyframes",
                2.0 + 0.5 * k,
                {
                    "capture_time_s": 1.95 + 0.5 * k,
                    "keyframe": keep,
                    "gate_probability": 0.9 if keep else 0.1,
                    "segment_ms": SEGMENT_MS[k // 4] if keep else None,
                },
            )
        for k, cycle in enumerate(CYCLE_MS):
            log.write(
                "/planner",
                2.0 + k,
                {
                    "kind": "semantic-dwa",
                    "forward_m_s": 2.0,
                    "yawspeed_deg_s": 0.0,
                    "admissible": True,
                    "reason": None,
                    "cycle_ms": cycle,
                    "replanned": k == 0,
                    "target_north_m": 30.0,
                    "target_east_m": 40.0,
                    "top": [],
                },
            )
        # 100 setpoints 50 ms apart, then one after a 0.5 s gap.
        times = [ARM_T_S + SETPOINT_DT_S * k for k in range(100)]
        for t in [*times, times[-1] + 0.5]:
            log.write(
                "/setpoints",
                t,
                {
                    "forward_m_s": 2.0,
                    "right_m_s": 0.0,
                    "down_m_s": 0.0,
                    "yawspeed_deg_s": 0.0,
                    "source": "planner",
                    "command_age_s": 0.02,
                },
            )
        for t, a, b, why in [
            (0.8, "IDLE", "TAKEOFF", "armed"),
            (1.0, "TAKEOFF", "CRUISE", "altitude reached"),
            (36.0, "CRUISE", "LAND", "goal reached"),
        ]:
            log.write("/mission", t, {"from_state": a, "to_state": b, "reason": why})
        log.write(
            "/events",
            20.0,
            {"kind": "frames_stale", "severity": "warning", "message": "no frame for 1.2 s"},
        )
        log.write(
            "/events",
            25.0,
            {"kind": "link_lost", "severity": "critical", "message": "hold: no heartbeat"},
        )
        # A cost map (1 m cells, 60 x 60 m from (-10, -10)): cost 0.8 east of home
        # east 15 m, 0.1 elsewhere; published twice, the last one counts.
        cost = np.full((60, 60), 26, np.uint8)
        cost[:, 25:] = 204
        for t, grid in [(10.0, np.zeros_like(cost)), (30.0, cost)]:
            log.write(
                "/costmap",
                t,
                {
                    "origin_north_m": -10.0,
                    "origin_east_m": -10.0,
                    "resolution_m": 1.0,
                    "rows": 60,
                    "cols": 60,
                    "cost_png_b64": encode_png_b64(grid),
                    "obstacle_png_b64": None,
                },
            )


@pytest.fixture(scope="module")
def log_records(tmp_path_factory: pytest.TempPathFactory) -> list[LogRecord]:
    path = tmp_path_factory.mktemp("report") / "flight.mcap"
    write_synthetic_log(path)
    return list(read_log(path))


def hand_percentile(values: list[float], q: float) -> float:
    """Linear interpolation between order statistics, by hand."""
    v = sorted(values)
    pos = q / 100.0 * (len(v) - 1)
    lo = math.floor(pos)
    hi = min(lo + 1, len(v) - 1)
    return v[lo] + (pos - lo) * (v[hi] - v[lo])


def test_distances_match_the_hand_computed_ones(log_records: list[LogRecord]) -> None:
    s = summarise(log_records, strip_world(), HOME_NE_M)
    assert s.flight_m == pytest.approx(FLIGHT_M, rel=0.01)
    assert s.unreliable_m == pytest.approx(UNRELIABLE_M, rel=0.01)
    assert s.duration_s == pytest.approx(ARMED_DURATION_S, abs=1e-6)
    assert s.telemetry_samples == 351 + 3


def test_home_decides_what_is_unreliable(log_records: list[LogRecord]) -> None:
    # Home at the world's centre (40, 40): the path (world east >= 40) misses the strip.
    assert summarise(log_records, strip_world()).unreliable_m == pytest.approx(0.0)
    # Home 15 m further west: the north leg runs outside the world (west of its edge,
    # which counts as reliable), the east leg covers world east -4.9 to 35.1 and crosses
    # the whole strip.
    shifted = summarise(log_records, strip_world(), (10.1, -4.9))
    assert shifted.unreliable_m == pytest.approx(UNRELIABLE_M, rel=0.01)
    # Home such that the north leg runs inside the strip (world east 32.1): 30 m on water,
    # plus the start of the east leg (samples at world east 32.3 ... 34.9: 14 of them).
    inside = summarise(log_records, strip_world(), (10.1, 32.1))
    # Exact, not 1 %: counting start points instead of end points would give 33.0 m.
    assert inside.unreliable_m == pytest.approx(30.0 + 14 * STEP_M, abs=1e-6)


def test_perception_planner_and_setpoint_figures(log_records: list[LogRecord]) -> None:
    s = summarise(log_records)
    assert s.unreliable_m is None
    assert (s.frames, s.keyframes) == (60, 15)
    assert s.keyframe_ratio == pytest.approx(0.25)
    assert s.segment_p50_ms == pytest.approx(80.0)
    assert s.segment_p95_ms == pytest.approx(hand_percentile(SEGMENT_MS, 95))  # 143 ms
    assert s.segment_p95_ms == pytest.approx(143.0)
    assert s.planner_cycle_p50_ms == pytest.approx(10.0)
    assert s.planner_cycle_p95_ms == pytest.approx(14.5)
    assert s.setpoints == 101
    # 99 intervals of 0.05 s and one of 0.5 s: p99 sits 1 % of the way from the 99th to
    # the 100th sorted interval.
    assert s.setpoint_interval_p50_s == pytest.approx(0.05)
    assert s.setpoint_interval_p99_s == pytest.approx(0.05 + 0.01 * 0.45)
    assert s.setpoint_interval_max_s == pytest.approx(0.5)
    assert [(t.from_state, t.to_state) for t in s.transitions] == [
        ("IDLE", "TAKEOFF"),
        ("TAKEOFF", "CRUISE"),
        ("CRUISE", "LAND"),
    ]
    assert [(e.kind, e.severity) for e in s.events] == [
        ("frames_stale", "warning"),
        ("link_lost", "critical"),
    ]
    assert s.dropped_messages == 0


def test_an_empty_log_summarises_to_nothing() -> None:
    s = summarise([])
    assert s == FlightSummary(
        flight_m=0.0,
        unreliable_m=None,
        duration_s=0.0,
        telemetry_samples=0,
        frames=0,
        keyframes=0,
        keyframe_ratio=None,
        segment_p50_ms=None,
        segment_p95_ms=None,
        planner_cycle_p50_ms=None,
        planner_cycle_p95_ms=None,
        setpoints=0,
        setpoint_interval_p50_s=None,
        setpoint_interval_p99_s=None,
        setpoint_interval_max_s=None,
        transitions=(),
        events=(),
        dropped_messages=None,
    )
    assert render_report([]).shape == (PANEL_H_PX, 2 * PANEL_W_PX, 3)


def test_unknown_positions_leave_their_segments_out() -> None:
    north = [0.0, 1.0, None, 3.0, 4.0, 5.0]  # null: the log's NaN
    records = [
        LogRecord("/telemetry", float(k), {**telemetry(float(k), 0.0, 0.0, True), "north_m": n})
        for k, n in enumerate(north)
    ]
    s = summarise(records, strip_world(), HOME_NE_M)
    assert s.flight_m == pytest.approx(3.0)  # 0-1, 3-4, 4-5; not 1-?, ?-3
    assert s.unreliable_m == pytest.approx(0.0)
    assert render_report(records, strip_world(), HOME_NE_M).shape == (
        PANEL_H_PX,
        3 * PANEL_W_PX,
        3,
    )


def test_cost_under_the_vehicle_reads_the_grid_south_first() -> None:
    grid = np.zeros((4, 6), np.uint8)
    grid[3, 5] = 255  # north-east cell: row 3 (north), column 5 (east)
    grid[0, 1] = 51  # a southern cell
    snap = CostSnapshot.from_record(
        LogRecord(
            "/costmap",
            5.0,
            {
                "origin_north_m": 100.0,
                "origin_east_m": -3.0,
                "resolution_m": 0.5,
                "rows": 4,
                "cols": 6,
                "cost_png_b64": encode_png_b64(grid),
                "obstacle_png_b64": None,
            },
        )
    )
    north = np.array([101.75, 100.25, 100.0, 99.99, 102.0, 101.0])
    east = np.array([-0.25, -2.25, -2.5, 0.0, 0.0, -3.01])
    got = snap.sample(north, east)
    np.testing.assert_allclose(got[:3], [1.0, 0.2, 0.2])
    assert np.isnan(got[3:]).all()  # south of, north of (edge excluded), west of the map


def test_report_files(tmp_path: Path, log_records: list[LogRecord]) -> None:
    summary = write_report(log_records, tmp_path / "with", strip_world(), HOME_NE_M)
    image = cv2.imread(str(tmp_path / "with" / "report.png"), cv2.IMREAD_COLOR)
    assert image is not None
    assert image.shape == (PANEL_H_PX, 3 * PANEL_W_PX, 3)
    text = (tmp_path / "with" / "summary.md").read_text()
    assert f"| flight distance (armed, horizontal) | {FLIGHT_M:.2f} m |" in text
    assert f"| over unreliable ground | {UNRELIABLE_M:.2f} m (7.1 % of the flight) |" in text
    assert "| keyframes / frames | 15 / 60 (ratio 0.250) |" in text
    assert "| setpoint interval p50 / p99 / max | 0.050 / 0.055 / 0.500 s |" in text
    assert "- 1.0 s: TAKEOFF → CRUISE (altitude reached)" in text
    assert "- 25.0 s [critical] link_lost: hold: no heartbeat" in text
    assert summary.unreliable_m == pytest.approx(UNRELIABLE_M, rel=0.01)

    write_report(log_records, tmp_path / "without")
    image = cv2.imread(str(tmp_path / "without" / "report.png"), cv2.IMREAD_COLOR)
    assert image is not None
    assert image.shape == (PANEL_H_PX, 2 * PANEL_W_PX, 3)
    assert "n/a (no --world)" in (tmp_path / "without" / "summary.md").read_text()


def test_the_picture_shows_the_flight(log_records: list[LogRecord]) -> None:
    image = render_report(log_records, strip_world(), HOME_NE_M)
    cost_panel, world_panel = image[:, :PANEL_W_PX], image[:, PANEL_W_PX : 2 * PANEL_W_PX]
    track = np.all(cost_panel == (255, 0, 200), axis=2)
    assert track.sum() > 500  # the 70 m line, 2 px wide
    # The final cost map is dark (cost 0.8) east of home east 15 m, light (0.1) west of
    # it; the first, all-zero map would be white everywhere.
    grey = cv2.cvtColor(cost_panel, cv2.COLOR_BGR2GRAY)
    dark = np.argwhere((grey > 45) & (grey < 58))  # 255 * (1 - 0.8) = 51
    light = np.argwhere((grey > 223) & (grey < 236))  # 255 * (1 - 0.1) = 229.5
    assert len(dark) > 10000 and len(light) > 10000
    assert dark[:, 1].mean() > light[:, 1].mean()  # east is to the right
    # World panel: the strip's water colour, and red where the path crosses it.
    water_bgr = (168, 42, 28)
    assert np.all(world_panel == water_bgr, axis=2).sum() > 5000
    assert np.all(world_panel == (0, 230, 255), axis=2).sum() > 20


def test_north_is_up() -> None:
    grid = np.zeros((40, 40), np.uint8)
    grid[20:, :] = 255  # the northern half costly
    record = LogRecord(
        "/costmap",
        1.0,
        {
            "origin_north_m": -20.0,
            "origin_east_m": -20.0,
            "resolution_m": 1.0,
            "rows": 40,
            "cols": 40,
            "cost_png_b64": encode_png_b64(grid),
            "obstacle_png_b64": None,
        },
    )
    panel = cv2.cvtColor(render_report([record])[:, :PANEL_W_PX], cv2.COLOR_BGR2GRAY)
    column = panel[60:600, PANEL_W_PX // 2]
    black, white = np.flatnonzero(column == 0), np.flatnonzero(column == 255)
    assert len(black) > 200 and len(white) > 200
    assert black.mean() < white.mean()  # costly (dark) ground at the top


def test_the_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log_path = tmp_path / "flight.mcap"
    write_synthetic_log(log_path)
    world_dir = tmp_path / "world"
    save_world(strip_world(), world_dir)
    parser = argparse.ArgumentParser(prog="companion")
    add_report_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(
        [
            "report",
            str(log_path),
            "--out",
            str(tmp_path / "out"),
            "--world",
            str(world_dir),
            "--world-home",
            "10.1,10.1",
        ]
    )
    assert args.handler(args) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith("flight_m=70.00 unreliable_m=5.00 duration_s=35.0")
    assert (tmp_path / "out" / "report.png").is_file()
    assert (tmp_path / "out" / "summary.md").is_file()
    with pytest.raises(SystemExit):
        parser.parse_args(["report", str(log_path), "--out", "x", "--world-home", "10"])
