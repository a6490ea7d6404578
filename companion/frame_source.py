"""Camera frame sources as async resources; the newest frame always wins.

* :class:`MjpegCamera` reads ``multipart/x-mixed-replace`` streams over HTTP
  (the mock's ``/stream.mjpg``, an IP camera's), decodes JPEG in a worker
  thread and passes the part headers ``X-Frame-Index`` and
  ``X-Capture-Time-S`` (vehicle seconds since boot) through. The mock's
  ``X-Pose-World`` header (its true pose) is deliberately never read: the
  companion knows only the autopilot's estimate.
* :class:`OpenCvCapture` opens whatever ``cv2.VideoCapture`` opens (a device
  index, a file, an RTSP URL) and reads it in its own thread.

:func:`open_frame_source` picks one from the source string. A slow consumer
never works on stale images: only the newest frame is kept, and frames it
never took are counted in ``frames_dropped``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from dataclasses import dataclass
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
        self._fresh = asyncio.Event()
        self._failure: BaseException | str | None = None
        self.frames_received = 0
        self.frames_dropped = 0

    def _deliver(self, frame: Frame) -> None:
        if self._fresh.is_set():
            self.frames_dropped += 1  # the consumer had not taken the previous one
        self._latest = frame
        self.frames_received += 1
        self._fresh.set()

    @property
    def ended(self) -> bool:
        """True once the source has ended (closed, garbled, end of file, device lost)."""
        return self._failure is not None

    async def next_frame(self) -> Frame:
        """The newest frame not returned before; LinkError if none comes in time."""
        try:
            async with asyncio.timeout(self.frame_timeout_s):
                await self._fresh.wait()
        except TimeoutError:
            reason = f"source ended: {self._failure}" if self._failure else "no frame in time"
            raise LinkError(self.url, f"{reason} ({self.frame_timeout_s} s)") from None
        self._fresh.clear()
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
            self._failure = repr(exc)
            log.warning("%s: stream ended: %r", self.url, exc)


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


class OpenCvCapture(_NewestFrame):
    """``cv2.VideoCapture(source)`` read in its own thread; newest frame wins.

    ``source``: a device index (``"0"``), a file path, or a URL OpenCV opens
    (RTSP, HTTP). Frames carry no capture time (``capture_time_s`` None).
    """

    def __init__(
        self, source: str, connect_timeout_s: float = 5.0, frame_timeout_s: float = 2.0
    ) -> None:
        super().__init__(source, connect_timeout_s, frame_timeout_s)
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
        self._thread = threading.Thread(target=self._read, name=f"camera {self.url}", daemon=True)
        self._thread.start()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._stop.set()
        if self._thread is not None:
            await asyncio.to_thread(self._thread.join, 5.0)
        if self._capture is not None:
            self._capture.release()

    def _read(self) -> None:
        assert self._loop is not None
        while not self._stop.is_set():
            ok, image = self._capture.read()
            if not ok or image is None:
                self._failure = "the source returned no frame (end of file or device lost)"
                log.warning("%s: %s", self.url, self._failure)
                return
            frame = Frame(np.asarray(image, np.uint8), time.monotonic(), self.frames_received)
            self._loop.call_soon_threadsafe(self._deliver, frame)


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
