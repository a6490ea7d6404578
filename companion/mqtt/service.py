"""What the service publishes besides acks: telemetry, the retained status, events.

:func:`telemetry_task` is the ``telemetry`` task: at ``mqtt.telemetry_rate_hz``
it builds one :class:`~companion.mqtt.messages.Telemetry` from the vehicle's
telemetry and the flying mission and queues it (skipped while the broker is
away: a burst of stale positions after a reconnect helps nobody). Events come
from the flight's ``/mission`` and ``/events`` records (its ``listeners``).

Typed on :class:`ServedFlight` (mission control's
:class:`~companion.mqtt.control.FlightHandle`, with the listeners and ``close``),
never on the runtime's Application: the process entry
(:func:`companion.entry.run`) hands it the factory and ``fly``.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections import deque
from collections.abc import Awaitable, Callable
from typing import Any, Protocol, TypeVar

from companion.errors import CompanionError
from companion.mqtt.bridge import MqttBridge
from companion.mqtt.control import FlightHandle, Loaded, MissionControl
from companion.mqtt.messages import QOS_RELIABLE, QOS_TELEMETRY, Event, Status, Telemetry, encode
from companion.runtime.run_types import RunOptions, RunResult
from companion.runtime.telemetry import VehicleTelemetry
from mission.model import Mission, MissionError, mission_digest

log = logging.getLogger(__name__)

Listener = Callable[[str, dict[str, Any]], None]

MISSION_OVER = "service: mission {mission_id} over, back to idle"
"""Logged at INFO once a mission is over for the service: after its end went out to
the operator, and, where it flew, after its flight was closed (its files finished,
its worker threads told to stop: ``shutdown(wait=False)``, so the job a worker holds
finishes after this line). A reader of the log (``companion soak service``) knows
from it that what is held from then on is the idle service's."""


class ServedFlight(FlightHandle, Protocol):
    """A flight the service flies: mission control's handle, the listeners its
    ``/mission`` and ``/events`` records go to, and ``close`` (its workers stop)."""

    @property
    def listeners(self) -> list[Listener]: ...

    def close(self) -> None: ...


F = TypeVar("F", bound=ServedFlight)


def status_of(control: MissionControl, vehicle_id: str) -> Status:
    """The retained status now."""
    current = control.current()
    return Status(
        control.state(), vehicle_id, None if current is None else current.mission_id, time.time()
    )


def telemetry_of(
    vehicle_id: str,
    vehicle: VehicleTelemetry,
    control: MissionControl,
    keyframe_rate_per_s: float,
) -> Telemetry:
    """One telemetry message from what is known now."""
    pose = vehicle.poses.latest()
    current = control.current()
    flight = control.flight
    cost: float | None = None
    if pose is not None and flight is not None:
        cost = flight.cost_under(pose.pose_ned.north_m, pose.pose_ned.east_m)
    p = None if pose is None else pose.pose_ned
    return Telemetry(
        time_s=time.time(),
        vehicle_id=vehicle_id,
        vehicle_time_s=None if pose is None else pose.time_s,
        north_m=None if p is None else p.north_m,
        east_m=None if p is None else p.east_m,
        down_m=None if p is None else p.down_m,
        yaw_deg=None if p is None else math.degrees(p.yaw_rad),
        latitude_deg=vehicle.latitude_deg,
        longitude_deg=vehicle.longitude_deg,
        altitude_amsl_m=vehicle.altitude_amsl_m,
        vn_m_s=None if pose is None else pose.vn_m_s,
        ve_m_s=None if pose is None else pose.ve_m_s,
        vd_m_s=None if pose is None else pose.vd_m_s,
        flight_mode=vehicle.flight_mode,
        armed=vehicle.armed,
        battery_pct=vehicle.battery_pct,
        link="up" if vehicle.connected else "down",
        mission_state=control.mission_state(),
        mission_id=None if current is None else current.mission_id,
        mission_digest=None if current is None else current.digest,
        progress=control.progress(),
        keyframe_rate_per_s=keyframe_rate_per_s,
        cost_under_vehicle=cost,
    )


async def telemetry_task(
    bridge: MqttBridge, vehicle: VehicleTelemetry, control: MissionControl
) -> None:
    """``telemetry`` at the configured rate, on its own deadline (not sleep drift)."""
    loop = asyncio.get_running_loop()
    period_s = 1.0 / bridge.config.telemetry_rate_hz
    window: deque[tuple[float, int, object]] = deque()
    next_s = loop.time()
    while True:
        next_s = max(next_s + period_s, loop.time())
        await asyncio.sleep(next_s - loop.time())
        now = loop.time()
        flight = control.flight
        window.append((now, 0 if flight is None else flight.keyframes, flight))
        while window and (now - window[0][0] > 2.0 or window[0][2] is not flight):
            window.popleft()
        t0, k0, _ = window[0]
        rate = (window[-1][1] - k0) / (now - t0) if now > t0 else 0.0
        if not bridge.connected:
            continue
        message = telemetry_of(bridge.topics.vehicle_id, vehicle, control, rate)
        bridge.publish(bridge.topics.telemetry, encode(message), QOS_TELEMETRY)


