"""``sitl-mock camera``: the mock's camera, posed by any autopilot's own telemetry.

A small client follows an autopilot's LOCAL_POSITION_NED and ATTITUDE over
MAVLink and the mock's :class:`~sitl_mock.camera_server.CameraServer` renders
the world from that pose: the same MJPEG stream, headers and renderer as
``sitl-mock run --camera-port``, with the vehicle flown by a real flight stack
(ArduCopter SITL) instead of the mock's dynamics.

* It asks for the two streams itself (SET_MESSAGE_INTERVAL, and again every
  :data:`REQUEST_EVERY_S` while one is missing): ArduCopter sends nothing but
  HEARTBEAT until a client asks, and its requested rates belong to the link
  they were asked on, so a link of its own (ArduCopter SITL's SERIAL1 or
  SERIAL2, TCP 5762/5763 + 10*I) leaves the companion's link as it is. It
  sends no HEARTBEAT: the autopilot never takes it for a ground station.
* ``X-Capture-Time-S`` is the autopilot's time since boot (``time_boot_ms``):
  the boot clock is the local clock minus the smallest (receive - boot) offset
  seen, so a late message never moves it later.
* The local NED origin (the EKF origin, where ArduCopter booted) sits at
  ``world_home_ne_m`` in the world, as ``sitl-mock run --world-home`` places the
  mock's home. The position is carried forward by its velocity to the moment of
  capture (at most :data:`MAX_EXTRAPOLATION_S`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.core.camera_model import Pose
from companion.core.sitemap import load_world
from sitl_mock.camera_server import CameraServer, CameraServerConfig, View
from sitl_mock.drift import Placement

log = logging.getLogger(__name__)

LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
REQUEST_EVERY_S = 2.0  # a stream not seen for this long is asked for again
MAX_EXTRAPOLATION_S = 0.2  # an older position is shown where it was, not carried on
RECONNECT_S = 0.5  # between tries to open the link (SITL opens SERIAL1 once it boots)
SILENT_RECONNECT_S = 5.0  # no message at all for this long: reopen the link
SOURCE_SYSTEM = 253  # not a ground station's 255, not the companion's


@dataclass(frozen=True)
class PositionSample:
    """LOCAL_POSITION_NED: ``time_boot_s`` autopilot seconds; metres and m/s, local NED."""

    time_boot_s: float
    position_ned_m: tuple[float, float, float]
    velocity_ned_m_s: tuple[float, float, float]


@dataclass(frozen=True)
class AttitudeSample:
    """ATTITUDE: ``time_boot_s`` autopilot seconds; angles in radians."""

    time_boot_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float


@dataclass(frozen=True)
class FollowConfig:
    """``connect``: where the autopilot is (``tcpout://HOST:PORT``, ``udpin://HOST:PORT``,
    ``udpout://HOST:PORT`` or pymavlink's ``tcp:HOST:PORT``...); ``stream_hz``: the rate
    asked for each stream; ``world_home_ne_m``: the NED origin in world metres (None:
    the world's centre)."""

    world: Path
    connect: str
    camera: CameraServerConfig = field(default_factory=CameraServerConfig)
    world_home_ne_m: tuple[float, float] | None = None
    stream_hz: float = 25.0

    def __post_init__(self) -> None:
        if not 1.0 <= self.stream_hz <= 200.0:
            raise ValueError(f"FollowConfig.stream_hz: must be 1..200, got {self.stream_hz}")
        pymavlink_url(self.connect)  # raises on a URL it cannot open


_SCHEMES = {"tcpout": "tcp", "tcp": "tcp", "tcpin": "tcpin", "udpin": "udpin", "udpout": "udpout"}


def pymavlink_url(url: str) -> str:
    """The pymavlink device string for a MAVSDK-style (``tcpout://H:P``) or pymavlink
    (``tcp:H:P``) URL; ValueError naming the URL otherwise."""
    scheme, sep, rest = url.partition(":")
    rest = rest.removeprefix("//")
    host, colon, port = rest.rpartition(":")
    if not sep or scheme not in _SCHEMES or not colon or not host or not port.isdigit():
        raise ValueError(
            f"--connect {url!r}: expected tcpout://HOST:PORT, udpin://HOST:PORT, "
            "udpout://HOST:PORT (or pymavlink's tcp:HOST:PORT)"
        )
    return f"{_SCHEMES[scheme]}:{host}:{port}"


class BootClock:
    """The autopilot's time since boot on the local monotonic clock.

    offset = min over messages of (local receive time - time_boot): transport delay
    only ever adds to it, so the smallest is the truest. A boot time that goes back
    by more than a second is a reboot: the offset starts afresh.
    """

    def __init__(self) -> None:
        self.offset_s: float | None = None
        self._last_boot_s = -math.inf

    def observe(self, time_boot_s: float, local_s: float) -> None:
        if time_boot_s < self._last_boot_s - 1.0:
            self.offset_s = None
        self._last_boot_s = time_boot_s
        offset = local_s - time_boot_s
        if self.offset_s is None or offset < self.offset_s:
            self.offset_s = offset

    def boot_s(self, local_s: float) -> float | None:
        """Autopilot seconds since boot at local monotonic ``local_s``; None before any message."""
        return None if self.offset_s is None else local_s - self.offset_s


def view_at(
    position: PositionSample | None,
    attitude: AttitudeSample | None,
    now_boot_s: float,
    placement: Placement,
) -> View:
    """The camera's view at autopilot time ``now_boot_s``: the last position carried
    forward by its velocity (0..MAX_EXTRAPOLATION_S), the last attitude, placed in the
    world. No position yet: on the ground at the origin; no attitude yet: level, north."""
    if position is None:
        ned, vel = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        dt = 0.0
    else:
        ned, vel = position.position_ned_m, position.velocity_ned_m_s
        dt = min(max(now_boot_s - position.time_boot_s, 0.0), MAX_EXTRAPOLATION_S)
    roll, pitch, yaw = (
        (0.0, 0.0, 0.0)
        if attitude is None
        else (attitude.roll_rad, attitude.pitch_rad, attitude.yaw_rad)
    )
    pose = Pose(
        ned[0] + vel[0] * dt + placement.home_north_m,
        ned[1] + vel[1] * dt + placement.home_east_m,
        min(ned[2] + vel[2] * dt, 0.0),  # the ground is the floor of the world
        roll,
        pitch,
        yaw,
    )
    return View(pose, (vel[0], vel[1]), now_boot_s)


class PoseFollower:
    """Follows one autopilot in a thread of its own (pymavlink blocks); the newest
    samples are read from any thread (each is replaced whole)."""

    def __init__(self, connect: str, stream_hz: float) -> None:
        self.device = pymavlink_url(connect)
        self.stream_hz = stream_hz
        self.clock = BootClock()
        self.position: PositionSample | None = None
        self.attitude: AttitudeSample | None = None
        self.requests_sent = 0
        self._seen_local_s: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="pose-follower", daemon=True)

    def start(self) -> PoseFollower:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def view(self, placement: Placement) -> View | None:
        """The view now; None until the autopilot's clock is known (its first stamped message)."""
        now_boot_s = self.clock.boot_s(time.monotonic())
        if now_boot_s is None:
            return None
        return view_at(self.position, self.attitude, now_boot_s, placement)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                conn = mavutil.mavlink_connection(
                    self.device, source_system=SOURCE_SYSTEM, retries=0, autoreconnect=False
                )
            except OSError as exc:
                log.debug("follower: %s not open yet: %s", self.device, exc)
                self._stop.wait(RECONNECT_S)
                continue
            log.info("follower: connected to %s", self.device)
            try:
                self._follow(conn)
            except (OSError, ConnectionError) as exc:
                log.warning("follower: link to %s lost: %s", self.device, exc)
            finally:
                with contextlib.suppress(OSError):
                    conn.close()

    def _follow(self, conn: Any) -> None:
        target: tuple[int, int] | None = None
        last_any_s = time.monotonic()
        last_request_s = -math.inf
        while not self._stop.is_set():
            msg = conn.recv_match(blocking=True, timeout=0.2)
            now = time.monotonic()
            if msg is None:
                if now - last_any_s > SILENT_RECONNECT_S:
                    raise ConnectionError(f"nothing heard for {SILENT_RECONNECT_S} s")
            else:
                last_any_s = now
                kind = msg.get_type()
                if kind == "HEARTBEAT" and target is None and msg.get_srcComponent() == 1:
                    target = (msg.get_srcSystem(), msg.get_srcComponent())
                elif kind in ("LOCAL_POSITION_NED", "ATTITUDE"):
                    self._note(msg, now)
            if target is not None and now - last_request_s >= REQUEST_EVERY_S:
                last_request_s = now
                self._request_missing(conn, target, now)

    def _note(self, msg: Any, local_s: float) -> None:
        boot_s = msg.time_boot_ms / 1000.0
        self.clock.observe(boot_s, local_s)
        self._seen_local_s[msg.get_msgId()] = local_s
        if msg.get_type() == "LOCAL_POSITION_NED":
            self.position = PositionSample(
                boot_s,
                (float(msg.x), float(msg.y), float(msg.z)),
                (float(msg.vx), float(msg.vy), float(msg.vz)),
            )
        else:
            self.attitude = AttitudeSample(
                boot_s, float(msg.roll), float(msg.pitch), float(msg.yaw)
            )

    def _request_missing(self, conn: Any, target: tuple[int, int], now: float) -> None:
        interval_us = 1e6 / self.stream_hz
        for msg_id in (LOCAL_POSITION_NED, ATTITUDE):
            if now - self._seen_local_s.get(msg_id, -math.inf) < REQUEST_EVERY_S / 2:
                continue
            conn.mav.command_long_send(
                target[0],
                target[1],
                mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                0,
                msg_id,
                interval_us,
                0,
                0,
                0,
                0,
                0,
            )
            self.requests_sent += 1


async def serve_camera(
    config: FollowConfig,
    shutdown: Awaitable[object],
    on_ready: Callable[[CameraServer], None] | None = None,
) -> None:
    """Follow the autopilot and serve its camera until ``shutdown`` completes;
    ``on_ready(server)`` is called once the HTTP port is bound."""
    world = await asyncio.to_thread(load_world, config.world)
    home = config.world_home_ne_m
    placement = Placement.centre(world) if home is None else Placement(world, *home)
    follower = PoseFollower(config.connect, config.stream_hz).start()
    server = CameraServer.from_view(config.camera, placement, lambda: follower.view(placement))
    try:
        async with asyncio.TaskGroup() as tg:
            serving = tg.create_task(server.run(shutdown), name="camera-server")
            bound = tg.create_task(server.bound.wait(), name="camera-bound")
            serving.add_done_callback(lambda _: bound.cancel())
            await asyncio.wait({serving, bound}, return_when=asyncio.FIRST_COMPLETED)
            if bound.done() and on_ready is not None:
                on_ready(server)
    finally:
        await asyncio.to_thread(follower.stop)


__all__ = [
    "AttitudeSample",
    "BootClock",
    "FollowConfig",
    "PoseFollower",
    "PositionSample",
    "pymavlink_url",
    "serve_camera",
    "view_at",
]
