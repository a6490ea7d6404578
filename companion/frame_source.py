"""Camera frame sources as async resources; the newest frame always wins.

* :class:`MjpegCamera` reads ``multipart/x-mixed-replace`` streams over HTTP
  (the mock's ``/stream.mjpg``, an IP camera's), decodes JPEG in a worker
  thread and passes the part headers ``X-Frame-Index`` and
  ``X-Capture-Time-S`` (vehicle seconds since boot) through. The mock's
  ``X-Pose-World`` header (its true pose) is deliberately never read: the
  companion knows only the autopilot's estimate.
* :class:`OpenCvCapture` opens whatever ``cv2.VideoCapture`` opens (a device
  index, a file, an RTSP URL) and reads it in its own thread. A video file
  plays at its own frame rate (OpenCV would hand its frames out as fast as
  they decode); a device or a stream paces itself and is read as it comes.

:func:`open_frame_source` picks one from the source string. A slow consumer
never works on stale images: only the newest frame is kept, and frames it
never took are counted in ``frames_dropped``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any
from urllib.parse import urlsplit

import cv2
import numpy as np
import numpy.typing as npt

from companion.errors import LinkError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Frame:
    """One decoded frame.

    Attributes:
        bgr: (H, W, 3) uint8.
        received_s: ``time.monotonic()`` when it arrived.
        index: the sender's frame counter; None if it sends none.
        capture_time_s: the sender's capture time in vehicle seconds since boot
            (the mock sends it); None when the camera sends none: the receiver
            then maps ``received_s`` through the autopilot's clock offset.
    """

    bgr: npt.NDArray[np.uint8]
    received_s: float
    index: int | None = None
    capture_time_s: float | None = None


class _NewestFrame:
    """The newest-frame-wins hand-over both sources share (event-loop side).

    ``_deliver`` keeps only the newest frame and counts the ones nobody took;
    ``next_frame`` waits for a frame not returned before. ``_failure`` says why a
    source ended (None while it runs).
    """

    def __init__(self, url: str, connect_timeout_s: float, frame_timeout_s: float) -> None:
        self.url = url
        self.connect_timeout_s = connect_timeout_s
        self.frame_timeout_s = frame_timeout_s
        self._latest: Frame | None = None
        self._unread = False  # _latest has not been returned yet
        self._wake = asyncio.Event()  # a frame came, or the source ended
        self._failure: BaseException | str | None = None
        self.frames_received = 0
        self.frames_dropped = 0

    def _deliver(self, frame: Frame) -> None:
        if self._unread:
            self.frames_dropped += 1  # the consumer had not taken the previous one
        self._latest = frame
        self._unread = True
        self.frames_received += 1
        self._wake.set()

    def _end(self, reason: str) -> None:
        """The source has ended: a waiting :meth:`next_frame` raises at once (after
        the last unread frame), rather than at its timeout."""
        self._failure = reason
        log.warning("%s: %s", self.url, reason)
        self._wake.set()

    @property
    def ended(self) -> bool:
        """True once the source has ended (closed, garbled, end of file, device lost)."""
        return self._failure is not None

    async def next_frame(self) -> Frame:
        """The newest frame not returned before.

        Raises:
            LinkError: the source has ended and every frame was returned (at once,
                ``ended`` then reads True), or no frame came within ``frame_timeout_s``.
        """
        if not self._unread and self._failure is None:
            try:
                async with asyncio.timeout(self.frame_timeout_s):
                    await self._wake.wait()
            except TimeoutError:
                raise LinkError(self.url, f"no frame in time ({self.frame_timeout_s} s)") from None
        self._wake.clear()
        if not self._unread:
            raise LinkError(self.url, f"source ended: {self._failure}")
        self._unread = False
        assert self._latest is not None
        return self._latest


class MjpegCamera(_NewestFrame):
    """``async with MjpegCamera(url) as cam: frame = await cam.next_frame()``.

    ``connect_timeout_s`` bounds the connection and the first headers;
    ``frame_timeout_s`` bounds the wait for each later frame (LinkError then).
    """

    def __init__(
        self, url: str, connect_timeout_s: float = 5.0, frame_timeout_s: float = 2.0
    ) -> None:
        parts = urlsplit(url)
        if parts.scheme != "http" or not parts.hostname:
            raise LinkError(url, "expected http://HOST:PORT/PATH")
        super().__init__(url, connect_timeout_s, frame_timeout_s)
        self._host = parts.hostname
        self._port = parts.port or 80
        self._path = parts.path or "/"
        self._reader_task: asyncio.Task[None] | None = None
        self._writer: asyncio.StreamWriter | None = None

    async def __aenter__(self) -> MjpegCamera:
        try:
            async with asyncio.timeout(self.connect_timeout_s):
                reader, writer = await asyncio.open_connection(self._host, self._port)
                writer.write(f"GET {self._path} HTTP/1.0\r\nHost: {self._host}\r\n\r\n".encode())
                await writer.drain()
                head = await reader.readuntil(b"\r\n\r\n")
        except (OSError, TimeoutError, asyncio.IncompleteReadError) as exc:
            raise LinkError(self.url, f"cannot open the stream: {exc!r}") from exc
        status = head.split(b"\r\n", 1)[0].decode("latin-1")
        boundary = _boundary(head)
        if " 200 " not in f"{status} " or boundary is None:
            writer.close()
            raise LinkError(self.url, f"not an MJPEG stream ({status})")
        self._writer = writer
        self._reader_task = asyncio.create_task(
            self._read(reader, boundary), name=f"camera {self.url}"
        )
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._reader_task is not None:
            self._reader_task.cancel()
            # wait() does not raise the reader's cancellation, so a cancellation of
            # whoever is leaving this block still propagates.
            await asyncio.wait([self._reader_task])
        if self._writer is not None:
            self._writer.close()
            with contextlib.suppress(OSError):
                await self._writer.wait_closed()

    async def _read(self, reader: asyncio.StreamReader, boundary: bytes) -> None:
        try:
            while True:
                await reader.readuntil(b"--" + boundary)
                headers = _headers(await reader.readuntil(b"\r\n\r\n"))
                length = int(headers.get("content-length", "0"))
                if length <= 0:
                    continue
                jpeg = await reader.readexactly(length)
                bgr = await asyncio.to_thread(_decode, jpeg)
                if bgr is None:
                    log.warning("%s: undecodable JPEG part dropped", self.url)
                    continue
                index = headers.get("x-frame-index")
                capture = headers.get("x-capture-time-s")
                self._deliver(
                    Frame(
                        bgr,
                        time.monotonic(),
                        int(index) if index else None,
                        float(capture) if capture else None,
                    )
                )
        except (OSError, asyncio.IncompleteReadError, asyncio.LimitOverrunError, ValueError) as exc:
            self._end(f"stream ended: {exc!r}")


def _decode(jpeg: bytes) -> npt.NDArray[np.uint8] | None:
    image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    return None if image is None else np.asarray(image, np.uint8)


def _headers(block: bytes) -> dict[str, str]:
    out = {}
    for line in block.decode("latin-1").split("\r\n"):
        name, sep, value = line.partition(":")
        if sep:
            out[name.strip().lower()] = value.strip()
    return out


def _boundary(head: bytes) -> bytes | None:
    content_type = _headers(head.split(b"\r\n", 1)[1]).get("content-type", "")
    if "multipart/x-mixed-replace" not in content_type:
        return None
    for part in content_type.split(";"):
        key, _, value = part.strip().partition("=")
        if key == "boundary" and value:
            return value.strip('"').removeprefix("--").encode()
    return None


def is_video_file(source: str) -> bool:
    """True when ``source`` names a video file, which :class:`OpenCvCapture` plays at
    its own frame rate; False for a device index or node, a URL (RTSP, HTTP) or a
    GStreamer pipeline, which deliver frames as they are captured."""
    return not source.isdigit() and "://" not in source and Path(source).is_file()


# A file whose frames carry no usable timestamp and whose header gives no rate.
FALLBACK_FPS = 30.0
# Further behind than this (a slow decode, a stalled machine), a file plays on at its
# rate from now instead of handing out the frames it is late for in a burst.
MAX_LAG_S = 0.5


class FilePacer:
    """When each frame of a video file is due, on the ``time.monotonic()`` clock.

    A frame's media time is its timestamp (``CAP_PROP_POS_MSEC``) where that grows
    from frame to frame, else the previous one's plus one period of ``fps`` (the
    file's ``CAP_PROP_FPS``; :data:`FALLBACK_FPS` where that is not positive). The
    first frame is due when it is read; each later one its media time after that.
    Pure arithmetic: the reader waits for the deadlines it returns.
    """

    def __init__(self, fps: float) -> None:
        self.period_s = 1.0 / (fps if math.isfinite(fps) and fps > 0 else FALLBACK_FPS)
        self._origin_s = 0.0  # the monotonic time of media time 0
        self._media_s: float | None = None  # the last frame's media time

    def due_s(self, timestamp_s: float, now_s: float) -> float:
        """The frame just read (``timestamp_s``: its position in the file, seconds;
        NaN unknown), read at ``now_s``: when to hand it over."""
        last = self._media_s
        if last is None:
            media = timestamp_s if math.isfinite(timestamp_s) else 0.0
            self._origin_s = now_s - media
        elif math.isfinite(timestamp_s) and timestamp_s > last:
            media = timestamp_s
        else:
            media = last + self.period_s
        self._media_s = media
        due = self._origin_s + media
        if now_s - due > MAX_LAG_S:
            self._origin_s = now_s - media
            due = now_s
        return due

    def end_s(self) -> float:
        """When the file ends: one period after its last frame was due."""
        last = self._media_s
        return self._origin_s + (0.0 if last is None else last + self.period_s)


class OpenCvCapture(_NewestFrame):
    """``cv2.VideoCapture(source)`` read in its own thread; newest frame wins.

    ``source``: a device index (``"0"``), a file path, or a URL OpenCV opens
    (RTSP, HTTP). A file (:func:`is_video_file`) is paced by :class:`FilePacer`,
    so it plays at its own rate and ends one period after its last frame; a
    device or a stream is read as fast as it delivers. Frames carry no capture
    time (``capture_time_s`` None).
    """

    def __init__(
        self, source: str, connect_timeout_s: float = 5.0, frame_timeout_s: float = 2.0
    ) -> None:
        super().__init__(source, connect_timeout_s, frame_timeout_s)
        self.paced = is_video_file(source)
        self._capture: Any = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None

    async def __aenter__(self) -> OpenCvCapture:
        self._loop = asyncio.get_running_loop()
        target: int | str = int(self.url) if self.url.isdigit() else self.url
        try:
            async with asyncio.timeout(self.connect_timeout_s):
                self._capture = await asyncio.to_thread(lambda: cv2.VideoCapture(target))
        except TimeoutError as exc:
            raise LinkError(self.url, "cannot open the camera: no answer in time") from exc
        if not self._capture.isOpened():
            raise LinkError(self.url, "cannot open the camera (OpenCV could not open it)")
        # Not a daemon: at interpreter shutdown Python 3.11 ends a daemon thread that
        # comes back from cv2's read() with pthread_exit, whose unwinding OpenCV's
        # catch(...) swallows: "FATAL: exception not rethrown", SIGABRT. The
        # interpreter waits for this one instead; it stops at the next frame.
        self._thread = threading.Thread(target=self._read, name=f"camera {self.url}")
        self._thread.start()
        log.info("%s: opened, %s", self.url, "paced by its timestamps" if self.paced else "unpaced")
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._stop.is_set():
            return  # closed before
        self._stop.set()
        if self._thread is None:
            if self._capture is not None:
                self._capture.release()
            return
        # The reader owns the capture and releases it: never release it under a
        # read still in progress (an RTSP read can block for many seconds).
        await asyncio.to_thread(self._thread.join, 5.0)
        if self._thread.is_alive():
            log.error("%s: the reader is still inside OpenCV after 5 s", self.url)
        else:
            log.info("%s: closed", self.url)

    def _hand(self, callback: Any, arg: object) -> bool:
        """Run ``callback(arg)`` on the event loop; False once the loop is gone."""
        assert self._loop is not None
        try:
            self._loop.call_soon_threadsafe(callback, arg)
        except RuntimeError:  # the loop was closed under us
            return False
        return True

    def _read(self) -> None:
        try:
            self._read_frames()
        finally:
            self._capture.release()

    def _read_frames(self) -> None:
        pacer = FilePacer(float(self._capture.get(cv2.CAP_PROP_FPS))) if self.paced else None
        index = 0
        while not self._stop.is_set():
            ok, image = self._capture.read()
            if not ok or image is None:
                # A file ends once its last frame has had its period.
                if pacer is not None and self._stop.wait(
                    max(0.0, pacer.end_s() - time.monotonic())
                ):
                    return
                self._hand(self._end, "the source returned no frame (end of file or device lost)")
                return
            if pacer is not None:
                position_s = float(self._capture.get(cv2.CAP_PROP_POS_MSEC)) / 1000.0
                due_s = pacer.due_s(position_s, time.monotonic())
                # A deadline, not a sleep: closing the source ends the wait at once.
                if self._stop.wait(max(0.0, due_s - time.monotonic())):
                    return
            frame = Frame(np.asarray(image, np.uint8), time.monotonic(), index)
            index += 1
            if not self._hand(self._deliver, frame):
                return


FrameSource = MjpegCamera | OpenCvCapture


def open_frame_source(
    source: str, connect_timeout_s: float = 5.0, frame_timeout_s: float = 2.0
) -> FrameSource:
    """The reader for ``source``: an ``http://`` URL is read as MJPEG by the
    companion's own client, which keeps the part headers (capture time) and says
    clearly when the server sends something else; anything else goes to OpenCV."""
    if source.startswith("http://"):
        return MjpegCamera(source, connect_timeout_s, frame_timeout_s)
    return OpenCvCapture(source, connect_timeout_s, frame_timeout_s)
