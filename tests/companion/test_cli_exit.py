"""``companion run`` as a process ends with its documented exit code after every
mission outcome (README "The application": 0 done, 4 ended early by a failsafe,
2 refused mission file), never by a signal.

The mock vehicle runs in a process of its own, the companion in another, exactly as
a user starts them. Before the fix, a run whose camera had been reopened (a video
file that looped) died at interpreter shutdown with "FATAL: exception not rethrown"
(SIGABRT, returncode -6): the reopened source's reader thread was never stopped.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from sitl_mock.testing import free_udp_port

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
BAXALL = ROOT / "sitl_mock" / "worlds" / "baxall"

# 12 m north at 5 m: about 35 s from start to the goal here.
SHORT = "name: exit-done\naltitude_m: 5\ncruise_m_s: 4\ngoal: [12, 0]\ngoal_tolerance_m: 2\n"
# 50 m north on a 60 mAh battery (the mock draws ~16 A in flight): the companion's
# low-battery failsafe (20 %) sends it home a few seconds into the transit.
FAR = "name: exit-abort\naltitude_m: 5\ncruise_m_s: 4\ngoal: [50, 0]\ngoal_tolerance_m: 2\n"
SMALL_BATTERY = ("--param", "BAT1_CAPACITY=60")


@dataclass(frozen=True)
class Mock:
    connect_url: str  # what the companion's --connect takes
    camera_url: str


@contextmanager
def mock_vehicle(*extra: str) -> Iterator[Mock]:
    """``sitl-mock run`` (PX4 flavour, the Baxall world and its camera) in its own process."""
    port = free_udp_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sitl_mock",
            "run",
            "--flavour",
            "px4",
            "--link",
            f"udpout:127.0.0.1:{port}",
            "--world",
            str(BAXALL),
            "--camera-port",
            "0",
            "--estimator-ready-s",
            "2",
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        ready = proc.stdout.readline()
        assert "ready" in ready, ready
        camera = proc.stdout.readline().strip()
        assert camera.startswith("camera: "), camera
        yield Mock(f"udpin://0.0.0.0:{port}", camera.removeprefix("camera: "))
    finally:
        proc.terminate()
        proc.wait(10)


def companion_run(
    tmp_path: Path, mission_text: str, connect_url: str, camera: str, *extra: str
) -> subprocess.CompletedProcess[str]:
    """``companion -v run`` with this mission, to the end (at most 150 s)."""
    mission = tmp_path / "mission.yaml"
    mission.write_text(mission_text)
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "companion",
            "-v",
            "run",
            "--connect",
            connect_url,
            "--camera",
            camera,
            "--mission",
            str(mission),
            *extra,
        ],
        capture_output=True,
        text=True,
        timeout=150,
    )


def assert_exited(done: subprocess.CompletedProcess[str], code: int) -> None:
    tail = done.stderr[-3000:]
    # A negative returncode is the signal that ended the process (-6 SIGABRT).
    assert done.returncode == code, f"returncode {done.returncode}\n{tail}"
    assert "FATAL" not in done.stderr, tail
    assert "Traceback" not in done.stderr, tail
    # The last resort in companion.cli was not needed: every thread had stopped.
    assert "still running after the run" not in done.stderr, tail


def looping_video(path: Path) -> Path:
    """One second of frames at 10 fps: the camera task reopens it again and again."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (320, 240))
    rng = np.random.default_rng(0)
    ground = rng.integers(0, 255, (240, 320, 3), np.uint8)
    for k in range(10):
        writer.write(np.roll(ground, 4 * k, axis=1))
    writer.release()
    return path


def test_a_mission_that_ends_done_exits_0(tmp_path: Path) -> None:
    with mock_vehicle() as mock:
        done = companion_run(tmp_path, SHORT, mock.connect_url, mock.camera_url)
    assert_exited(done, 0)
    assert done.stdout.splitlines()[-1].startswith("mission=done reached=true")


@pytest.mark.parametrize("camera", ["mjpeg", "looping-video-file"])
def test_a_mission_aborted_by_a_failsafe_exits_4(tmp_path: Path, camera: str) -> None:
    with mock_vehicle(*SMALL_BATTERY) as mock:
        source = mock.camera_url
        if camera == "looping-video-file":
            source = str(looping_video(tmp_path / "loop.avi"))
        done = companion_run(tmp_path, FAR, mock.connect_url, source)
    assert_exited(done, 4)
    assert done.stdout.splitlines()[-1].startswith("mission=aborted")
    assert "low battery" in done.stderr
    if camera == "looping-video-file":
        opened = done.stderr.count(f"{source}: opened, paced")
        assert opened >= 3, done.stderr[-3000:]  # reopened in flight
        # Every source the camera task opened was closed, the last one by run().
        assert done.stderr.count(f"{source}: closed") == opened, done.stderr[-3000:]


def test_a_refused_mission_file_exits_2(tmp_path: Path) -> None:
    with mock_vehicle() as mock:
        done = companion_run(
            tmp_path,
            "name: bad\ngoal: [12, 0]\naltitude_m: -5\n",
            mock.connect_url,
            mock.camera_url,
        )
    assert_exited(done, 2)
    assert done.stdout == ""
    assert "altitude_m: " in done.stderr


# A daemon thread that is inside cv2's read() when the interpreter shuts down is
# ended by pthread_exit through OpenCV's catch (...): SIGABRT (the bug this module
# guards against; without exit_with the script below dies with -6 most times here).
LEAKY_SCRIPT = """
import sys, threading, time, cv2
from companion.cli import exit_with

def spin():
    while True:
        capture = cv2.VideoCapture(sys.argv[1])
        while capture.read()[0]:
            pass

threading.Thread(target=spin, name="leaky-reader", daemon=True).start()
time.sleep(0.5)
print("result line", flush=True)
sys.exit(exit_with(4, grace_s=0.5))
"""


def test_a_thread_left_inside_opencv_cannot_turn_the_exit_into_a_signal(tmp_path: Path) -> None:
    video = looping_video(tmp_path / "loop.avi")
    done = subprocess.run(
        [sys.executable, "-c", LEAKY_SCRIPT, str(video)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 4, f"returncode {done.returncode}\n{done.stderr[-2000:]}"
    assert "FATAL" not in done.stderr
    assert done.stdout == "result line\n"  # flushed before the exit
    assert "still running after the run: 'leaky-reader' (daemon)" in done.stderr


# A worker thread stuck in a call that never returns (as a MAVSDK set_rate_* call did
# at 50 % packet loss): asyncio.run() would wait for it for ever at its end.
STUCK_SCRIPT = """
import asyncio, sys, threading
from companion.cli import exit_with, run_to_end

async def main() -> int:
    never = threading.Event()
    try:
        await asyncio.wait_for(asyncio.to_thread(never.wait), 0.5)
    except TimeoutError:
        pass
    print("result line", flush=True)
    return 4

sys.exit(exit_with(run_to_end(main()), grace_s=0.5))
"""


def test_a_worker_stuck_in_a_call_cannot_keep_the_run_from_exiting() -> None:
    done = subprocess.run(
        [sys.executable, "-c", STUCK_SCRIPT], capture_output=True, text=True, timeout=30
    )
    assert done.returncode == 4, f"returncode {done.returncode}\n{done.stderr[-2000:]}"
    assert done.stdout == "result line\n"
    assert "still running after the run" in done.stderr  # reported, then exited
