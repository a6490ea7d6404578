"""``companion run``: camera -> gate -> segmentation -> cost map -> planner -> setpoints.

One walk from a frame to a setpoint, every arrow a latest-wins slot::

    camera task      frame source (newest wins) --Frame + vehicle capture time--> [frames]
    pose tasks       LOCAL_POSITION_NED, ATTITUDE (time_boot_ms) --> PoseBuffer (3 s)
    perception task  [frames] + pose at capture time -> worker thread:
                     gate -> segment (ONNX Runtime) -> fuse -> planning map --> [maps]
    planner task     10 Hz: [maps] + newest pose + target -> worker thread:
                     planner.step --> [commands] (Command, stamped)
    setpoint task    20 Hz on the event loop: [commands]; older than the TTL ->
                     zero velocity; older than hold_after_s -> hold + abort
    watchdogs        camera age, link state, battery, fence, admissibility
    mission task     the state machine (:mod:`companion.runtime.mission_runner`);
                     when it ends, every other task is cancelled

Everything runs under one root ``asyncio.TaskGroup``; every task is named;
the event loop only awaits (inference, fusion and planning run in two
single-thread executors). Failsafes read ages, not flags.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import statistics
import time
from collections import deque
from collections.abc import Awaitable, Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, is_dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from companion.core.camera_model import Pose
from companion.core.geodesy import geodetic_to_ned, ned_to_geodetic
from companion.core.grid import GridSpec
from companion.core.sitemap import World, load_world
from companion.core.taxonomy import class_index
from companion.errors import CompanionError, ConfigError, LinkError
from companion.frame_source import Frame, FrameSource, open_frame_source
from companion.link import LinkConfig, VehicleLink
from companion.mapping.config import CostMapConfig
from companion.mapping.costs import CostProfile, get_profile
from companion.mapping.fusion import CostMap, empty_costmap
from companion.mapping.inflation import to_planning_map
from companion.mapping.pipeline import PerceptionConfig, PerceptionState, perceive
from companion.mapping.planning_map import PlanningMap
from companion.mapping.static import static_layer
from companion.perception.gate import GateWeights
from companion.perception.segmenter import Segmenter
from companion.planning.critics import objective_weights
from companion.planning.dwa import DwaConfig, DwaState
from companion.planning.global_planner import GlobalConfig
from companion.planning.planner import PlannerConfig, PlannerInputs, PlannerState
from companion.planning.planner import step as planner_step
from companion.runtime.autopilot import Autopilot, BodyVelocity
from companion.runtime.config import AppConfig
from companion.runtime.flightlog import FlightLog
from companion.runtime.mission_runner import MissionRunner, Phase
from companion.runtime.notify import Notifier, watchdog_task
from companion.runtime.slots import LatestSlot
from companion.runtime.telemetry import VehicleTelemetry

if TYPE_CHECKING:
    from companion.mqtt.messages import Progress
from companion.runtime.timebase import (
    ClockOffset,
    PoseBuffer,
    PoseEstimate,
    PositionSample,
)
from mission.model import Mission, PointNE, point_in_polygon

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunOptions:
    """What one ``companion run`` flies.

    Attributes:
        connect_url: MAVSDK URL of the autopilot.
        camera_source: what OpenCV opens, or an MJPEG URL.
        mission: the validated mission; None flies only what arrives over MQTT
            (``config.mqtt.broker_url`` must then be set).
        config: application settings.
        world: a site map used as the prior for unseen cells; None starts from
            the prior cost.
        log_path: the MCAP flight log; None writes none.
        link_stream_timeout_s: how long the link waits for each telemetry stream.
    """

    connect_url: str
    camera_source: str
    mission: Mission | None
    config: AppConfig = field(default_factory=AppConfig)
    world: Path | None = None
    log_path: Path | None = None
    link_stream_timeout_s: float = 60.0


@dataclass(frozen=True)
class TimedFrame:
    """A frame and its capture time in vehicle seconds (None: not mappable yet)."""

    frame: Frame
    capture_vehicle_s: float | None


@dataclass(frozen=True)
class MapSnapshot:
    """An immutable planning map and the vehicle time of the newest frame in it."""

    pmap: PlanningMap
    time_s: float


@dataclass(frozen=True)
class Command:
    """One planner decision. ``issued_s``: local monotonic seconds."""

    forward_m_s: float
    yawspeed_rad_s: float
    issued_s: float
    admissible: bool
    reason: str | None = None


@dataclass(frozen=True)
class RunResult:
    """What the run did. Distances metres, times milliseconds where named so."""

    mission_state: str
    reached: bool
    flight_m: float
    frames: int
    keyframes: int
    perception_ms_p50: float | None
    setpoint_gap_ms_max: float | None
    frames_dropped: int
    events: tuple[str, ...]

    def line(self) -> str:
        """The last line ``companion run`` prints."""

        def opt(x: float | None) -> str:
            return "nan" if x is None else f"{x:.1f}"

        return (
            f"mission={self.mission_state} reached={str(self.reached).lower()} "
            f"flight_m={self.flight_m:.1f} keyframes={self.keyframes}/{self.frames} "
            f"perception_ms_p50={opt(self.perception_ms_p50)} "
            f"setpoint_gap_ms_max={opt(self.setpoint_gap_ms_max)}"
        )


# ------------------------------------------------------------------ pure steps


def mission_grid(mission: Mission, resolution_m: float, margin_m: float) -> GridSpec:
    """A NED grid covering the geofence (or home and the targets) plus a margin."""
    if mission.geofence is not None:
        pts = [(p.north_m, p.east_m) for p in mission.geofence.polygon]
    else:
        pts = [(0.0, 0.0), *((p.north_m, p.east_m) for p in mission.targets)]
    arr = np.asarray(pts, np.float64)
    lo = arr.min(axis=0) - margin_m
    hi = arr.max(axis=0) + margin_m
    return GridSpec.covering(
        float(lo[0]), float(lo[1]), float(hi[0] - lo[0]), float(hi[1] - lo[1]), resolution_m
    )


def mission_static_obstacles(mission: Mission, grid: GridSpec) -> npt.NDArray[np.bool_]:
    """Cells the planner must never enter: outside the fence, inside no-fly polygons."""
    fence = (
        None
        if mission.geofence is None
        else [(p.north_m, p.east_m) for p in mission.geofence.polygon]
    )
    zones = tuple([(p.north_m, p.east_m) for p in zone] for zone in mission.no_fly)
    return static_layer(grid, fence, zones)


def seed_with_world(
    cmap: CostMap,
    world: World,
    world_home_ne_m: tuple[float, float],
    profile: CostProfile,
    weight: float = 1.0,
) -> CostMap:
    """The site map as a prior: every cell it covers starts with its class's cost,
    worth ``weight`` observations (camera evidence then takes over)."""
    g = cmap.grid
    ii, jj = np.mgrid[0 : g.rows, 0 : g.cols]
    north, east = g.centre(ii, jj)
    row, col, inside = world.pixel_of(north + world_home_ne_m[0], east + world_home_ne_m[1])
    h, w = world.labels.shape
    labels = world.labels[np.clip(row, 0, h - 1), np.clip(col, 0, w - 1)]
    cost = profile.costs[labels].astype(np.float32)
    seeded = np.where(inside, weight, 0.0).astype(np.float32)
    return replace(
        cmap,
        cost_sum=(cmap.cost_sum + np.where(inside, cost * weight, 0.0)).astype(np.float32),
        weight=(cmap.weight + seeded).astype(np.float32),
    )


def _candidate(c: Any) -> dict[str, Any]:
    raw = asdict(c) if is_dataclass(c) and not isinstance(c, type) else dict(vars(c))
    out: dict[str, Any] = {}
    for key, value in raw.items():
        if key == "speed_m_s":
            out["forward_m_s"] = float(value)
        elif key == "yawrate_rad_s":
            out["yawspeed_deg_s"] = math.degrees(float(value))
        elif isinstance(value, dict):
            out[key] = {str(k): float(v) for k, v in value.items()}
        elif isinstance(value, int | float):
            out[key] = float(value)
    out.setdefault("total", out.get("objective", 0.0))
    if "scores" not in out:
        out["scores"] = {
            k: v
            for k, v in out.items()
            if k not in ("forward_m_s", "yawspeed_deg_s", "total", "objective")
            and isinstance(v, float)
        }
    return out


def _png_b64(image: npt.NDArray[np.uint8]) -> str:
    import base64

    import cv2

    ok, buf = cv2.imencode(".png", image)
    return base64.b64encode(buf.tobytes()).decode("ascii") if ok else ""


# ------------------------------------------------------------------ the app


class Application:
    """The running program: resources are entered by :func:`run`, tasks by :meth:`serve`."""

    def __init__(
        self,
        options: RunOptions,
        link: VehicleLink,
        autopilot: Autopilot,
        camera: Any,
        segmenter: Segmenter,
        gate: GateWeights | None,
        flight_log: FlightLog | None,
        telemetry: VehicleTelemetry | None = None,
        takeover: bool = False,
        notifier: Notifier | None = None,
    ) -> None:
        if options.mission is None:
            raise ConfigError("mission", "an Application flies one mission: none given")
        if options.mission.frame != "local_ned":
            raise ConfigError("mission.frame", "a global-frame mission: resolve it (local_mission)")
        self.options = options
        self.mission: Mission = options.mission
        self.config = mission_app_config(options.config, self.mission)
        self.link = link
        # The vehicle's telemetry outlives a mission (run() owns it in service mode).
        self.telemetry = telemetry if telemetry is not None else VehicleTelemetry(link)
        # True: the vehicle is in the air under this companion's command (a mission
        # replaced in flight); the runner takes over from the air instead of arming.
        self.takeover = takeover
        # pause: zero velocity in transit, offboard kept, until resume (the MQTT command).
        self.paused = False
        # Called with every /mission transition and /events entry (the MQTT events).
        self.listeners: list[Callable[[str, dict[str, Any]], None]] = []
        self.autopilot = autopilot
        self.camera = camera
        self.segmenter = segmenter
        self.gate = gate
        self.flight_log = flight_log
        self.frames: LatestSlot[TimedFrame] = LatestSlot("frames")
        self.maps: LatestSlot[MapSnapshot] = LatestSlot("maps")
        self.commands: LatestSlot[Command] = LatestSlot("commands")
        self.profile = mission_profile(self.mission)
        self.cm_config = CostMapConfig()
        self.camera_model = self.config.camera.model()
        self.grid = mission_grid(
            self.mission, self.config.map_resolution_m, self.config.map_margin_m
        )
        self.static = mission_static_obstacles(self.mission, self.grid)
        self.runner = MissionRunner(self)
        self.perception_pool = ThreadPoolExecutor(1, thread_name_prefix="perception")
        self.planner_pool = ThreadPoolExecutor(1, thread_name_prefix="planner")
        # What the watchdogs and the result read (written on the event loop only).
        self.last_frame_local_s: float | None = None
        self.flight_m = 0.0
        self._last_ne: tuple[float, float] | None = None
        self.frames_seen = 0
        self.frames_without_pose = 0
        self.keyframes = 0
        self.perception_ms: deque[float] = deque(maxlen=5000)
        self.setpoint_gaps_ms: deque[float] = deque(maxlen=20000)
        self.last_admissible_s: float | None = None
        self.last_perception_s: float | None = None
        self.events: list[str] = []
        # systemd's notify socket (run()'s, one per process): STATUS= per transition.
        # READY=1, WATCHDOG=1 and STOPPING=1 are run()'s, not a mission's.
        self.notifier = notifier if notifier is not None else Notifier(None)

    # ----------------------------------------------------------- telemetry
    @property
    def poses(self) -> PoseBuffer:
        return self.telemetry.poses

    @property
    def clock(self) -> ClockOffset:
        return self.telemetry.clock

    @property
    def connected(self) -> bool:
        return self.telemetry.connected

    @property
    def armed(self) -> bool:
        return self.telemetry.armed

    @property
    def battery_pct(self) -> float | None:
        return self.telemetry.battery_pct

    @property
    def flight_mode(self) -> str:
        return self.telemetry.flight_mode

    # ----------------------------------------------------------- logging
    def record(self, channel: str, payload: dict[str, Any]) -> None:
        """One flight-log message, stamped with its payload's ``time_s`` (vehicle seconds)."""
        if channel == "/mission":  # a transition: `systemctl status` shows the newest
            self.notifier.status(f"mission {payload['to_state']}: {payload['reason']}")
        if self.flight_log is not None:
            self.flight_log.write(channel, float(payload["time_s"]), payload)
        if channel in ("/mission", "/events"):
            for listener in self.listeners:
                listener(channel, payload)

    def event(self, kind: str, severity: str, message: str) -> None:
        """A failsafe, warning or notice: logged, kept for the result, written to the log."""
        level = {"info": logging.INFO, "warning": logging.WARNING}.get(severity, logging.ERROR)
        log.log(level, "%s: %s", kind, message)
        self.events.append(f"{kind}: {message}")
        self.record(
            "/events",
            {
                "time_s": self.vehicle_now_s(),
                "kind": kind,
                "severity": severity,
                "message": message,
            },
        )

    def vehicle_now_s(self) -> float:
        """Vehicle seconds now (mapped through the clock offset; local time before that)."""
        return self.telemetry.vehicle_now_s()

    # ----------------------------------------------------------- tasks
    async def serve(self, shutdown: asyncio.Event) -> RunResult:
        """Run every task under one TaskGroup until the mission ends or ``shutdown``.

        A mission that fails for a reason the companion names (a refusal, a step
        that never completed, a lost camera: :class:`CompanionError`) has already
        left through the hold path; it ends ``aborted`` with its result. Anything
        else is a bug and propagates.
        """
        self.telemetry.position_listeners.append(self._take_position)
        try:
            await self._serve(shutdown)
        except* CompanionError as group:
            for exc in group.exceptions:
                log.error("mission ended: %s", exc)
        finally:
            self.telemetry.position_listeners.remove(self._take_position)
        return self.result()

    async def _serve(self, shutdown: asyncio.Event) -> None:
        async with asyncio.TaskGroup() as tg:
            # The telemetry readers (pose, status, streams) run in run()'s root group.
            background = [
                tg.create_task(self._camera(), name="camera"),
                tg.create_task(self._perception(), name="perception"),
                tg.create_task(self._planner(), name="planner"),
                tg.create_task(self._setpoints(), name="setpoints"),
                tg.create_task(self._watchdogs(), name="watchdogs"),
                tg.create_task(self._costmap_log(), name="costmap-log"),
            ]
            stopper = tg.create_task(self._stop_on(shutdown), name="shutdown")
            mission = tg.create_task(self.runner.run(), name="mission")
            try:
                await mission
            finally:
                stopper.cancel()
                for task in background:
                    task.cancel()

    async def _stop_on(self, shutdown: asyncio.Event) -> None:
        await shutdown.wait()
        self.runner.request_abort("shutdown requested (signal)")

    def close(self) -> None:
        """Stop the worker threads (the mission is over, or was never flown)."""
        self.perception_pool.shutdown(wait=False, cancel_futures=True)
        self.planner_pool.shutdown(wait=False, cancel_futures=True)

    # ----------------------------------------------------------- flight handle (MQTT)
    def mission_state(self) -> str:
        """The runner's phase, or ``paused`` while a pause holds the vehicle in transit."""
        if self.paused and self.runner.phase is Phase.TRANSIT:
            return "paused"
        return self.runner.phase.value

    def progress(self) -> Progress:
        """Distances (metres, from the estimate) to the goal and the current target."""
        from companion.mqtt.messages import Progress

        pose = self.poses.latest()
        total = len(self.mission.targets)
        if pose is None:
            return Progress(None, None, self.runner.targets_done, total)
        p = pose.pose_ned
        goal = self.mission.targets[-1]
        target = self.runner.target_ne_m
        return Progress(
            math.hypot(p.north_m - goal.north_m, p.east_m - goal.east_m),
            None if target is None else math.hypot(p.north_m - target[0], p.east_m - target[1]),
            self.runner.targets_done,
            total,
        )

    def cost_under(self, north_m: float, east_m: float) -> float | None:
        """Cost 0..1 of the newest planning map at a NED point; None without a map or off it."""
        snap = self.maps.peek()
        if snap is None:
            return None
        g = snap.value.pmap.grid
        i, j, inside = g.cells(np.asarray(north_m), np.asarray(east_m))
        if not bool(inside):
            return None
        return float(snap.value.pmap.cost[int(i), int(j)])

    def command(self, name: str, reason: str) -> str | None:
        """An operator's command (MQTT): None when carried out or requested, else why not.

        abort -> hold and abort; rtl -> return to launch; land -> hold, then land;
        pause -> zero velocity in transit (offboard kept) until resume; replace -> hold
        and abort, for a mission that takes over from the air.
        """
        runner = self.runner
        phase = runner.phase
        if phase in (Phase.DONE, Phase.ABORTED):
            return f"the mission has ended ({phase.value})"
        if name == "pause":
            if phase is not Phase.TRANSIT:
                return f"pause acts in transit only (now {phase.value})"
            self.paused = True
            self.event("pause", "info", reason)
        elif name == "resume":
            if not self.paused:
                return "not paused"
            self.paused = False
            self.event("resume", "info", reason)
        elif name == "abort":
            runner.request_abort(reason)
        elif name == "rtl":
            runner.request_rtl(reason, kind="rtl command")
        elif name == "land":
            runner.request_end("land command", reason, end_action="land")
        elif name == "replace":
            if runner.landing:
                return "a landing or a return to launch is under way"
            if not phase.flying and phase is not Phase.PREFLIGHT and phase is not Phase.ARM:
                return f"cannot replace in phase {phase.value}"
            runner.request_hold("replaced", reason)
        else:
            return f"unknown command {name!r}"
        return None

    def result(self) -> RunResult:
        return RunResult(
            mission_state=self.runner.phase.value,
            reached=self.runner.reached,
            flight_m=self.flight_m,
            frames=self.frames_seen,
            keyframes=self.keyframes,
            perception_ms_p50=statistics.median(self.perception_ms) if self.perception_ms else None,
            setpoint_gap_ms_max=max(self.setpoint_gaps_ms) if self.setpoint_gaps_ms else None,
            frames_dropped=self.frames.overwritten + int(getattr(self.camera, "frames_dropped", 0)),
            events=tuple(self.events),
        )

    def _take_position(self, sample: PositionSample) -> None:
        """The flown distance, from the estimate, while armed in a flying phase."""
        if self.armed and self.runner.phase.flying:
            here = (sample.north_m, sample.east_m)
            if self._last_ne is not None:
                self.flight_m += math.hypot(here[0] - self._last_ne[0], here[1] - self._last_ne[1])
            self._last_ne = here

    async def _camera(self) -> None:
        """Frames into the slot, stamped in vehicle time; reopens a source that ended."""
        cam = self.camera
        backoff_s = 0.5
        while True:
            try:
                frame = await cam.next_frame()
            except LinkError as exc:
                log.warning("camera: %s", exc)
                if not cam.ended:
                    continue  # merely late: the watchdog judges the age
                await asyncio.sleep(backoff_s)
                backoff_s = min(backoff_s * 2, 5.0)
                with contextlib.suppress(LinkError, OSError):
                    await cam.__aexit__(None, None, None)
                    fresh = open_frame_source(self.options.camera_source)
                    await fresh.__aenter__()
                    cam = self.camera = fresh
                    backoff_s = 0.5
                continue
            self.last_frame_local_s = time.monotonic()
            stamp = frame.capture_time_s
            if stamp is None:
                stamp = self.clock.to_vehicle(frame.received_s)
            self.frames.publish(TimedFrame(frame, stamp))

    async def _perception(self) -> None:
        loop = asyncio.get_running_loop()
        # Every map and event is stamped in vehicle time, the flight log's one time
        # base: wait for the first stamped telemetry to fix the clock offset.
        while self.clock.offset_s is None:  # noqa: ASYNC110 - set by the pose tasks
            await asyncio.sleep(0.05)
        cmap = empty_costmap(self.grid, self.static)
        if self.options.world is not None:
            cmap = await self._seeded(cmap)
        state = PerceptionState(cmap)
        config = PerceptionConfig(self.camera_model, self.profile, self.cm_config)
        pmap = await loop.run_in_executor(
            self.perception_pool, to_planning_map, cmap, self.profile, self.cm_config
        )
        self.maps.publish(MapSnapshot(pmap, self.vehicle_now_s()))
        version = 0
        while True:
            item = await self.frames.wait_newer(version)
            version = item.version
            timed = item.value
            if timed.capture_vehicle_s is None:
                continue
            pose = await self._pose_at(timed.capture_vehicle_s)
            if pose is None:
                self.frames_without_pose += 1
                continue
            t0 = time.perf_counter()
            state, result, fresh = await loop.run_in_executor(
                self.perception_pool,
                _perception_step,
                state,
                timed.frame.bgr,
                pose.pose_ned,
                timed.capture_vehicle_s,
                self.gate,
                self.segmenter,
                config,
            )
            self.perception_ms.append((time.perf_counter() - t0) * 1000.0)
            self.last_perception_s = time.monotonic()
            self.frames_seen = state.frames
            self.keyframes = state.keyframes
            self.record(
                "/keyframes",
                {
                    "time_s": self.vehicle_now_s(),
                    "capture_time_s": timed.capture_vehicle_s,
                    "keyframe": result.keyframe,
                    "gate_probability": result.gate_probability,
                    "segment_ms": result.segment_ms,
                    "mask_png_b64": None,
                },
            )
            if fresh is not None:
                pmap = fresh
                self.maps.publish(MapSnapshot(pmap, timed.capture_vehicle_s))

    async def _pose_at(self, time_s: float, wait_s: float = 0.3) -> PoseEstimate | None:
        """The estimated pose at a frame's capture time. A frame usually arrives before
        the telemetry that brackets its time: wait briefly for it, never extrapolate."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + wait_s
        while True:
            pose = self.poses.at(time_s)
            newest = self.poses.covered_until_s()
            if pose is not None or newest is None or newest > time_s:
                return pose  # found, or the time is older than the history
            if loop.time() > deadline:
                return None
            await asyncio.sleep(0.01)

    async def _seeded(self, cmap: CostMap) -> CostMap:
        assert self.options.world is not None
        world = await asyncio.to_thread(load_world, self.options.world)
        home = await self.link.telemetry.home()
        north, east, _ = geodetic_to_ned(
            home.latitude_deg,
            home.longitude_deg,
            0.0,
            world.origin_lat_deg,
            world.origin_lon_deg,
            0.0,
        )
        self.event(
            "map", "info", f"site map {world.name}: home at world ({north:.1f}, {east:.1f}) m"
        )
        return seed_with_world(cmap, world, (north, east), self.profile)

    async def _planner(self) -> None:
        loop = asyncio.get_running_loop()
        cfg = planner_config(self.mission)
        state = PlannerState()
        period = 1.0 / self.config.planner_rate_hz
        next_tick = loop.time()
        map_version = 0
        while True:
            # A cycle runs on its 10 Hz tick or as soon as a new map is published,
            # whichever comes first: a keyframe reaches a setpoint without waiting
            # out the tick.
            next_tick = max(next_tick + period, loop.time())
            try:
                async with asyncio.timeout_at(next_tick):
                    map_version = (await self.maps.wait_newer(map_version)).version
                next_tick = loop.time()  # the tick restarts from this cycle
            except TimeoutError:
                pass
            if self.runner.phase is not Phase.TRANSIT:
                state = PlannerState()
                continue
            pose = self.poses.latest()
            snap = self.maps.peek()
            target = self.runner.target_ne_m
            if pose is None or snap is None or target is None:
                continue
            p = pose.pose_ned
            vehicle = DwaState(
                p.north_m, p.east_m, p.yaw_rad, max(0.0, pose.forward_m_s), pose.yawspeed_rad_s
            )
            inputs = PlannerInputs(vehicle, snap.value.pmap, target, pose.time_s)
            out = await loop.run_in_executor(self.planner_pool, planner_step, state, inputs, cfg)
            state = out.state
            d = out.decision
            admissible = d.reason is None
            now = time.monotonic()
            if admissible:
                self.last_admissible_s = now
            self.commands.publish(
                Command(
                    d.speed_m_s if admissible else 0.0,
                    d.yawrate_rad_s if admissible else 0.0,
                    now,
                    admissible,
                    d.reason,
                )
            )
            self.record(
                "/planner",
                {
                    "time_s": pose.time_s,
                    "kind": cfg.kind,
                    "forward_m_s": d.speed_m_s,
                    "yawspeed_deg_s": math.degrees(d.yawrate_rad_s),
                    "admissible": admissible,
                    "reason": d.reason,
                    "cycle_ms": out.cycle_s * 1000.0,
                    "replanned": out.replanned,
                    "target_north_m": out.target_ne_m[0],
                    "target_east_m": out.target_ne_m[1],
                    "top": [_candidate(c) for c in d.best[:3]],
                },
            )

    def setpoint_for(self, now_s: float) -> tuple[BodyVelocity, str, float | None]:
        """The setpoint to send now and why: planner command, zero (stale), or hold.

        Pure apart from reading the slots and ages: what each failsafe requires.
        """
        fs = self.config.failsafe
        pose = self.poses.latest()
        down = 0.0
        if pose is not None:
            # Positive error: below the mission altitude, so climb (a negative down speed).
            error_m = pose.pose_ned.down_m + self.mission.altitude_m
            limit = self.config.max_climb_m_s
            down = float(np.clip(-self.config.altitude_gain_per_s * error_m, -limit, limit))
        cmd = self.commands.peek()
        age = None if cmd is None else now_s - cmd.value.issued_s
        camera_age = (
            math.inf if self.last_frame_local_s is None else now_s - self.last_frame_local_s
        )
        perception_age = (
            math.inf if self.last_perception_s is None else now_s - self.last_perception_s
        )
        stale = (
            age is None
            or age > fs.command_ttl_s
            or camera_age > fs.camera_zero_after_s
            or perception_age > fs.camera_zero_after_s
            # Outside transit (a failsafe is being carried out) nothing but zero is sent.
            or self.runner.phase is not Phase.TRANSIT
            or self.paused
        )
        if stale:
            return BodyVelocity(0.0, 0.0, down, 0.0), "zero", age
        assert cmd is not None
        c = cmd.value
        return (
            BodyVelocity(c.forward_m_s, 0.0, down, math.degrees(c.yawspeed_rad_s)),
            "planner",
            age,
        )

    async def _setpoints(self) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.config.setpoint_rate_hz
        next_tick = loop.time()
        last_sent: float | None = None
        command_version = 0
        while True:
            # Sent every tick, and at once when the planner publishes a command.
            next_tick = max(next_tick + period, loop.time() - period)
            try:
                async with asyncio.timeout_at(next_tick):
                    command_version = (await self.commands.wait_newer(command_version)).version
                next_tick = loop.time()  # the tick restarts from this send
            except TimeoutError:
                pass
            if not self.autopilot.offboard_active:
                last_sent = None
                continue
            if not self.connected:
                # Stop commanding, but leave MAVSDK re-sending zero, not the last planner
                # velocity, for whenever the link comes back.
                if last_sent is not None:
                    with contextlib.suppress(Exception):
                        await self.autopilot.send(BodyVelocity(0.0, 0.0, 0.0, 0.0))
                    self.record(
                        "/setpoints",
                        {
                            "time_s": self.vehicle_now_s(),
                            "forward_m_s": 0.0,
                            "right_m_s": 0.0,
                            "down_m_s": 0.0,
                            "yawspeed_deg_s": 0.0,
                            "source": "zero",
                            "command_age_s": None,
                        },
                    )
                last_sent = None
                continue
            now = time.monotonic()
            setpoint, source, age = self.setpoint_for(now)
            fs = self.config.failsafe
            # The planner's newest command (or, before its first, transit's start) is
            # the age the hold failsafe reads.
            since = age if age is not None else self.runner.seconds_in_transit(now)
            if self.runner.phase is Phase.TRANSIT and since is not None and since > fs.hold_after_s:
                self.runner.request_hold(
                    "planner stalled", f"no planner command for {fs.hold_after_s:.1f} s"
                )
            try:
                await self.autopilot.send(setpoint)
            except Exception as exc:  # a failed send is logged; the next tick tries again
                log.warning("setpoint not sent: %r", exc)
                continue
            if last_sent is not None:
                self.setpoint_gaps_ms.append((now - last_sent) * 1000.0)
            last_sent = now
            self.record(
                "/setpoints",
                {
                    "time_s": self.vehicle_now_s(),
                    "forward_m_s": setpoint.forward_m_s,
                    "right_m_s": setpoint.right_m_s,
                    "down_m_s": setpoint.down_m_s,
                    "yawspeed_deg_s": setpoint.yawspeed_deg_s,
                    "source": source,
                    "command_age_s": age,
                },
            )

    async def _watchdogs(self) -> None:
        """Failsafes read ages, not flags; each request goes to the mission runner,
        which ranks them (:class:`~companion.runtime.mission_runner.Interrupt`)."""
        fs = self.config.failsafe
        fence = self.mission.geofence
        while True:
            await asyncio.sleep(0.1)
            now = time.monotonic()
            phase = self.runner.phase
            if not phase.flying:
                continue
            if not self.connected:
                self.runner.notify_link_lost()
                continue
            if self.battery_pct is not None and self.battery_pct <= fs.low_battery_pct:
                self.runner.request_low_battery(f"battery at {self.battery_pct:.0f} %")
            pose = self.poses.latest()
            if pose is not None and fence is not None:
                p = pose.pose_ned
                outside = not point_in_polygon(PointNE(p.north_m, p.east_m), fence.polygon)
                if outside or -p.down_m > fence.max_altitude_m:
                    self.runner.request_end(
                        "geofence", "outside the geofence" if outside else "above the ceiling"
                    )
            if phase is not Phase.TRANSIT:
                continue
            camera_age = (
                math.inf if self.last_frame_local_s is None else now - self.last_frame_local_s
            )
            if camera_age > fs.camera_end_after_s:
                self.runner.request_end(
                    "camera stale", f"no camera frame for {fs.camera_end_after_s:.0f} s"
                )
            # Frames coming but none processed: the perception worker is stuck (a dead
            # camera is the camera's failsafe, above).
            perception_age = now - (self.last_perception_s or self.runner.transit_since_s or now)
            if camera_age < fs.camera_zero_after_s and perception_age > fs.hold_after_s:
                self.runner.request_hold(
                    "perception stalled", f"no frame processed for {perception_age:.1f} s"
                )
            last_ok = self.last_admissible_s or self.runner.transit_since_s
            if last_ok is not None and now - last_ok > fs.no_admissible_hold_s:
                self.runner.request_hold(
                    "no admissible trajectory",
                    f"none for {fs.no_admissible_hold_s:.0f} s",
                )

    async def _costmap_log(self) -> None:
        while True:
            await asyncio.sleep(self.config.costmap_interval_s)
            snap = self.maps.peek()
            if snap is None or self.flight_log is None:
                continue
            pmap = snap.value.pmap
            g = pmap.grid
            # PNG encoding of a whole map is CPU work: off the event loop.
            cost_png, obstacle_png = await asyncio.to_thread(_map_pngs, pmap)
            self.record(
                "/costmap",
                {
                    "time_s": snap.value.time_s,
                    "origin_north_m": g.origin_north_m,
                    "origin_east_m": g.origin_east_m,
                    "resolution_m": g.resolution_m,
                    "rows": g.rows,
                    "cols": g.cols,
                    "cost_png_b64": cost_png,
                    "obstacle_png_b64": obstacle_png,
                },
            )


def _map_pngs(pmap: PlanningMap) -> tuple[str, str]:
    """The planning cost (0-255 grey) and the obstacles as base64 PNGs, row 0 south."""
    cost = (np.clip(pmap.cost, 0.0, 1.0) * 255).astype(np.uint8)
    return _png_b64(cost), _png_b64(pmap.obstacles.astype(np.uint8) * 255)


def _perception_step(
    state: PerceptionState,
    frame_bgr: npt.NDArray[np.uint8],
    pose: Pose,
    time_s: float,
    gate: GateWeights | None,
    segmenter: Segmenter,
    config: PerceptionConfig,
) -> tuple[PerceptionState, Any, PlanningMap | None]:
    """Gate, segment and fuse one frame; the new planning map if it was a keyframe."""
    new_state, result = perceive(state, frame_bgr, pose, time_s, gate, segmenter, config)
    if not result.keyframe:
        return new_state, result, None
    return new_state, result, to_planning_map(new_state.cmap, config.profile, config.costmap)


def planner_config(mission: Mission) -> PlannerConfig:
    """The mission's planner at the mission's cruise speed, with its critic weights
    and exposure discount where it sets them (the others stay the objective's)."""
    dwa = replace(DwaConfig(), max_speed_m_s=mission.cruise_m_s)
    weights = mission.planner_weights
    if weights.discount_per_s is not None:
        dwa = replace(dwa, discount_per_s=weights.discount_per_s)
    overrides = weights.critic_overrides()
    global_planner = GlobalConfig()
    if overrides:
        base = objective_weights(dwa.objective, dwa.max_speed_m_s, global_planner.cost_weight)
        dwa = replace(dwa, weights=replace(base, **overrides))
    return PlannerConfig(
        kind=mission.planner,
        dwa=dwa,
        global_planner=global_planner,
        goal_tolerance_m=mission.goal_tolerance_m,
    )


def mission_profile(mission: Mission) -> CostProfile:
    """The mission's cost profile with its per-class overrides."""
    profile = get_profile(mission.cost_profile)
    if not mission.cost_overrides:
        return profile
    costs = profile.costs.copy()
    for name, cost in mission.cost_overrides.items():
        costs[class_index(name)] = cost
    return replace(profile, costs=costs)


def mission_app_config(config: AppConfig, mission: Mission) -> AppConfig:
    """``config`` with the mission's failsafe settings over its own."""
    overrides: dict[str, Any] = dict(mission.failsafe.overrides())
    if not overrides:
        return config
    return replace(config, failsafe=replace(config.failsafe, **overrides))


async def local_mission(
    mission: Mission, link: VehicleLink, poses: PoseBuffer, timeout_s: float = 10.0
) -> Mission:
    """``mission`` in the local NED frame. A global-frame one is placed about the EKF
    origin: a GLOBAL_POSITION_INT (WGS-84) minus the LOCAL_POSITION_NED estimate at
    the same ``time_boot_ms`` (both streams the link waits for), so that a moving
    vehicle places it as well as a still one.

    Raises:
        LinkError: no global position matched a local one within ``timeout_s``.
        MissionRejected: a point too far from the origin for the local frame.
    """
    if mission.frame == "local_ned":
        return mission
    from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync

    updates = MavlinkDirectAsync(link.system).subscribe_message("GLOBAL_POSITION_INT")
    recent: deque[dict[str, Any]] = deque(maxlen=20)
    try:
        async with asyncio.timeout(timeout_s):
            async for message in updates:
                recent.append(json.loads(message.fields_json))
                # The local samples that bracket a global one often come just after it.
                for f in recent:
                    pose = poses.at(float(f["time_boot_ms"]) / 1000.0)
                    if pose is None:
                        continue
                    lat0, lon0, _ = ned_to_geodetic(
                        -pose.pose_ned.north_m,
                        -pose.pose_ned.east_m,
                        0.0,
                        float(f["lat"]) / 1e7,
                        float(f["lon"]) / 1e7,
                        0.0,
                    )
                    log.info("global mission placed about the origin %.7f, %.7f", lat0, lon0)
                    return mission.to_local(lat0, lon0)
    except TimeoutError:
        pass
    finally:
        await updates.aclose()
    raise LinkError(
        "GLOBAL_POSITION_INT",
        f"no global position matched to the local estimate within {timeout_s:.0f} s: "
        "a global-frame mission cannot be placed",
    )


# ------------------------------------------------------------------ entry


async def run(options: RunOptions, shutdown: Awaitable[object]) -> RunResult:
    """Open every resource (camera first: a bad source fails before anything flies),
    fly the mission, and leave through the failsafe path on any error.

    With ``config.mqtt.broker_url`` set this is a service: missions come over MQTT
    (``options.mission``, when given, is flown first) until ``shutdown``; the result
    is the last mission's (``idle`` when none flew).

    One root TaskGroup: the vehicle's telemetry readers (``pose-position``,
    ``pose-attitude``, ``vehicle-status``, ``keep-streams``) for the whole run, and
    ``missions`` (each mission's Application and its own TaskGroup inside it),
    ``systemd-watchdog`` (WATCHDOG=1 from the loop) and ``shutdown`` (STOPPING=1 and
    the stop event every mission sees); in service mode also ``mqtt`` (the broker
    connection) and ``telemetry`` (its publisher). Nothing on the setpoint path
    awaits the broker. systemd's READY=1 goes out once the link is up (in service
    mode once the ``mqtt`` task is started, never waiting for the broker);
    STOPPING=1 at ``shutdown``, and in one-mission mode when that mission ends.
    """
    config = options.config
    service = config.mqtt.broker_url is not None
    if options.mission is None and not service:
        raise ConfigError("--mission", "required without a broker (--broker)")
    segmenter = Segmenter(
        config.segmentation_weights, config.segmentation_backend, config.segmentation_threads
    )
    gate = GateWeights.load(config.gate_weights) if config.gate == "learned" else None
    notifier = Notifier.from_environment()  # one per process, closed at exit
    async with contextlib.AsyncExitStack() as stack:
        stack.callback(notifier.close)
        source = open_frame_source(options.camera_source)
        await source.__aenter__()
        camera: FrameSource = source
        # The camera task may have reopened the source: close the one open at the end.
        stack.push_async_exit(lambda *exc_info: camera.__aexit__(*exc_info))
        try:
            await camera.next_frame()
        except LinkError as exc:
            raise LinkError(options.camera_source, f"camera gives no frame: {exc.reason}") from exc
        flight_log = stack.enter_context(FlightLog(options.log_path)) if options.log_path else None
        link = await stack.enter_async_context(
            VehicleLink(
                LinkConfig(options.connect_url, stream_timeout_s=options.link_stream_timeout_s)
            )
        )
        autopilot = await Autopilot.detect(link)

        def record(channel: str, payload: dict[str, Any]) -> None:
            if flight_log is not None:
                flight_log.write(channel, float(payload["time_s"]), payload)

        vehicle = VehicleTelemetry(link, record)

        def application(mission: Mission, takeover: bool) -> Application:
            return Application(
                replace(options, mission=mission),
                link,
                autopilot,
                camera,
                segmenter,
                gate,
                flight_log,
                vehicle,
                takeover,
                notifier,
            )

        async def fly(app: Application, stop: asyncio.Event) -> RunResult:
            nonlocal camera
            try:
                return await app.serve(stop)
            finally:
                camera = app.camera  # the camera task may have reopened the source
                app.close()

        stopped = asyncio.Event()  # set once ``shutdown`` is done (a signal)
        stopping_sent = False

        def stopping() -> None:
            nonlocal stopping_sent
            if not stopping_sent:
                stopping_sent = True
                notifier.stopping()

        async def watch_shutdown() -> None:
            if isinstance(shutdown, asyncio.Future):
                await asyncio.shield(shutdown)  # cancelling this task leaves it alone
            else:
                await shutdown
            stopping()  # now, not after the hold path: a stop, not a hang
            stopped.set()

        async with asyncio.TaskGroup() as root:
            background = [root.create_task(coro, name=name) for name, coro in vehicle.tasks()]
            # On the loop itself: a blocked loop stops the pings (systemd WatchdogSec).
            background.append(root.create_task(watchdog_task(notifier), name="systemd-watchdog"))
            background.append(root.create_task(watch_shutdown(), name="shutdown"))
            try:
                if not service:
                    assert options.mission is not None
                    notifier.ready()  # the link is up
                    try:
                        mission = await local_mission(options.mission, link, vehicle.poses)
                        app = application(mission, takeover=False)
                        return await root.create_task(fly(app, stopped), name="missions")
                    finally:
                        stopping()  # one mission: the process ends with it
                from companion.mqtt.service import serve

                async def prepare(mission: Mission, takeover: bool) -> Application:
                    # A global-frame upload is placed about the EKF origin first.
                    local = await local_mission(mission, link, vehicle.poses)
                    return application(local, takeover)

                # READY=1 as soon as the broker task is started: a broker that is
                # down must not hold the start (systemd would fail and restart it).
                result = await serve(
                    options, vehicle, root, prepare, fly, stopped, ready=notifier.ready
                )
                stopping()
                return result
            finally:
                for task in background:
                    task.cancel()
    raise AssertionError("unreachable")  # the TaskGroup re-raises or run() returned


def validate_inputs(options: RunOptions) -> None:
    """Everything that can be checked before connecting; raises with the field at fault."""
    if not options.config.segmentation_weights.exists():
        raise ConfigError(
            "config.segmentation_weights", f"{options.config.segmentation_weights}: no such file"
        )
    if options.world is not None and not (options.world / "world.yaml").exists():
        raise ConfigError("--world", f"{options.world}: not a site-map folder (no world.yaml)")
    ca_file = options.config.mqtt.ca_file
    if ca_file is not None and not ca_file.is_file():
        raise ConfigError("config.mqtt.ca_file", f"{ca_file}: no such file")


__all__ = ["Application", "RunOptions", "RunResult", "run", "validate_inputs"]
