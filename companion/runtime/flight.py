"""One mission's flight as the tasks share it: the slots between them, the ages the
failsafes read, the counters the result reports, the flight log and the events.

:class:`Flight` is the mission runner's host
(:class:`~companion.runtime.mission_runner.MissionHost`) and the MQTT service's
flight (:class:`~companion.mqtt.control.FlightHandle`); the task graph that runs
it is :class:`companion.runtime.app.Application`.
"""

from __future__ import annotations

import logging
import math
import statistics
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from companion.errors import ConfigError
from companion.frame_source import Frame
from companion.link import VehicleLink
from companion.mapping.config import CostMapConfig
from companion.mapping.fusion import CostMap
from companion.mapping.planning_map import PlanningMap
from companion.perception.gate import GateWeights
from companion.perception.segmenter import Segmenter
from companion.runtime.autopilot import Autopilot
from companion.runtime.flightlog import FlightLog
from companion.runtime.map_store import check_site
from companion.runtime.mission_runner import MissionRunner
from companion.runtime.mission_setup import (
    mission_app_config,
    mission_grid,
    mission_profile,
    mission_static_obstacles,
)
from companion.runtime.notify import Notifier
from companion.runtime.run_types import Progress, RunOptions, RunResult
from companion.runtime.slots import LatestSlot
from companion.runtime.steps import Command
from companion.runtime.telemetry import VehicleTelemetry
from companion.runtime.timebase import ClockOffset, PoseBuffer, PositionSample
from mission.model import Mission

log = logging.getLogger(__name__)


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


class Flight:
    """The state one mission's tasks share (written on the event loop only), its log
    and events, and what the runner and the MQTT service ask of it."""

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
        check_site(options.mission, options.maps_dir)
        self.options = options
        self.mission: Mission = options.mission
        self.config = mission_app_config(options.config, self.mission)
        self.link = link
        # The vehicle's telemetry outlives a mission (run() owns it in service mode).
        self.telemetry = telemetry if telemetry is not None else VehicleTelemetry(link)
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
        # takeover: the vehicle is in the air under this companion's command (a mission
        # replaced in flight); the runner takes over from the air instead of arming.
        self.runner = MissionRunner(self, self.mission, self.config.failsafe, takeover)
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
        # The maps (perception's): the one it started from, the newest, the first
        # keyframe's time, the heights known per cell and home (lat, lon), once read.
        self.start_cmap: CostMap | None = None
        self.cmap: CostMap | None = None
        self.first_keyframe_s: float | None = None
        self.heights: npt.NDArray[np.float32] | None = None
        self.origin: tuple[float, float] | None = None
        self.events: list[str] = []
        # systemd's notify socket (run()'s, one per process): STATUS= per transition.
        # READY=1, WATCHDOG=1 and STOPPING=1 are run()'s, not a mission's.
        self.notifier = notifier if notifier is not None else Notifier(None)

    # ----------------------------------------------------------- the vehicle's state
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
        payload = {"kind": kind, "severity": severity, "message": message}
        self.record("/events", {"time_s": self.vehicle_now_s(), **payload})

    def vehicle_now_s(self) -> float:
        """Vehicle seconds now (mapped through the clock offset; local time before that)."""
        return self.telemetry.vehicle_now_s()

    def close(self) -> None:
        """Stop the worker threads (the mission is over, or was never flown)."""
        self.perception_pool.shutdown(wait=False, cancel_futures=True)
        self.planner_pool.shutdown(wait=False, cancel_futures=True)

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

    # ----------------------------------------------------------- flight handle (MQTT)
    def mission_state(self) -> str:
        """The runner's phase, or ``paused`` while a pause holds the vehicle in transit."""
        return self.runner.state()

    def command(self, name: str, reason: str) -> str | None:
        """An operator's command: :meth:`MissionRunner.command`."""
        return self.runner.command(name, reason)

    def progress(self) -> Progress:
        """Distances (metres, from the estimate) to the goal and the current target."""
        pose = self.poses.latest()
        done, total = self.runner.targets_done, len(self.mission.targets)
        if pose is None:
            return Progress(None, None, done, total)
        p, goal, target = pose.pose_ned, self.mission.targets[-1], self.runner.target_ne_m
        return Progress(
            math.hypot(p.north_m - goal.north_m, p.east_m - goal.east_m),
            None if target is None else math.hypot(p.north_m - target[0], p.east_m - target[1]),
            done,
            total,
        )

    def cost_under(self, north_m: float, east_m: float) -> float | None:
        """Cost 0..1 of the newest planning map at a NED point; None without a map or off it."""
        snap = self.maps.peek()
        if snap is None:
            return None
        i, j, inside = snap.value.pmap.grid.cells(np.asarray(north_m), np.asarray(east_m))
        return float(snap.value.pmap.cost[int(i), int(j)]) if bool(inside) else None

    def _take_position(self, sample: PositionSample) -> None:
        """The flown distance, from the estimate, while armed in a flying phase."""
        if self.armed and self.runner.phase.flying:
            here = (sample.north_m, sample.east_m)
            if self._last_ne is not None:
                self.flight_m += math.hypot(here[0] - self._last_ne[0], here[1] - self._last_ne[1])
            self._last_ne = here


__all__ = ["Flight", "MapSnapshot", "TimedFrame"]
