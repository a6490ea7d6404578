"""The unchanged ``companion run`` flown against a real ArduCopter SITL: the rig and
what the autopilot's own messages say about the flight.

:func:`rig` starts ArduCopter (:func:`simtools.arducopter.arducopter`), a
:class:`~simtools.arducopter.MavlinkTap` on its SERIAL0 (the companion's link)
and ``sitl-mock camera`` on its SERIAL1 (the mock's renderer posed by the real
vehicle), each in its own process as on a vehicle; :func:`start_companion` runs
``python -m companion run`` against them. :func:`flight_facts` reads the flight
from the tap: what the autopilot reported (HEARTBEAT, LOCAL_POSITION_NED,
EXTENDED_SYS_STATE) and what the companion sent it (stream requests, setpoints).
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import math
import sys
from collections.abc import AsyncIterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import yaml
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.runtime.config import WEIGHTS_DIR, CameraConfig
from simtools.arducopter import GUIDED, MavlinkTap, Sitl, arducopter
from simtools.broker import child_environment
from simtools.demo import DEFAULT_WORLD, DEFAULT_WORLD_HOME_NE_M, mock_camera_args
from simtools.processes import stop_process

SET_MESSAGE_INTERVAL = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND
IN_AIR = mavlink.MAV_LANDED_STATE_IN_AIR
# Frames per second of the following camera: 10, as a typical companion camera (and
# the rate the first real-ArduCopter flight used); it leaves more of the two cores to
# the companion than the mock's 15.
CAMERA_RATE_HZ = 10.0
# The pose rate the follower asks for on its own link: twice the companion's 20 Hz,
# so that a request that leaked onto the companion's link would show in its rate.
FOLLOWER_STREAM_HZ = 40.0


def companion_config(path: Path, camera: CameraConfig) -> Path:
    """``--config`` for the flights: the network trained on the mock's renders (what
    the follower's camera shows), one segmentation thread (2 cores, shared with the
    autopilot and the camera), and the camera the follower renders."""
    data = {
        "segmentation_weights": str(WEIGHTS_DIR / "canh-sim.onnx"),
        "segmentation_threads": 1,
        "camera": {
            "width_px": camera.width_px,
            "height_px": camera.height_px,
            "hfov_deg": camera.hfov_deg,
            "mount_pitch_deg": camera.mount_pitch_deg,
        },
    }
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


@contextlib.asynccontextmanager
async def camera_follower(
    connect: str,
    log_path: Path,
    camera: CameraConfig,
    world: Path = DEFAULT_WORLD,
    world_home_ne_m: tuple[float, float] = DEFAULT_WORLD_HOME_NE_M,
    rate_hz: float = CAMERA_RATE_HZ,
    stream_hz: float = FOLLOWER_STREAM_HZ,
) -> AsyncIterator[str]:
    """``sitl-mock camera`` following the autopilot at ``connect``; yields its MJPEG URL.
    Stopped with SIGINT; a non-zero exit raises (with the tail of its log)."""
    cmd = [
        "-m",
        "sitl_mock",
        "-v",
        "camera",
        "--world",
        str(world),
        "--world-home",
        f"{world_home_ne_m[0]},{world_home_ne_m[1]}",
        "--connect",
        connect,
        "--rate-hz",
        f"{rate_hz}",
        "--stream-hz",
        f"{stream_hz}",
        *mock_camera_args(camera),
    ]
    with log_path.open("wb") as err:
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            *cmd,
            stdout=asyncio.subprocess.PIPE,
            stderr=err,
            env=child_environment(),
        )
        try:
            assert proc.stdout is not None
            async with asyncio.timeout(30.0):
                line = (await proc.stdout.readline()).decode()
            if not line.startswith("camera: "):
                tail = (await asyncio.to_thread(log_path.read_text))[-2000:]
                raise RuntimeError(f"sitl-mock camera: {line!r}: {tail}")
            yield line.removeprefix("camera: ").strip()
        finally:
            await stop_process(proc)
    if proc.returncode != 0:
        tail = (await asyncio.to_thread(log_path.read_text))[-2000:]
        raise RuntimeError(f"sitl-mock camera exited {proc.returncode}: {tail}")


@dataclass
class Rig:
    """A running ArduCopter, the tap on its SERIAL0, the follower's camera URL."""

    sitl: Sitl
    tap: MavlinkTap
    camera_url: str
    workdir: Path
    config_path: Path

    @property
    def connect_url(self) -> str:
        """What ``companion run --connect`` is given."""
        return f"tcpout://127.0.0.1:{self.tap.port}"


@contextlib.asynccontextmanager
async def rig(workdir: Path, camera: CameraConfig | None = None) -> AsyncIterator[Rig]:
    """ArduCopter (default parameters, speed-up 1), its tap and the following camera,
    files in ``workdir``. The tap connects at once: the autopilot boots then."""
    cam = camera or CameraConfig()
    await asyncio.to_thread(workdir.mkdir, parents=True, exist_ok=True)
    config_path = companion_config(workdir / "companion.yaml", cam)
    async with arducopter(workdir / "sitl") as sitl:
        tap = await asyncio.to_thread(MavlinkTap(sitl.ports.serial0).start)
        try:
            async with camera_follower(
                f"tcpout://127.0.0.1:{sitl.ports.serial1}", workdir / "camera.log", cam
            ) as url:
                yield Rig(sitl, tap, url, workdir, config_path)
        finally:
            await asyncio.to_thread(tap.close)


