"""The OpenCV frame source: a video file plays at its own frame rate, a stream as it comes.

The files are written here with ``cv2.VideoWriter`` (MJPG in AVI, which this OpenCV
writes and reads back with exact timestamps: frame k at k / fps).
"""

from __future__ import annotations

import asyncio
import itertools
import math
import statistics
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from companion.errors import LinkError
from companion.frame_source import FALLBACK_FPS, FilePacer, OpenCvCapture, is_video_file

pytestmark = [pytest.mark.integration]

SIZE = (64, 48)  # width, height


def write_video(path: Path, frames: int, fps: float) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, SIZE)
    assert writer.isOpened()
    for k in range(frames):
        # Frame k is grey level 8k: the order they arrive in can be read back.
        writer.write(np.full((SIZE[1], SIZE[0], 3), 8 * k, np.uint8))
    writer.release()
    return path


def grey(frame_bgr: np.ndarray) -> int:
    return round(float(np.mean(frame_bgr)) / 8)


async def test_a_video_file_plays_at_its_own_frame_rate(tmp_path: Path) -> None:
    video = write_video(tmp_path / "ten-fps.avi", frames=30, fps=10.0)
    async with OpenCvCapture(str(video)) as cam:
        assert cam.paced
        frames = [await cam.next_frame() for _ in range(30)]
        # The end comes one period after the last frame, and at once, not after
        # the 2-s frame timeout.
        with pytest.raises(LinkError, match="source ended"):
            await cam.next_frame()
        ended_s = time.monotonic()
        assert cam.ended
    assert [f.index for f in frames] == list(range(30))
    assert [grey(f.bgr) for f in frames] == list(range(30))
    assert cam.frames_dropped == 0
    arrivals = [f.received_s for f in frames]
    steps = [b - a for a, b in itertools.pairwise(arrivals)]
    # 29 periods of 0.1 s from the first frame to the last (OpenCV alone: ~10 ms).
    assert arrivals[-1] - arrivals[0] >= 2.7
    assert statistics.median(steps) == pytest.approx(0.1, abs=0.01)
    assert min(steps) > 0.05 and max(steps) < 0.25, steps
    assert 0.05 < ended_s - arrivals[-1] < 0.5


async def test_closing_a_paced_file_stops_its_reader_at_once(tmp_path: Path) -> None:
    video = write_video(tmp_path / "slow.avi", frames=20, fps=1.0)
    async with OpenCvCapture(str(video)) as cam:
        await cam.next_frame()
        readers = [t for t in threading.enumerate() if t.name == f"camera {video}"]
        assert len(readers) == 1
        t0 = time.monotonic()
    # The reader was waiting for a deadline 1 s away; the close does not wait for it.
    assert time.monotonic() - t0 < 0.5
    assert not readers[0].is_alive()


async def test_a_source_that_is_not_a_file_is_not_paced(tmp_path: Path) -> None:
    # An image sequence is what OpenCV reads as a stream of its own (as a device or
    # RTSP): nothing slows it down.
    for k in range(30):
        cv2.imwrite(str(tmp_path / f"f{k:02d}.png"), np.full((48, 64, 3), 8 * k, np.uint8))
    pattern = str(tmp_path / "f%02d.png")
    async with OpenCvCapture(pattern) as cam:
        assert not cam.paced
        t0 = time.monotonic()
        seen = []
        while True:
            try:
                seen.append(grey((await cam.next_frame()).bgr))
            except LinkError:
                break
        elapsed_s = time.monotonic() - t0
    # Newest wins, so a fast reader may drop some; the last is always there.
    assert seen[-1] == 29
    assert elapsed_s < 1.5  # paced at FALLBACK_FPS it would take ~1 s more than that


def test_what_counts_as_a_video_file(tmp_path: Path) -> None:
    video = write_video(tmp_path / "v.avi", frames=2, fps=10.0)
    assert is_video_file(str(video))
    assert not is_video_file(str(tmp_path / "missing.avi"))
    assert not is_video_file("0")
    assert not is_video_file("/dev/null")  # a device node
    assert not is_video_file("rtsp://127.0.0.1:8554/cam")
    assert not is_video_file(str(tmp_path / "f%02d.png"))


def test_the_pacer_follows_timestamps_then_the_rate() -> None:
    pacer = FilePacer(fps=10.0)
    # First frame read at t = 100 s with timestamp 0: due at once.
    assert pacer.due_s(0.0, now_s=100.0) == pytest.approx(100.0)
    # Read early (the decode took 1 ms): due at its timestamp after the first.
    assert pacer.due_s(0.1, now_s=100.001) == pytest.approx(100.1)
    assert pacer.due_s(0.25, now_s=100.101) == pytest.approx(100.25)
    # A timestamp that does not grow (NaN, or repeated): one period of 10 fps on.
    assert pacer.due_s(math.nan, now_s=100.251) == pytest.approx(100.35)
    assert pacer.due_s(0.35, now_s=100.351) == pytest.approx(100.45)
    # The file ends one period after its last frame.
    assert pacer.end_s() == pytest.approx(100.55)


def test_the_pacer_without_a_rate_and_when_far_behind() -> None:
    pacer = FilePacer(fps=0.0)  # the header gives none
    assert pacer.period_s == pytest.approx(1.0 / FALLBACK_FPS)
    # A first frame with no timestamp counts from media time 0.
    assert pacer.due_s(math.nan, now_s=5.0) == pytest.approx(5.0)
    assert pacer.due_s(math.nan, now_s=5.0) == pytest.approx(5.0 + 1.0 / 30.0)
    # Two seconds late: due now, and the next frame one period after now.
    pacer = FilePacer(fps=10.0)
    pacer.due_s(0.0, now_s=0.0)
    assert pacer.due_s(0.1, now_s=2.1) == pytest.approx(2.1)
    assert pacer.due_s(0.2, now_s=2.101) == pytest.approx(2.2)
    # 0.4 s late (under the 0.5 s limit): still due on the original schedule.
    assert pacer.due_s(0.3, now_s=2.7) == pytest.approx(2.3)


def test_each_frame_source_stops_its_thread(tmp_path: Path) -> None:
    video = write_video(tmp_path / "v.avi", frames=5, fps=50.0)

    async def main() -> None:
        async with OpenCvCapture(str(video)) as cam:
            await cam.next_frame()

    asyncio.run(main())
    assert not [t for t in threading.enumerate() if t.name.startswith("camera ")]


async def test_a_second_close_does_nothing(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    video = write_video(tmp_path / "v.avi", frames=5, fps=50.0)
    caplog.set_level("INFO", logger="companion.frame_source")
    cam = OpenCvCapture(str(video))
    async with cam:
        await cam.next_frame()
    await cam.__aexit__(None, None, None)
    assert [r.getMessage() for r in caplog.records if r.levelname == "INFO"] == [
        f"{video}: opened, paced by its timestamps",
        f"{video}: closed",
    ]
