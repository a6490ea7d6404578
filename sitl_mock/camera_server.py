"""The mock's camera as a real network stream: MJPEG over HTTP, stills, per-frame pose.

Endpoints (HTTP/1.0, one request per connection):

* ``GET /stream.mjpg``: ``multipart/x-mixed-replace`` MJPEG, what OpenCV's
  ``VideoCapture("http://HOST:PORT/stream.mjpg")`` and browsers open. Each part
  carries ``X-Frame-Index``, ``X-Capture-Time-S`` (vehicle time since boot, the
  clock of MAVLink ``time_boot_ms``) and ``X-Pose-World`` headers. A slow client
  gets the newest frame each time it is ready (frames in between are skipped).
* ``GET /frame.jpg``: the newest frame, with the same headers.
* ``GET /frame.json``: the newest frame's index, capture time and true pose.
* ``GET /labels.png``: the ground-truth class-index image of the newest frame.

``X-Pose-World`` is ``north_m,east_m,down_m,roll_deg,pitch_deg,yaw_deg`` in the
world frame (x north, y east from the world's south-west corner, z down).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt

from companion.core.camera_model import CameraModel, Pose
from sitl_mock.drift import Placement
from sitl_mock.dynamics import VehicleState
from sitl_mock.render import CameraEffects, render_jpeg

log = logging.getLogger(__name__)

BOUNDARY = "frame"


@dataclass(frozen=True)
class CameraFrame:
    """One served frame. ``capture_time_s``: vehicle seconds since boot; ``pose``: world frame."""

    index: int
    capture_time_s: float
    capture_unix_s: float
    pose: Pose
    jpeg: bytes
    labels: npt.NDArray[np.uint8]

    def headers(self) -> dict[str, str]:
        p = self.pose
        pose = ",".join(
            f"{v:.4f}"
            for v in (
                p.north_m,
                p.east_m,
                p.down_m,
                math.degrees(p.roll_rad),
                math.degrees(p.pitch_rad),
                math.degrees(p.yaw_rad),
            )
        )
        return {
            "X-Frame-Index": str(self.index),
            "X-Capture-Time-S": f"{self.capture_time_s:.4f}",
            "X-Capture-Unix-S": f"{self.capture_unix_s:.4f}",
            "X-Pose-World": pose,
        }

    def meta(self) -> dict[str, object]:
        p = self.pose
        return {
            "index": self.index,
            "capture_time_s": round(self.capture_time_s, 4),
            "capture_unix_s": round(self.capture_unix_s, 4),
            "pose_world": {
                "north_m": p.north_m,
                "east_m": p.east_m,
                "down_m": p.down_m,
                "roll_deg": math.degrees(p.roll_rad),
                "pitch_deg": math.degrees(p.pitch_rad),
                "yaw_deg": math.degrees(p.yaw_rad),
            },
        }


@dataclass(frozen=True)
class CameraServerConfig:
    """``port`` 0 picks a free one; ``rate_hz``: frames rendered per second."""

    host: str = "127.0.0.1"
    port: int = 0
    rate_hz: float = 15.0
    camera: CameraModel = field(default_factory=CameraModel)
    effects: CameraEffects = field(default_factory=CameraEffects)
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.5 <= self.rate_hz <= 120.0:
            raise ValueError(f"CameraServerConfig.rate_hz: must be 0.5..120, got {self.rate_hz}")
        if not 0 <= self.port <= 65535:
            raise ValueError(f"CameraServerConfig.port: {self.port} is not a port")


StateSource = Callable[[], tuple[VehicleState, float]]
"""Returns the true state and the vehicle time (s since boot) at the moment of capture."""


@dataclass(frozen=True)
class View:
    """Where one frame is taken from: ``pose`` in the world frame, the ground velocity
    (north, east, m/s: the motion blur) and the capture time (vehicle s since boot)."""

    pose: Pose
    velocity_ne_m_s: tuple[float, float]
    time_s: float


ViewSource = Callable[[], View | None]
"""The view at the moment of capture; None while there is nothing to show yet."""


def truth_view(placement: Placement, source: StateSource, drag_per_s: float) -> ViewSource:
    """The mock's own view: its true state placed in the world (tilt from ``drag_per_s``)."""

    def view() -> View:
        truth, time_s = source()
        v = truth.velocity_ned_m_s
        return View(placement.world_pose(truth, drag_per_s), (float(v[0]), float(v[1])), time_s)

    return view


