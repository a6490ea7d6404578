"""The process and the service: ``companion run``'s entry.

:func:`run` opens every resource (camera, flight log, MAVLink link, the vehicle's
telemetry), owns the process's root ``asyncio.TaskGroup`` and systemd's notify
socket (READY=1, WATCHDOG=1, STOPPING=1), and flies one mission
(:class:`~companion.runtime.app.Application`) or, with a broker, serves missions
over MQTT (:func:`companion.mqtt.service.serve`). :func:`local_mission` places a
global-frame mission about the EKF origin; :func:`validate_inputs` checks what can
be checked before connecting.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from collections import deque
from collections.abc import Awaitable
from dataclasses import replace
from typing import Any

from companion.core.geodesy import ned_to_geodetic
from companion.errors import ConfigError, LinkError
from companion.frame_source import FrameSource, open_frame_source
from companion.link import LinkConfig, VehicleLink
from companion.mapping.site_map import load_site_map
from companion.mqtt.service import serve
from companion.perception.gate import GateWeights
from companion.perception.segmenter import Segmenter
from companion.runtime.app import Application
from companion.runtime.autopilot import Autopilot
from companion.runtime.flightlog import FlightLog
from companion.runtime.health import health_log_task
from companion.runtime.map_store import check_site
from companion.runtime.notify import Notifier, watchdog_task
from companion.runtime.run_types import RunOptions, RunResult
from companion.runtime.telemetry import VehicleTelemetry
from companion.runtime.timebase import PoseBuffer
from mission.model import Mission

log = logging.getLogger(__name__)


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


async def run(options: RunOptions, shutdown: Awaitable[object]) -> RunResult:
    """Open every resource (camera first: a bad source fails before anything flies),
    fly the mission, and leave through the failsafe path on any error.

    With ``config.mqtt.broker_url`` set this is a service: missions come over MQTT
    (``options.mission``, when given, is flown first) until ``shutdown``; the result
    is the last mission's (``idle`` when none flew).

    One root TaskGroup: the vehicle's telemetry readers (``pose-position``,
    ``pose-attitude``, ``vehicle-status``, ``keep-streams``) for the whole run, and
    ``missions`` (each mission's Application and its own TaskGroup inside it),
    ``systemd-watchdog`` (WATCHDOG=1 from the loop), ``shutdown`` (STOPPING=1 and
    the stop event every mission sees) and ``health-log`` (the task and thread counts
    every 10 s at INFO: :mod:`companion.runtime.health`); in service mode also ``mqtt`` (the broker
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
            background.append(root.create_task(health_log_task(), name="health-log"))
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
    if options.site_map is not None:
        try:
            load_site_map(options.site_map)
        except ConfigError as exc:
            raise ConfigError("--site-map", str(exc)) from exc
    if options.mission is not None:
        check_site(options.mission, options.maps_dir)
    ca_file = options.config.mqtt.ca_file
    if ca_file is not None and not ca_file.is_file():
        raise ConfigError("config.mqtt.ca_file", f"{ca_file}: no such file")


__all__ = ["RunOptions", "RunResult", "local_mission", "run", "validate_inputs"]
