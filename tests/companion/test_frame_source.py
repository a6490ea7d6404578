"""The companion's MJPEG camera client against the mock's camera server (real sockets)."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from pathlib import Path

import numpy as np
import pytest

from companion.core.camera_model import CameraModel
from companion.core.sitemap import load_world
from companion.errors import LinkError
from companion.frame_source import MjpegCamera
from sitl_mock.camera_server import CameraServer, CameraServerConfig
from sitl_mock.drift import Placement
from sitl_mock.dynamics import KinematicLimits, VehicleState

pytestmark = [pytest.mark.integration]

BAXALL = Path(__file__).resolve().parents[2] / "sitl_mock" / "worlds" / "baxall"


@contextlib.asynccontextmanager
async def serving(state: list[VehicleState], rate_hz: float = 20.0) -> AsyncIterator[CameraServer]:
    """A camera server in this loop, posed from ``state[0]`` (replace it to move)."""
    server = CameraServer(
        CameraServerConfig(port=0, rate_hz=rate_hz, camera=CameraModel(320, 240)),
        Placement(load_world(BAXALL), 0.0, 0.0),
        lambda: (state[0], 1.0),
        KinematicLimits().drag_per_s,
    )
    stop = asyncio.get_running_loop().create_future()
    async with asyncio.TaskGroup() as tg:
        tg.create_task(server.run(stop), name="camera-server")
        await server.bound.wait()
        try:
            yield server
        finally:
            stop.set_result(None)


async def test_frames_follow_the_pose_and_carry_the_capture_time() -> None:
    state = [VehicleState(position_ned_m=(60.0, 60.0, -25.0), on_ground=False)]
    async with (
        serving(state) as server,
        MjpegCamera(f"http://127.0.0.1:{server.port}/stream.mjpg") as cam,
    ):
        first = await cam.next_frame()
        assert first.bgr.shape == (240, 320, 3)
        # The server's clock reads 1.0 vehicle seconds; the header carries it through.
        assert first.capture_time_s == pytest.approx(1.0)
        assert not hasattr(first, "pose_world")  # the mock's true pose is never read
        state[0] = VehicleState(position_ned_m=(100.0, 60.0, -25.0), on_ground=False)
        moved = 0.0
        for _ in range(10):
            later = await cam.next_frame()
            moved = float(np.mean(np.abs(later.bgr.astype(int) - first.bgr.astype(int))))
            if moved > 10:
                break
        assert later.index is not None and first.index is not None and later.index > first.index
        # 40 m north at 25 m altitude: the view shows other ground.
        assert moved > 10


async def test_unreachable_or_wrong_streams_raise_link_error() -> None:
    with pytest.raises(LinkError, match="cannot open"):
        async with MjpegCamera("http://127.0.0.1:9/stream.mjpg", connect_timeout_s=1.0):
            pass
    state = [VehicleState()]
    async with serving(state) as server:
        with pytest.raises(LinkError, match="not an MJPEG stream"):
            async with MjpegCamera(f"http://127.0.0.1:{server.port}/frame.json"):
                pass


async def test_a_stopped_stream_ends_next_frame_with_link_error() -> None:
    state = [VehicleState(position_ned_m=(60.0, 60.0, -25.0), on_ground=False)]
    async with contextlib.AsyncExitStack() as stack:
        server_cm = serving(state)
        server = await stack.enter_async_context(server_cm)
        cam = MjpegCamera(f"http://127.0.0.1:{server.port}/stream.mjpg", frame_timeout_s=1.0)
        async with cam:
            await cam.next_frame()
            await server_cm.__aexit__(None, None, None)
            stack.pop_all()
            with pytest.raises(LinkError):
                for _ in range(50):
                    await cam.next_frame()
