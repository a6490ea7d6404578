"""The mock's camera stream, read by OpenCV's VideoCapture while the vehicle flies."""

from __future__ import annotations

import json
import threading
import time
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest

from companion.core.camera_model import CameraModel
from sitl_mock.camera_server import CameraServerConfig
from tests.sitl_mock.pilot import custom, flying_mock, m, take_off

pytestmark = [pytest.mark.integration, pytest.mark.slow]

BAXALL = Path(__file__).resolve().parents[2] / "sitl_mock" / "worlds" / "baxall"


def _get(url: str) -> tuple[bytes, dict[str, str]]:
    with urllib.request.urlopen(url, timeout=5) as response:
        return response.read(), dict(response.headers)


def test_video_capture_reads_a_changing_stream_while_flying() -> None:
    camera = CameraServerConfig(port=0, rate_hz=20.0, camera=CameraModel(640, 480))
    with flying_mock("px4", world=BAXALL, world_home_ne_m=(40.0, 80.0), camera=camera) as (
        thread,
        pilot,
    ):
        server = thread.vehicle.camera_server
        assert server is not None and server.port
        base = f"http://127.0.0.1:{server.port}"
        take_off(pilot, "px4", 25.0)
        hover = lambda: pilot.velocity(0, 0, 0)  # noqa: E731
        pilot.stream(1.2, hover)
        assert pilot.command(m.MAV_CMD_DO_SET_MODE, 1, 6, 0) == m.MAV_RESULT_ACCEPTED
        pilot.wait(lambda s: s.custom_mode == custom("px4", "OFFBOARD"), 3.0, "offboard", hover)
        _, first = _get(f"{base}/frame.jpg")

        # The reader thread only records; an assert there would end the thread, not the test.
        frames: list[np.ndarray] = []
        read_s: list[float] = []
        opened: list[bool] = []

        def read() -> None:
            cap = cv2.VideoCapture(f"{base}/stream.mjpg")
            opened.append(cap.isOpened())
            if not opened[0]:
                return
            t0 = time.monotonic()
            while time.monotonic() - t0 < 4.0:
                ok, frame = cap.read()
                if ok:
                    frames.append(frame)
            read_s.append(time.monotonic() - t0)
            cap.release()

        reader = threading.Thread(target=read)
        reader.start()
        pilot.stream(4.5, lambda: pilot.velocity(3.0, 0, 0))
        reader.join(10.0)
        pilot.stream(0.5, hover)
        meta, _ = _get(f"{base}/frame.json")
        last = json.loads(meta)

    assert not reader.is_alive(), "the stream reader did not finish within 10 s"
    assert opened == [True], "cv2.VideoCapture could not open the MJPEG stream"
    assert len(read_s) == 1
    fps = len(frames) / read_s[0]
    assert fps >= 10.0, f"{fps:.1f} frames/s"
    assert frames[0].shape == (480, 640, 3)
    change = float(np.mean(np.abs(frames[0].astype(np.int16) - frames[-1].astype(np.int16))))
    assert change > 10.0, f"mean pixel change {change:.1f} between first and last frame"
    # The side channel says where each frame was taken: it moved north about 12 m.
    north0 = float(first["X-Pose-World"].split(",")[0])
    assert last["pose_world"]["north_m"] - north0 > 8.0
    assert abs(last["pose_world"]["down_m"] + 25.0) < 1.0
    assert last["index"] > int(first["X-Frame-Index"])
