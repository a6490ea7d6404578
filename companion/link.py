"""The vehicle link: MAVSDK 4.x over one MAVLink connection, as an async context manager.

Leaving the context on an error is the failsafe path: if offboard control was
active, the vehicle is sent zero velocity and then leaves offboard through
MAVSDK's offboard.stop: HOLD on PX4; on ArduCopter MAVSDK 4.1 sends BRAKE, which
ArduCopter hands to LOITER, each under a deadline, before MAVSDK
is destroyed. MAVSDK re-sends the last setpoint by itself at 20 Hz, so a hung
caller would never trip the autopilot's own offboard-loss failsafe: this exit
path and the command watchdog in the application are what stop the vehicle.
"""

from __future__ import annotations

import asyncio
import enum
import logging
import math
import threading
from collections.abc import AsyncIterator
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Self

from companion.errors import ConfigError, LinkError, VehicleRefused

log = logging.getLogger(__name__)
mavsdk_log = logging.getLogger("mavsdk")


@dataclass(frozen=True)
class Stream:
    """One telemetry stream the companion relies on.

    Attributes:
        name: what the user reads in messages.
        messages: the MAVLink messages that carry it; the first of any of them
            proves the stream arrives (checked on the raw messages: MAVSDK's own
            subscriptions emit defaults, e.g. health flags without SYS_STATUS).
        set_rate: name of MAVSDK's ``telemetry.set_rate_*`` call.
        rate_hz: the rate asked for.
    """

    name: str
    messages: tuple[str, ...]
    set_rate: str
    rate_hz: float

    @property
    def message(self) -> str:
        return " or ".join(self.messages)


# What the application reads, and the rate it needs. A real ArduCopter streams
# none of these until asked (its per-link stream rates default to 0); PX4 streams
# them by default, and asking again is harmless.
STREAMS: tuple[Stream, ...] = (
    Stream("health", ("SYS_STATUS",), "set_rate_health", 2.0),
    Stream(
        "position/velocity NED", ("LOCAL_POSITION_NED",), "set_rate_position_velocity_ned", 20.0
    ),
    Stream("position", ("GLOBAL_POSITION_INT",), "set_rate_position", 10.0),
    Stream("attitude", ("ATTITUDE",), "set_rate_attitude_euler", 20.0),
    Stream("battery", ("BATTERY_STATUS", "SYS_STATUS"), "set_rate_battery", 2.0),
    Stream("GPS", ("GPS_RAW_INT",), "set_rate_gps_info", 2.0),
    Stream("landed state", ("EXTENDED_SYS_STATE",), "set_rate_landed_state", 2.0),
)

_MAVSDK_LEVELS = {0: logging.DEBUG, 1: logging.INFO, 2: logging.WARNING, 3: logging.ERROR}
_bridge_lock = threading.Lock()
_bridge_installed = False


def install_mavsdk_log_bridge() -> None:
    """Route MAVSDK's native log into the ``mavsdk`` Python logger (idempotent).

    Without it MAVSDK prints every debug line to stdout. The callback arrives on
    MAVSDK's own thread; logging is thread-safe.
    """
    global _bridge_installed
    with _bridge_lock:
        if _bridge_installed:
            return
        from mavsdk import logging as mavsdk_logging

        def forward(level: int, message: bytes | None, file: Any, line: int, user: Any) -> bool:
            # Decoded here, leniently: mavsdk.logging.log_subscribe decodes strictly, so
            # a peer's STATUSTEXT that is not UTF-8 made its wrapper fail, print the error
            # and hand the line back to MAVSDK, which printed it to stdout (seen with
            # fuzzed bytes on the link). A ctypes callback must never raise.
            try:
                text = message.decode("utf-8", "replace") if message else ""
                mavsdk_log.log(_MAVSDK_LEVELS.get(int(level), logging.INFO), "%s", text)
            except Exception:  # nothing may escape into native code
                pass
            return True  # handled: MAVSDK prints nothing itself

        callback = mavsdk_logging.LogCallback(forward)
        # Kept alive where mavsdk keeps its own (the native side holds a bare pointer).
        mavsdk_logging._log_callback_ref = callback
        mavsdk_logging._cmavsdk_lib.mavsdk_log_subscribe(callback, None)
        _bridge_installed = True


def configure_logging(verbosity: int = 0) -> None:
    """The command-line programs' logging: WARNING by default, ``-v`` INFO, ``-vv`` DEBUG.

    MAVSDK's own log follows the same level (through :func:`install_mavsdk_log_bridge`).
    """
    level = logging.WARNING if verbosity <= 0 else logging.INFO if verbosity == 1 else logging.DEBUG
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger().setLevel(level)
    mavsdk_log.setLevel(level)


_SCHEMES = ("udpin://", "udpout://", "tcpin://", "tcpout://", "serial://")


