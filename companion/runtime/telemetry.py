"""The vehicle's telemetry for the whole service: pose buffer, clock offset and status.

Owned by :func:`companion.entry.run`, not by one mission, so that the pose,
mode, battery and link state exist while the companion waits between missions
(they are what the MQTT telemetry publishes). Its tasks:

* ``pose-position``, ``pose-attitude``: LOCAL_POSITION_NED and ATTITUDE through
  MAVSDK ``mavlink_direct`` (which keeps ``time_boot_ms``) into a 3-s pose buffer;
  each message also feeds the clock offset.
* ``vehicle-status``: armed, mode, battery, link state and the geodetic position
  at 2 Hz; ``/telemetry`` to the flight log.
* ``keep-streams``: asks for the telemetry rates again after a reconnect.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time
from collections.abc import Callable, Coroutine
from typing import Any

from companion.link import VehicleLink
from companion.runtime.timebase import AttitudeSample, ClockOffset, PoseBuffer, PositionSample

log = logging.getLogger(__name__)

Record = Callable[[str, dict[str, Any]], None]
PositionListener = Callable[[PositionSample], None]


class VehicleTelemetry:
    """What the companion knows of the vehicle, written on the event loop only.

    Attributes:
        poses: estimated poses (vehicle seconds).
        clock: the vehicle-to-local clock offset.
        connected: MAVSDK's connection state.
        armed: the autopilot's armed flag.
        battery_pct: remaining charge in percent; None when the autopilot reports none.
        flight_mode: MAVSDK's flight-mode name (``UNKNOWN`` before the first read).
        latitude_deg, longitude_deg: WGS-84 position; None before the first read.
        altitude_amsl_m: altitude above mean sea level; None before the first read.
    """

    def __init__(self, link: VehicleLink | None, record: Record | None = None) -> None:
        self.link = link
        self.record = record
        self.poses = PoseBuffer()
        self.clock = ClockOffset()
        self.connected = True
        self.armed = False
        self.battery_pct: float | None = None
        self.flight_mode = "UNKNOWN"
        self.latitude_deg: float | None = None
        self.longitude_deg: float | None = None
        self.altitude_amsl_m: float | None = None
        self.position_listeners: list[PositionListener] = []

    def vehicle_now_s(self) -> float:
        """Vehicle seconds now (mapped through the clock offset; local time before that)."""
        now = time.monotonic()
        mapped = self.clock.to_vehicle(now)
        return now if mapped is None else mapped

    def tasks(self) -> list[tuple[str, Coroutine[Any, Any, None]]]:
        """The readers, each with its task name, for the caller's TaskGroup."""
        assert self.link is not None
        return [
            ("pose-position", self._stamped("LOCAL_POSITION_NED", self._take_position)),
            ("pose-attitude", self._stamped("ATTITUDE", self._take_attitude)),
            ("vehicle-status", self._vehicle_status()),
            ("keep-streams", self.link.keep_streams()),
        ]

    async def _stamped(self, message_name: str, take: Any) -> None:
        """Every ``message_name`` (raw, so that its ``time_boot_ms`` survives) to
        ``take(vehicle_time_s, fields)``; each one also feeds the clock offset."""
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync

        assert self.link is not None
        updates = MavlinkDirectAsync(self.link.system).subscribe_message(message_name)
        try:
            async for message in updates:
                fields = json.loads(message.fields_json)
                t = float(fields["time_boot_ms"]) / 1000.0
                self.clock.observe(t, time.monotonic())
                take(t, fields)
        finally:
            await updates.aclose()

    def _take_position(self, t: float, f: dict[str, float]) -> None:
        sample = PositionSample(t, f["x"], f["y"], f["z"], f["vx"], f["vy"], f["vz"])
        self.poses.add_position(sample)
        for listener in self.position_listeners:
            listener(sample)

    def _take_attitude(self, t: float, f: dict[str, float]) -> None:
        self.poses.add_attitude(AttitudeSample(t, f["roll"], f["pitch"], f["yaw"], f["yawspeed"]))

    async def _vehicle_status(self) -> None:
        """Armed, mode, battery, link state and position at 2 Hz; ``/telemetry`` to the log."""
        from mavsdk.exceptions import MavsdkError

        assert self.link is not None
        tel = self.link.telemetry
        while True:
            try:
                self.connected = bool(await self.link.system.is_connected())
                self.armed = bool(await tel.armed())
                mode = await tel.flight_mode()
                self.flight_mode = str(getattr(mode, "name", mode))
                battery = await tel.battery()
                pct = float(battery.remaining_percent)
                self.battery_pct = pct if math.isfinite(pct) else None
                # GLOBAL_POSITION_INT may never come (no GPS): a short deadline, not a hang.
                async with asyncio.timeout(0.2):
                    position = await tel.position()
                self.latitude_deg = _finite(position.latitude_deg)
                self.longitude_deg = _finite(position.longitude_deg)
                self.altitude_amsl_m = _finite(position.absolute_altitude_m)
            except (MavsdkError, TimeoutError) as exc:
                log.debug("status read failed: %r", exc)
            pose = self.poses.latest()
            if pose is not None and self.record is not None:
                p = pose.pose_ned
                self.record(
                    "/telemetry",
                    {
                        "time_s": pose.time_s,
                        "north_m": p.north_m,
                        "east_m": p.east_m,
                        "down_m": p.down_m,
                        "vn_m_s": pose.vn_m_s,
                        "ve_m_s": pose.ve_m_s,
                        "vd_m_s": pose.vd_m_s,
                        "roll_deg": math.degrees(p.roll_rad),
                        "pitch_deg": math.degrees(p.pitch_rad),
                        "yaw_deg": math.degrees(p.yaw_rad),
                        "battery_pct": self.battery_pct,
                        "mode": self.flight_mode,
                        "armed": self.armed,
                        "connected": self.connected,
                    },
                )
            await asyncio.sleep(0.5)


def _finite(x: float) -> float | None:
    value = float(x)
    return value if math.isfinite(value) else None