class CameraServer:
    """Renders the view at ``rate_hz`` in a worker thread and serves it over HTTP.

    ``drag_per_s`` is the airframe's ``KinematicLimits.drag_per_s`` (1/s): the view's
    tilt follows from it and the vehicle's acceleration. :meth:`from_view` serves
    any other view source (a real autopilot's pose: :mod:`sitl_mock.follow`).
    """

    def __init__(
        self,
        config: CameraServerConfig,
        placement: Placement,
        source: StateSource,
        drag_per_s: float,
    ) -> None:
        self._setup(config, placement, truth_view(placement, source, drag_per_s))

    @classmethod
    def from_view(
        cls, config: CameraServerConfig, placement: Placement, view: ViewSource
    ) -> CameraServer:
        """A server that renders whatever ``view`` returns (world frame, over ``placement``)."""
        server = cls.__new__(cls)
        server._setup(config, placement, view)
        return server

    def _setup(self, config: CameraServerConfig, placement: Placement, view: ViewSource) -> None:
        self.config = config
        self.placement = placement
        self._view = view
        self._latest: CameraFrame | None = None
        self._new_frame = asyncio.Condition()
        self.bound = asyncio.Event()
        self.port: int | None = None
        self._closing = False
        self._clients: set[asyncio.StreamWriter] = set()

    @property
    def latest(self) -> CameraFrame | None:
        return self._latest

    async def run(self, shutdown: Awaitable[object]) -> None:
        """Serve until ``shutdown`` completes; open streams are closed on the way out."""
        server = await asyncio.start_server(self._handle, self.config.host, self.config.port)
        self.port = int(server.sockets[0].getsockname()[1])
        self.bound.set()
        log.info("camera on http://%s:%d/stream.mjpg", self.config.host, self.port)
        try:
            async with asyncio.TaskGroup() as tg:
                producer = tg.create_task(self._produce(), name="camera-render")
                try:
                    await shutdown
                finally:
                    producer.cancel()
        finally:
            self.bound.clear()
            server.close()
            await self._close_clients()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(2.0):
                    await server.wait_closed()

    async def _close_clients(self) -> None:
        # Streams wait on the frame condition; wake them so that they see the flag and end.
        self._closing = True
        async with self._new_frame:
            self._new_frame.notify_all()
        for writer in list(self._clients):
            writer.close()

    def _render(self, index: int, view: View) -> CameraFrame:
        jpeg, frame = render_jpeg(
            self.placement.world,
            view.pose,
            self.config.camera,
            self.config.effects,
            view.velocity_ne_m_s,
            self.config.seed,
            index,
        )
        return CameraFrame(index, view.time_s, time.time(), view.pose, jpeg, frame.labels)

    async def _produce(self) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.config.rate_hz
        next_t = loop.time()
        index = 0
        while True:
            view = self._view()
            if view is not None:
                frame = await asyncio.to_thread(self._render, index, view)
                async with self._new_frame:
                    self._latest = frame
                    self._new_frame.notify_all()
                index += 1
            next_t += period
            delay = next_t - loop.time()
            if delay < -period:
                next_t = loop.time()  # rendering fell behind: keep the rate, do not burst
            await asyncio.sleep(max(delay, 0.0))

    async def _next_frame(self, after: int) -> CameraFrame:
        async with self._new_frame:
            await self._new_frame.wait_for(
                lambda: self._closing or (self._latest is not None and self._latest.index > after)
            )
            if self._closing or self._latest is None:
                raise ConnectionResetError("camera server shutting down")
            return self._latest

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._clients.add(writer)
        try:
            async with asyncio.timeout(5.0):
                head = await reader.readuntil(b"\r\n\r\n")
            method, path, _ = head.split(b"\r\n", 1)[0].decode("latin-1").split(" ", 2)
            path = path.split("?", 1)[0]
            if method != "GET":
                await _respond(writer, 405, "text/plain", b"only GET\n")
            elif path == "/stream.mjpg":
                await self._stream(writer)
            elif path in ("/frame.jpg", "/frame.json", "/labels.png"):
                frame = await self._next_frame(-1)
                if path == "/frame.jpg":
                    await _respond(writer, 200, "image/jpeg", frame.jpeg, frame.headers())
                elif path == "/frame.json":
                    body = json.dumps(frame.meta()).encode()
                    await _respond(writer, 200, "application/json", body, frame.headers())
                else:
                    _, png = cv2.imencode(".png", frame.labels)
                    await _respond(writer, 200, "image/png", bytes(png), frame.headers())
            else:
                await _respond(
                    writer,
                    404,
                    "text/plain",
                    b"try /stream.mjpg, /frame.jpg, /frame.json, /labels.png\n",
                )
        except (TimeoutError, ValueError, asyncio.IncompleteReadError, ConnectionError) as exc:
            log.debug("camera client dropped: %r", exc)
        finally:
            self._clients.discard(writer)
            writer.close()
            with contextlib.suppress(ConnectionError):
                await writer.wait_closed()

    async def _stream(self, writer: asyncio.StreamWriter) -> None:
        writer.write(
            (
                "HTTP/1.0 200 OK\r\n"
                f"Content-Type: multipart/x-mixed-replace; boundary={BOUNDARY}\r\n"
                "Cache-Control: no-cache\r\nConnection: close\r\n\r\n"
            ).encode()
        )
        await writer.drain()
        last = -1
        while True:
            frame = await self._next_frame(last)
            last = frame.index
            headers = {"Content-Type": "image/jpeg", "Content-Length": str(len(frame.jpeg))}
            headers.update(frame.headers())
            part = (
                f"--{BOUNDARY}\r\n" + "".join(f"{k}: {v}\r\n" for k, v in headers.items()) + "\r\n"
            )
            writer.write(part.encode() + frame.jpeg + b"\r\n")
            async with asyncio.timeout(10.0):
                await writer.drain()


async def _respond(
    writer: asyncio.StreamWriter,
    status: int,
    content_type: str,
    body: bytes,
    headers: dict[str, str] | None = None,
) -> None:
    reason = {200: "OK", 404: "Not Found", 405: "Method Not Allowed"}[status]
    extra = "".join(f"{k}: {v}\r\n" for k, v in (headers or {}).items())
    writer.write(
        (
            f"HTTP/1.0 {status} {reason}\r\nContent-Type: {content_type}\r\n"
            f"Content-Length: {len(body)}\r\n{extra}Connection: close\r\n\r\n"
        ).encode()
        + body
    )
    await writer.drain()