async def start_companion(rig: Rig, *args: str) -> asyncio.subprocess.Process:
    """``python -m companion run --connect <tap> --camera <follower> --config ... ARGS``;
    its output in ``companion.log``."""
    out = (rig.workdir / "companion.log").open("wb")
    try:
        return await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "companion",
            "run",
            "--connect",
            rig.connect_url,
            "--camera",
            rig.camera_url,
            "--config",
            str(rig.config_path),
            "--log",
            str(rig.workdir / "flight.mcap"),
            *args,
            stdout=out,
            stderr=asyncio.subprocess.STDOUT,
            env=child_environment(),
        )
    finally:
        out.close()  # the child holds its own copy


@dataclass(frozen=True)
class TrackPoint:
    """LOCAL_POSITION_NED from the autopilot: local receive time s, metres NED."""

    time_s: float
    north_m: float
    east_m: float
    down_m: float


@dataclass(frozen=True)
class FlightFacts:
    """The flight as the autopilot's link carried it. Times: local monotonic seconds.

    ``interval_requests``: message ids the companion asked for by SET_MESSAGE_INTERVAL;
    ``data_stream_requests``: REQUEST_DATA_STREAM stream ids it started; ``armed_s`` /
    ``guided_s``: the first HEARTBEAT armed / armed in GUIDED (None: never);
    ``disarmed_s``: the first disarmed HEARTBEAT after ``armed_s``; ``in_air_s`` /
    ``landed_s``: EXTENDED_SYS_STATE in air, then on the ground after it.
    """

    interval_requests: frozenset[int]
    data_stream_requests: frozenset[int]
    armed_s: float | None
    guided_s: float | None
    disarmed_s: float | None
    in_air_s: float | None
    landed_s: float | None
    track: tuple[TrackPoint, ...]
    setpoint_times_s: tuple[float, ...]

    def position_rate_hz(self, from_s: float, to_s: float) -> float:
        """LOCAL_POSITION_NED per second on this link between two local times."""
        times = [p.time_s for p in self.track if from_s <= p.time_s <= to_s]
        if len(times) < 2:
            return 0.0
        return (len(times) - 1) / (times[-1] - times[0])

    def largest_setpoint_gap_s(self) -> float:
        return max((b - a for a, b in itertools.pairwise(self.setpoint_times_s)), default=math.inf)

    def reached_s(
        self, points_ne_m: Sequence[tuple[float, float]], tolerance_m: float
    ) -> list[float | None]:
        """For each point in order, the first time after the one before that the
        autopilot's position came within ``tolerance_m`` (horizontal); None: never."""
        times: list[float | None] = []
        after = -math.inf
        for north, east in points_ne_m:
            hit = next(
                (
                    p.time_s
                    for p in self.track
                    if p.time_s >= after
                    and math.hypot(p.north_m - north, p.east_m - east) <= tolerance_m
                ),
                None,
            )
            times.append(hit)
            after = math.inf if hit is None else hit
        return times


def flight_facts(tap: MavlinkTap) -> FlightFacts:
    """What the tap saw, read as :class:`FlightFacts`."""
    intervals = frozenset(
        round(m.msg.param1)
        for m in tap.sent("COMMAND_LONG")
        if m.msg.command == SET_MESSAGE_INTERVAL and m.msg.param2 > 0
    )
    streams = frozenset(
        int(m.msg.req_stream_id) for m in tap.sent("REQUEST_DATA_STREAM") if m.msg.start_stop
    )
    armed_s = guided_s = disarmed_s = None
    for m in tap.received("HEARTBEAT"):
        armed = bool(m.msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        if armed and armed_s is None:
            armed_s = m.time_s
        if armed and guided_s is None and m.msg.custom_mode == GUIDED:
            guided_s = m.time_s
        if not armed and armed_s is not None and disarmed_s is None:
            disarmed_s = m.time_s
    in_air_s = landed_s = None
    for m in tap.received("EXTENDED_SYS_STATE"):
        if m.msg.landed_state == IN_AIR and in_air_s is None:
            in_air_s = m.time_s
        if m.msg.landed_state == ON_GROUND and in_air_s is not None and landed_s is None:
            landed_s = m.time_s
    track = tuple(
        TrackPoint(m.time_s, float(m.msg.x), float(m.msg.y), float(m.msg.z))
        for m in tap.received("LOCAL_POSITION_NED")
    )
    setpoints = tuple(m.time_s for m in tap.sent("SET_POSITION_TARGET_LOCAL_NED"))
    return FlightFacts(
        intervals, streams, armed_s, guided_s, disarmed_s, in_air_s, landed_s, track, setpoints
    )


__all__ = [
    "FlightFacts",
    "Rig",
    "TrackPoint",
    "camera_follower",
    "companion_config",
    "flight_facts",
    "rig",
    "start_companion",
]