@dataclass(frozen=True)
class LinkConfig:
    """How to reach the autopilot.

    Attributes:
        url: MAVSDK connection URL, e.g. ``udpin://0.0.0.0:14540`` or
            ``serial:///dev/ttyAMA0:921600``.
        discovery_timeout_s: how long to wait for the autopilot's first heartbeat.
        command_timeout_s: deadline for each command during the failsafe exit.
        stream_timeout_s: how long each telemetry stream of :data:`STREAMS` may take
            to arrive after its rate was asked for; None does not wait for them (a
            real ArduCopter sends LOCAL_POSITION_NED only once its EKF uses GPS,
            about 40 s after boot, hence the generous default).
    """

    url: str
    discovery_timeout_s: float = 10.0
    command_timeout_s: float = 3.0
    stream_timeout_s: float | None = 60.0

    def __post_init__(self) -> None:
        if not self.url.startswith(_SCHEMES):
            raise ConfigError("link.url", f"must start with one of {', '.join(_SCHEMES)}")
        if not self.discovery_timeout_s > 0:
            raise ConfigError("link.discovery_timeout_s", "must be > 0")
        if not self.command_timeout_s > 0:
            raise ConfigError("link.command_timeout_s", "must be > 0")
        if self.stream_timeout_s is not None and not self.stream_timeout_s > 0:
            raise ConfigError("link.stream_timeout_s", "must be > 0 or None")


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

        install_mavsdk_log_bridge()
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
        try:
            await self.request_streams()
            if self.config.stream_timeout_s is not None:
                await self.wait_for_streams(self.config.stream_timeout_s)
        except BaseException:
            await self._destroy()
            raise
        return self

    async def request_streams(self) -> None:
        """Ask the autopilot for every stream of :data:`STREAMS` at its rate.

        A refusal is logged, not raised: whether the stream then arrives is what
        :meth:`wait_for_streams` checks (PX4 streams most of them unasked).
        """
        for stream in STREAMS:
            try:
                async with asyncio.timeout(self.config.command_timeout_s):
                    await getattr(self.telemetry, stream.set_rate)(stream.rate_hz)
            except TimeoutError:
                log.warning("rate for %s (%s): no answer", stream.name, stream.message)
            except Exception as exc:  # MAVSDK's TelemetryError carries the answer in .result
                result = getattr(exc, "result", None)
                reason = getattr(result, "result", None) or result or exc
                log.warning("rate for %s (%s) refused: %s", stream.name, stream.message, reason)

    async def wait_for_streams(self, timeout_s: float) -> None:
        """Return once every stream of :data:`STREAMS` has delivered a value.

        Raises:
            LinkError: naming every stream (and its MAVLink message) that did not
                arrive within ``timeout_s``.
        """

        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync

        direct = MavlinkDirectAsync(self.system)
        names = sorted({m for s in STREAMS for m in s.messages})

        async def arrives(name: str) -> bool:
            updates: AsyncIterator[Any] = direct.subscribe_message(name)
            try:
                async with asyncio.timeout(timeout_s):
                    await anext(updates)
                return True
            except TimeoutError:
                return False
            finally:
                await updates.aclose()  # type: ignore[attr-defined]

        async with asyncio.TaskGroup() as tg:
            tasks = {n: tg.create_task(arrives(n), name=f"stream {n}") for n in names}
        seen = {n for n, t in tasks.items() if t.result()}
        missing = [s for s in STREAMS if not seen.intersection(s.messages)]
        if missing:
            what = ", ".join(f"{s.name} ({s.message})" for s in missing)
            raise LinkError(
                self.config.url,
                f"no {what} within {timeout_s:g} s of asking for it; "
                "check the autopilot's stream-rate parameters (ArduPilot: SRn_*/MAVn_*)",
            )

    async def keep_streams(self, poll_s: float = 0.5) -> None:
        """Run for the link's lifetime: ask for the streams again after every reconnect.

        An autopilot that rebooted (or a link through a radio that dropped) has
        forgotten the rates it was asked for. Run it as a named task beside the
        flight; it returns only when cancelled.
        """
        was_connected = True
        while True:
            connected = bool(await self.system.is_connected())
            if connected and not was_connected:
                log.warning("link back: asking for the telemetry streams again")
                await self.request_streams()
            was_connected = connected
            await asyncio.sleep(poll_s)

    async def wait_for_telemetry(self, timeout_s: float) -> LinkStatus:
        """The status once position and health read valid, or the last one at the deadline."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        status = await self.status()
        while (status.north_m is None or not status.health_ok) and loop.time() < deadline:
            await asyncio.sleep(0.25)
            status = await self.status()
        return status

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
        """Zero velocity, then leave offboard (PX4 HOLD; ArduCopter BRAKE, then LOITER);
        each step under a deadline.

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
            # MAVSDK 4's destroy() is synchronous and joins its threads: off the loop.
            await asyncio.to_thread(sdk.destroy)

    async def status(self) -> LinkStatus:
        """Latest telemetry (each value under a short deadline)."""

        from mavsdk.exceptions import MavsdkError

        async def value(coro: Any) -> Any:
            # Only "no value yet" becomes None: a bug here must surface, not read as
            # a missing stream.
            try:
                async with asyncio.timeout(2.0):
                    return await coro
            except (TimeoutError, MavsdkError):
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
