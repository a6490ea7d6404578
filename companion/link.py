"""The vehicle link: MAVSDK 4.x over one MAVLink connection, as an async context manager.

Leaving the context on an error is the failsafe path: if offboard control was
active, the vehicle is sent zero velocity and then HOLD (PX4) / BRAKE
(ArduPilot, via MAVSDK's offboard.stop), each under a deadline, before MAVSDK
is destroyed. MAVSDK re-sends the last setpoint by itself at 20 Hz, so a hung
caller would never trip the autopilot's own offboard-loss failsafe: this exit
path and the command watchdog in the application are what stop the vehicle.
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
import math
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Self

from companion.errors import ConfigError, LinkError, VehicleRefused

log = logging.getLogger(__name__)

_SCHEMES = ("udpin://", "udpout://", "tcpin://", "tcpout://", "serial://")


@dataclass(frozen=True)
class LinkConfig:
    """How to reach the autopilot.

    Attributes:
        url: MAVSDK connection URL, e.g. ``udpin://0.0.0.0:14540`` or
            ``serial:///dev/ttyAMA0:921600``.
        discovery_timeout_s: how long to wait for the autopilot's first heartbeat.
        command_timeout_s: deadline for each command during the failsafe exit.
    """

    url: str
    discovery_timeout_s: float = 10.0
    command_timeout_s: float = 3.0

    def __post_init__(self) -> None:
        if not self.url.startswith(_SCHEMES):
            raise ConfigError("link.url", f"must start with one of {', '.join(_SCHEMES)}")
        if not self.discovery_timeout_s > 0:
            raise ConfigError("link.discovery_timeout_s", "must be > 0")
        if not self.command_timeout_s > 0:
            raise ConfigError("link.command_timeout_s", "must be > 0")


@dataclass(frozen=True)
class LinkStatus:
    """One look at the vehicle. Angles in degrees at this boundary; None = not received."""

    autopilot: str
    connected: bool
    armed: bool
    flight_mode: str
    health_ok: bool
    north_m: float | None
    east_m: float | None
    down_m: float | None
    yaw_deg: float | None
    battery_pct: float | None


class VehicleLink:
    """An open MAVSDK connection to one autopilot."""

    def __init__(self, config: LinkConfig) -> None:
        self.config = config
        self._sdk: Any = None
        self.system: Any = None
        self.telemetry: Any = None
        self.action: Any = None
        self.offboard: Any = None
        self.offboard_started = False

    async def __aenter__(self) -> Self:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        self._sdk = Mavsdk(cfg)
        try:
            await self._sdk.add_any_connection(self.config.url)
            self.system = await self._sdk.first_autopilot(timeout_s=self.config.discovery_timeout_s)
        except Exception as exc:
            await self._destroy()
            raise LinkError(self.config.url, f"cannot connect: {exc}") from exc
        if self.system is None:
            await self._destroy()
            raise LinkError(
                self.config.url,
                f"no autopilot heartbeat within {self.config.discovery_timeout_s} s",
            )
        self.telemetry = TelemetryAsync(self.system)
        self.action = ActionAsync(self.system)
        self.offboard = OffboardAsync(self.system)
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        try:
            if self.offboard_started:
                await self.failsafe_stop(reason=repr(exc) if exc else "link closed")
        finally:
            await self._destroy()

    async def failsafe_stop(self, reason: str) -> None:
        """Zero velocity, then leave offboard for HOLD/BRAKE; each step under a deadline.

        Runs even while the caller is being cancelled (it is the way out).
        """
        from mavsdk.asyncio.plugins.offboard import VelocityBodyYawspeed

        log.warning("failsafe: %s: zero velocity, then hold", reason)
        steps = (
            ("zero velocity", self.offboard.set_velocity_body(VelocityBodyYawspeed(0, 0, 0, 0))),
            ("hold", self.offboard.stop()),
        )
        for name, step in steps:
            try:
                async with asyncio.timeout(self.config.command_timeout_s):
                    await asyncio.shield(step)
            except Exception as err:  # keep going: the next step may still work
                log.error("failsafe %s failed: %r", name, err)
        self.offboard_started = False

    async def _destroy(self) -> None:
        if self._sdk is not None:
            sdk, self._sdk = self._sdk, None
            with contextlib.suppress(Exception):
                await sdk.destroy()

    async def status(self) -> LinkStatus:
        """Latest telemetry (each value under a short deadline)."""

        async def value(coro: Any) -> Any:
            try:
                async with asyncio.timeout(2.0):
                    return await coro
            except Exception:
                return None

        def real(x: float | None) -> float | None:
            return None if x is None or math.isnan(x) else float(x)

        pv = await value(self.telemetry.position_velocity_ned())
        att = await value(self.telemetry.attitude_euler())
        bat = await value(self.telemetry.battery())
        mode = await value(self.telemetry.flight_mode())
        autopilot = await value(self.system.autopilot_type())
        return LinkStatus(
            autopilot=str(getattr(autopilot, "name", autopilot)),
            connected=bool(await value(self.system.is_connected())),
            armed=bool(await value(self.telemetry.armed())),
            flight_mode=str(getattr(mode, "name", mode)),
            health_ok=bool(await value(self.telemetry.health_all_ok())),
            north_m=None if pv is None else real(pv.position.north_m),
            east_m=None if pv is None else real(pv.position.east_m),
            down_m=None if pv is None else real(pv.position.down_m),
            yaw_deg=None if att is None else real(att.yaw_deg),
            battery_pct=None if bat is None else real(bat.remaining_percent),
        )

    async def call(self, action: str, coro: Any, timeout_s: float = 10.0) -> None:
        """Await one MAVSDK request; a refusal becomes :class:`VehicleRefused`."""
        try:
            async with asyncio.timeout(timeout_s):
                await coro
        except TimeoutError as exc:
            raise VehicleRefused(action, f"no answer within {timeout_s} s") from exc
        except Exception as exc:
            # MAVSDK's plugin errors carry the autopilot's answer as an enum in .result.
            result = getattr(exc, "result", None)
            reason = result.name if isinstance(result, enum.Enum) else str(exc)
            raise VehicleRefused(action, reason) from exc
