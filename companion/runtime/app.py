"""The task graph of one mission: camera -> gate -> segmentation -> cost map -> planner
-> setpoints, every arrow a latest-wins slot::

    camera task      frame source (newest wins) --Frame + vehicle capture time--> [frames]
    pose tasks       LOCAL_POSITION_NED, ATTITUDE (time_boot_ms) --> PoseBuffer (3 s)
    perception task  [frames] + pose at capture time -> worker thread:
                     steps.perception_step (gate, segment, fuse, planning map) --> [maps]
    planner task     10 Hz: [maps] + newest pose + target -> worker thread:
                     steps.plan_step --> [commands] (Command, stamped)
    setpoint task    20 Hz on the event loop: steps.setpoint over [commands]; older than
                     the TTL -> zero velocity; older than hold_after_s -> hold + abort
    watchdogs        camera age, link state, battery, fence, admissibility
    mission task     the state machine (:mod:`companion.runtime.mission_runner`);
                     when it ends, every other task is cancelled

Everything runs under one ``asyncio.TaskGroup`` (inside the process's root group,
:func:`companion.entry.run`); every task is named; the event loop only
awaits (inference, fusion and planning run in two single-thread executors).
Failsafes read ages, not flags. The flight's set-up from its mission is
:mod:`companion.runtime.mission_setup`; the steps each cycle runs are
:mod:`companion.runtime.steps`.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time

from companion.errors import CompanionError, LinkError
from companion.frame_source import open_frame_source
from companion.mapping.fusion import CostMap, empty_costmap
from companion.mapping.inflation import to_planning_map
from companion.mapping.pipeline import PerceptionConfig, PerceptionState
from companion.planning.planner import PlannerState
from companion.runtime import log_payloads, site_maps, steps
from companion.runtime.autopilot import BodyVelocity
from companion.runtime.flight import Flight, MapSnapshot, TimedFrame
from companion.runtime.mission_runner import Phase
from companion.runtime.mission_setup import planner_config
from companion.runtime.run_types import RunResult
from companion.runtime.steps import Command, SetpointInputs
from companion.runtime.timebase import PoseEstimate
from mission.model import PointNE, point_in_polygon

log = logging.getLogger(__name__)


class Application(Flight):
    """One mission's task graph: resources are entered by
    :func:`~companion.entry.run`, the tasks by :meth:`serve`; what they share
    is :class:`~companion.runtime.flight.Flight`."""

    # ----------------------------------------------------------- the task graph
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
        await self._keep_maps()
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
        cmap = self.start_cmap = await self._site_prior(empty_costmap(self.grid, self.static))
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
                steps.perception_step,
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
            self.cmap = state.cmap
            if fresh is not None and self.first_keyframe_s is None:
                self.first_keyframe_s = timed.capture_vehicle_s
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
                self.maps.publish(MapSnapshot(fresh, timed.capture_vehicle_s))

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

    async def _home(self) -> tuple[float, float]:
        """Home's latitude and longitude, degrees: the origin of the flight's NED frame."""
        if self.origin is None:
            home = await self.autopilot.home()
            self.origin = (home.latitude_deg, home.longitude_deg)
        return self.origin

    async def _site_prior(self, cmap: CostMap) -> CostMap:
        """What is known before take-off (:func:`site_maps.site_prior`)."""
        return await site_maps.site_prior(self, cmap, await self._home_if_needed())

    async def _home_if_needed(self) -> tuple[float, float] | None:
        """Home, when a site map or a saved map is to be placed by it (None: neither)."""
        if self.options.world is None and site_maps.saved_prior_path(self) is None:
            return None
        return await self._home()

    async def _keep_maps(self) -> None:
        """What the camera added, next to the log and into the site's map; a failure is an
        event, never the flight's (:func:`site_maps.keep_flight_map`)."""
        if not site_maps.has_map_to_keep(self):
            return
        origin: tuple[float, float] | None
        try:
            async with asyncio.timeout(5.0):
                origin = await self._home()
        except (TimeoutError, CompanionError):
            origin = None  # placed as if in the next flight's frame
        await site_maps.keep_flight_map(self, origin)

    async def _planner(self) -> None:
        loop = asyncio.get_running_loop()
        cfg = planner_config(self.mission, self.camera_model)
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
            out, motion = await loop.run_in_executor(
                self.planner_pool, steps.plan_step, state, pose, snap.value.pmap, target, cfg
            )
            state = out.state
            now = time.monotonic()
            if motion.admissible:
                self.last_admissible_s = now
            self.commands.publish(
                Command(
                    motion.forward_m_s,
                    motion.yawspeed_rad_s,
                    now,
                    motion.admissible,
                    motion.reason,
                )
            )
            self.record("/planner", log_payloads.planner_payload(pose.time_s, cfg.kind, out))

    def setpoint_for(self, now_s: float) -> tuple[BodyVelocity, str, float | None]:
        """The setpoint to send now and why (:func:`companion.runtime.steps.setpoint` over
        the newest pose, command and ages)."""
        pose = self.poses.latest()
        cmd = self.commands.peek()
        inputs = SetpointInputs(
            now_s,
            None if pose is None else pose.pose_ned.down_m,
            None if cmd is None else cmd.value,
            self.last_frame_local_s,
            self.last_perception_s,
            self.runner.flying_transit,
        )
        return steps.setpoint(inputs, self.mission.altitude_m, self.config)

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
                    zero = BodyVelocity(0.0, 0.0, 0.0, 0.0)
                    with contextlib.suppress(Exception):
                        await self.autopilot.send(zero)
                    payload = log_payloads.setpoint_payload(
                        self.vehicle_now_s(), zero, "zero", None
                    )
                    self.record("/setpoints", payload)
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
            payload = log_payloads.setpoint_payload(self.vehicle_now_s(), setpoint, source, age)
            self.record("/setpoints", payload)

    async def _watchdogs(self) -> None:
        """Failsafes read ages, not flags; each request goes to the mission runner,
        which ranks them (:class:`~companion.runtime.mission_runner.Interrupt`)."""
        fs = self.config.failsafe
        fence = self.mission.geofence
        not_offboard_since: float | None = None
        camera_gap, camera_back_s = False, None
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
                not_offboard_since = None
                continue
            # The autopilot's failsafe (offboard loss) or a pilot took the vehicle out
            # of offboard: the mission cannot go on, and must not take it back.
            mode = self.flight_mode
            if mode in ("OFFBOARD", "UNKNOWN"):
                not_offboard_since = None
            elif not_offboard_since is None:
                not_offboard_since = now
            elif now - not_offboard_since > fs.hold_after_s:
                self.runner.request_release(
                    "autopilot took over", f"flight mode {mode} for {fs.hold_after_s:.0f} s"
                )
            camera_age = (
                math.inf if self.last_frame_local_s is None else now - self.last_frame_local_s
            )
            if camera_age > fs.camera_end_after_s:
                self.runner.request_end(
                    "camera stale", f"no camera frame for {fs.camera_end_after_s:.0f} s"
                )
            # Frames coming but none processed: the perception worker is stuck (a dead
            # camera is the camera's failsafe, above). Counted from the camera's return
            # after a gap: else the first frame after a restarted stream found the age
            # of the gap itself and held at once (the fault matrix's camera restart).
            if camera_age > fs.camera_zero_after_s:
                camera_gap = True
            elif camera_gap:
                camera_gap, camera_back_s = False, now
            since_s = self.last_perception_s or self.runner.transit_since_s or now
            perception_age = now - max(since_s, camera_back_s or since_s)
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
            # PNG encoding of a whole map is CPU work: off the event loop.
            payload = await asyncio.to_thread(
                log_payloads.costmap_payload, snap.value.time_s, snap.value.pmap
            )
            self.record("/costmap", payload)


__all__ = ["Application"]
