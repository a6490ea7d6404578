"""``sitl-mock camera``: the camera posed by an autopilot's own LOCAL_POSITION_NED/ATTITUDE.

The pure parts with hand-worked values; then the follower against the mock's
ArduPilot flavour (which, like ArduCopter, streams nothing on a link until asked),
whose published estimate is offset by a known constant so that the pose it
reports is known without flying.
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from companion.core.camera_model import CameraModel
from companion.core.sitemap import load_world
from sitl_mock.camera_server import CameraServer, CameraServerConfig
from sitl_mock.drift import Placement
from sitl_mock.dynamics import VehicleState
from sitl_mock.estimation import EstimateError
from sitl_mock.follow import (
    MAX_EXTRAPOLATION_S,
    AttitudeSample,
    BootClock,
    FollowConfig,
    PositionSample,
    pymavlink_url,
    serve_camera,
    view_at,
)
from sitl_mock.testing import mock_vehicle

BAXALL = Path(__file__).resolve().parents[2] / "sitl_mock" / "worlds" / "baxall"


def test_urls_in_mavsdk_or_pymavlink_form_become_pymavlink_devices() -> None:
    assert pymavlink_url("tcpout://127.0.0.1:5772") == "tcp:127.0.0.1:5772"
    assert pymavlink_url("tcp:127.0.0.1:5772") == "tcp:127.0.0.1:5772"
    assert pymavlink_url("udpin://0.0.0.0:14550") == "udpin:0.0.0.0:14550"
    for bad in ("serial:/dev/ttyS0", "tcpout://127.0.0.1", "127.0.0.1:5760", "tcpout://:x"):
        with pytest.raises(ValueError, match="--connect"):
            pymavlink_url(bad)


def test_the_boot_clock_keeps_the_smallest_offset_and_restarts_on_a_reboot() -> None:
    clock = BootClock()
    assert clock.boot_s(100.0) is None
    clock.observe(10.0, 100.05)  # 50 ms late
    clock.observe(10.1, 100.11)  # 10 ms late: the truer offset, 90.01
    clock.observe(10.2, 100.40)  # 200 ms late: ignored
    assert clock.boot_s(101.01) == pytest.approx(11.0)
    clock.observe(0.5, 102.0)  # time since boot fell by 9.7 s: a reboot
    assert clock.boot_s(103.0) == pytest.approx(1.5)


def test_the_view_is_the_last_position_carried_on_by_its_velocity_in_the_world() -> None:
    world = load_world(BAXALL)
    placement = Placement(world, 10.0, 20.0)
    position = PositionSample(5.0, (3.0, -4.0, -15.0), (2.0, 1.0, -0.5))
    attitude = AttitudeSample(5.05, 0.1, -0.2, 1.5)
    # 0.1 s after the sample: 3 + 0.2 north, -4 + 0.1 east, -15 - 0.05 down; + home.
    view = view_at(position, attitude, 5.1, placement)
    assert (view.pose.north_m, view.pose.east_m, view.pose.down_m) == pytest.approx(
        (13.2, 16.1, -15.05)
    )
    assert (view.pose.roll_rad, view.pose.pitch_rad, view.pose.yaw_rad) == (0.1, -0.2, 1.5)
    assert view.velocity_ne_m_s == (2.0, 1.0)
    assert view.time_s == 5.1
    # A second late: carried on for MAX_EXTRAPOLATION_S only.
    late = view_at(position, attitude, 6.1, placement)
    assert late.pose.north_m == pytest.approx(13.0 + 2.0 * MAX_EXTRAPOLATION_S)
    # Nothing heard yet but the clock: on the ground at home, level, facing north.
    start = view_at(None, None, 1.0, placement)
    assert (start.pose.north_m, start.pose.east_m, start.pose.down_m) == (10.0, 20.0, 0.0)
    assert start.pose.yaw_rad == 0.0


OFFSET_NED_M = (30.0, -12.0, -15.0)
HOME_NE_M = (40.0, 50.0)


class ConstantOffset:
    """The mock's estimate = truth + OFFSET_NED_M (the vehicle sits at home on the
    ground, so its LOCAL_POSITION_NED reads OFFSET_NED_M)."""

    def step(self, truth: VehicleState, dt_s: float) -> EstimateError:
        return EstimateError(position_offset_ned_m=np.array(OFFSET_NED_M))


async def get_json(port: int, path: str) -> tuple[dict[str, str], dict[str, object]]:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    writer.write(f"GET {path} HTTP/1.0\r\n\r\n".encode())
    await writer.drain()
    raw = await reader.read()
    writer.close()
    head, _, body = raw.partition(b"\r\n\r\n")
    headers = dict(line.split(": ", 1) for line in head.decode().split("\r\n")[1:] if ": " in line)
    return headers, json.loads(body)


def positions_heard(url: str, seconds: float) -> tuple[int, int]:
    """(HEARTBEATs, LOCAL_POSITION_NEDs) a client that asks for nothing hears on ``url``."""
    conn = mavutil.mavlink_connection(url, source_system=200)
    beats = positions = 0
    deadline = time.monotonic() + seconds
    try:
        while time.monotonic() < deadline:
            msg = conn.recv_match(blocking=True, timeout=0.2)
            if msg is not None:
                beats += msg.get_type() == "HEARTBEAT"
                positions += msg.get_type() == "LOCAL_POSITION_NED"
    finally:
        conn.close()
    return beats, positions


@pytest.mark.integration
async def test_the_camera_follows_the_autopilots_position_on_a_link_of_its_own() -> None:
    async with mock_vehicle(
        "ardupilot", udp_links=0, tcp_links=2, error_model=ConstantOffset()
    ) as mock:
        own, other = mock.endpoints
        config = FollowConfig(
            world=BAXALL,
            connect=own.mavsdk_url,
            camera=CameraServerConfig(port=0, rate_hz=10.0, camera=CameraModel(160, 120)),
            world_home_ne_m=HOME_NE_M,
        )
        stop = asyncio.get_running_loop().create_future()
        bound: asyncio.Queue[CameraServer] = asyncio.Queue()
        serving = asyncio.create_task(serve_camera(config, stop, bound.put_nowait), name="cam")
        try:
            server = await asyncio.wait_for(bound.get(), 20.0)
            assert server.port is not None
            expected = (HOME_NE_M[0] + OFFSET_NED_M[0], HOME_NE_M[1] + OFFSET_NED_M[1])
            deadline = time.monotonic() + 20.0
            while True:
                headers, meta = await get_json(server.port, "/frame.json")
                pose = meta["pose_world"]
                assert isinstance(pose, dict)
                if (pose["north_m"], pose["east_m"]) == pytest.approx(expected, abs=0.05):
                    break
                assert time.monotonic() < deadline, f"never posed at {expected}: {meta}"
                await asyncio.sleep(0.2)
            vehicle_now_s = mock.vehicle.now_s()
            assert pose["down_m"] == pytest.approx(OFFSET_NED_M[2], abs=0.05)
            assert math.isclose(pose["roll_deg"], 0.0, abs_tol=0.5)  # type: ignore[arg-type]
            # The capture time is the autopilot's time since boot, not this computer's.
            capture_s = float(headers["X-Capture-Time-S"])
            assert 0.0 <= vehicle_now_s - capture_s < 0.5, (capture_s, vehicle_now_s)
            # The follower asked on its own link only: the other one carries no position.
            beats, positions = await asyncio.to_thread(positions_heard, other.pymavlink_url, 2.0)
            assert beats >= 1 and positions == 0, (beats, positions)
        finally:
            stop.set_result(None)
            await asyncio.wait_for(serving, 10.0)


def test_the_command_line_builds_the_follower_and_refuses_a_bad_url(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from sitl_mock.cli import build_parser, follow_config_from_args, main

    args = build_parser().parse_args(
        [
            "camera",
            "--world",
            str(BAXALL),
            "--connect",
            "tcpout://127.0.0.1:5772",
            "--rate-hz",
            "10",
            "--world-home",
            "10,20",
            "--camera-size",
            "320x240",
            "--camera-pitch-deg",
            "30",
        ]
    )
    config = follow_config_from_args(args)
    assert config.connect == "tcpout://127.0.0.1:5772" and config.world == BAXALL
    assert config.world_home_ne_m == (10.0, 20.0)
    assert config.camera.rate_hz == 10.0 and config.camera.port == 0
    assert (config.camera.camera.width_px, config.camera.camera.height_px) == (320, 240)
    assert config.camera.camera.mount_pitch_rad == pytest.approx(math.radians(30.0))
    code = main(["camera", "--world", str(BAXALL), "--connect", "serial:/dev/ttyACM0"])
    assert code == 2 and "--connect 'serial:/dev/ttyACM0'" in capsys.readouterr().err