def event_forwarder(bridge: MqttBridge, control: MissionControl) -> Listener:
    """A listener for a flight's ``listeners``: every transition and event to ``events``."""

    def forward(channel: str, payload: dict[str, Any]) -> None:
        current = control.current()
        mission_id = None if current is None else current.mission_id
        vehicle_time_s = payload.get("time_s")
        if channel == "/mission":
            event = Event(
                "transition",
                "info",
                f"{payload['from_state']} -> {payload['to_state']}: {payload['reason']}",
                mission_id,
                time.time(),
                vehicle_time_s,
                {k: payload[k] for k in ("from_state", "to_state", "reason")},
            )
            bridge.publish(bridge.topics.events, encode(event), QOS_RELIABLE)
            bridge.publish_status()
        else:
            event = Event(
                str(payload["kind"]),
                str(payload["severity"]),
                str(payload["message"]),
                mission_id,
                time.time(),
                vehicle_time_s,
                dict(payload.get("data") or {}),
            )
            bridge.publish(bridge.topics.events, encode(event), QOS_RELIABLE)

    return forward


async def serve(
    options: RunOptions,
    vehicle: VehicleTelemetry,
    root: asyncio.TaskGroup,
    application: Callable[[Mission, bool], Awaitable[F]],
    fly: Callable[[F, asyncio.Event], Awaitable[RunResult]],
    shutdown: asyncio.Event,
    ready: Callable[[], object] = lambda: None,
) -> RunResult:
    """The service: ``mqtt``, ``telemetry`` and ``missions`` in ``root`` until ``shutdown``.

    ``ready`` is called once the ``mqtt`` task is started (run() sends systemd's
    ``READY=1`` there): it does not wait for the broker, which may be down.
    ``missions`` waits for a ``start`` (or flies ``options.mission`` first), flies it
    with a fresh flight (``application(mission, takeover)``), returns to idle and
    waits again. At ``shutdown`` a
    flying mission leaves through its failsafe path (the flight sees the same
    ``shutdown`` event), no new one starts, and the retained status goes ``offline``.
    Returns the last mission's result (``idle`` when none flew).
    """
    cfg = options.config.mqtt
    assert cfg.vehicle_id is not None
    control = MissionControl(options.config)
    bridge = MqttBridge(cfg, control, lambda: status_of(control, cfg.vehicle_id or ""))
    control.listeners.append(bridge.publish_status)
    forward = event_forwarder(bridge, control)
    last: RunResult | None = None

    def not_flown(mission_id: str, why: str, kind: str, severity: str, end: str) -> None:
        # data.mission_end tells a watcher (`mission watch --until-end`) that this
        # mission ends here without a transition: not_started or not_flown.
        forward(
            "/events",
            {
                "time_s": vehicle.vehicle_now_s(),
                "kind": kind,
                "severity": severity,
                "message": f"mission {mission_id} {why}",
                "data": {"mission_end": end},
            },
        )

    async def missions() -> None:
        nonlocal last
        if options.mission is not None:
            control.start(Loaded(options.mission, mission_digest(options.mission)))
        while True:
            start = await control.next_start()
            if shutdown.is_set():
                return
            try:
                app = await application(start.loaded.mission, start.takeover)
            except (CompanionError, MissionError) as exc:
                control.placed()
                # Not flyable here (a global mission without a position fix, a bad
                # setting): reported, and the service goes back to idle.
                not_flown(
                    start.loaded.mission_id,
                    f"not started: {exc}",
                    "error",
                    "critical",
                    "not_started",
                )
                control.ended(airborne=start.takeover and vehicle.armed)
                log.info(MISSION_OVER.format(mission_id=start.loaded.mission_id))
                continue
            aborted = control.placed()
            if aborted is not None:  # an abort came while it was being placed
                app.close()
                not_flown(
                    start.loaded.mission_id,
                    f"not flown: {aborted}",
                    "abort",
                    "warning",
                    "not_flown",
                )
                control.ended(airborne=start.takeover and vehicle.armed)
                log.info(MISSION_OVER.format(mission_id=start.loaded.mission_id))
                continue
            app.listeners.append(forward)
            control.flying_now(start, app)
            airborne = False
            try:
                last = await fly(app, shutdown)
            finally:
                pose = vehicle.poses.latest()
                airborne = vehicle.armed and pose is not None and -pose.pose_ned.down_m > 1.0
                control.ended(airborne)
                log.info(MISSION_OVER.format(mission_id=start.loaded.mission_id))
            if shutdown.is_set():
                return

    mqtt_task = root.create_task(bridge.run(), name="mqtt")
    ready()
    publisher = root.create_task(telemetry_task(bridge, vehicle, control), name="telemetry")
    flights = root.create_task(missions(), name="missions")
    stopper = root.create_task(shutdown.wait(), name="service-shutdown")
    try:
        await asyncio.wait([flights, stopper], return_when=asyncio.FIRST_COMPLETED)
        if control.flight is None:
            flights.cancel()  # idle (or still placing a mission): nothing to bring down
        # asyncio.wait never raises: a cancellation of serve itself still propagates
        # from here, and the missions task's own cancellation (above) is not one.
        await asyncio.wait([flights])
        if not flights.cancelled():
            flights.result()  # a bug in the missions task propagates
    finally:
        flights.cancel()  # done by now, unless serve itself was cancelled
        stopper.cancel()
        publisher.cancel()
        bridge.stop()
        try:
            async with asyncio.timeout(3.0):
                await asyncio.shield(mqtt_task)
        except TimeoutError:
            mqtt_task.cancel()
    return last if last is not None else RunResult.idle()


__all__ = [
    "MISSION_OVER",
    "event_forwarder",
    "serve",
    "status_of",
    "telemetry_of",
    "telemetry_task",
]
