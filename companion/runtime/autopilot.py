"""PX4 and ArduPilot behind one interface, over a :class:`~companion.link.VehicleLink`.

What differs between the two is kept here and nowhere else:

============================  =====================  ==============================
step                          PX4                    ArduCopter
============================  =====================  ==============================
failsafe parameters logged    COM_OF_LOSS_T,         GUID_TIMEOUT, FS_GCS_ENABLE
                              COM_OBL_RC_ACT
velocity control mode         OFFBOARD               GUIDED (MAVSDK: "offboard")
hold                          HOLD (AUTO.LOITER)     BRAKE, then LOITER once stopped
============================  =====================  ==============================

Both take MAVSDK's order for offboard: one setpoint, then start.
"""

from __future__ import annotations

import asyncio
import enum
import json
import logging
import math
from dataclasses import dataclass
from typing import Any

from companion.errors import VehicleRefused
from companion.link import VehicleLink

log = logging.getLogger(__name__)

_MAV_CMD_DO_SET_MODE = 176
_ARDUCOPTER_BRAKE = 17
_ARDUCOPTER_LOITER = 5
# MAVSDK's names of the modes in which its arm() first switches ArduCopter to "hold",
# which is BRAKE, where ArduCopter refuses to arm (Mode::allows_arming): LAND and RTL,
# where a landing (end action land, rtl) leaves it, and AUTO.
_ARDUCOPTER_ARM_VIA_BRAKE = ("LAND", "RETURN_TO_LAUNCH", "MISSION")


class Flavour(enum.StrEnum):
    PX4 = "px4"
    ARDUPILOT = "ardupilot"


FAILSAFE_PARAMS: dict[Flavour, tuple[tuple[str, type], ...]] = {
    Flavour.PX4: (("COM_OF_LOSS_T", float), ("COM_OBL_RC_ACT", int)),
    Flavour.ARDUPILOT: (("GUID_TIMEOUT", float), ("FS_GCS_ENABLE", int)),
}


@dataclass(frozen=True)
class BodyVelocity:
    """A velocity setpoint in the body frame (FRD), yaw rate in degrees per second
    (MAVSDK's unit; converted from the planner's radians at the sender)."""

    forward_m_s: float
    right_m_s: float
    down_m_s: float
    yawspeed_deg_s: float


class Autopilot:
    """The vehicle operations the mission runner needs, for either autopilot."""

    def __init__(self, link: VehicleLink, flavour: Flavour) -> None:
        self.link = link
        self.flavour = flavour
        self.offboard_active = False

    @classmethod
    async def detect(cls, link: VehicleLink) -> Autopilot:
        """The interface for the autopilot found on the link (from its HEARTBEAT)."""
        kind = await link.system.autopilot_type()
        name = str(getattr(kind, "name", kind)).lower()
        flavour = Flavour.ARDUPILOT if "ardupilot" in name else Flavour.PX4
        return cls(link, flavour)

    async def failsafe_parameters(self) -> dict[str, float | int | None]:
        """The autopilot's own failsafe settings (None where it would not say)."""
        from mavsdk.asyncio.plugins.param import ParamAsync

        param = ParamAsync(self.link.system)
        out: dict[str, float | int | None] = {}
        for name, kind in FAILSAFE_PARAMS[self.flavour]:
            getter = param.get_param_float if kind is float else param.get_param_int
            try:
                async with asyncio.timeout(5.0):
                    out[name] = kind(await getter(name))
            except Exception as exc:  # a missing parameter is reported, not fatal
                log.warning("parameter %s unreadable: %r", name, exc)
                out[name] = None
        return out

    async def armed(self) -> bool:
        """The autopilot's armed flag, read now (not the 2 Hz status)."""
        return bool(await self.link.telemetry.armed())

    async def healthy(self) -> bool:
        """Every health check of the autopilot passes."""
        return bool(await self.link.telemetry.health_all_ok())

    async def home(self) -> Any:
        """The home position (MAVSDK's Position: ``latitude_deg``, ``longitude_deg``)."""
        return await self.link.telemetry.home()

    async def arm(self) -> None:
        """Arm. ArduCopter is first put in LOITER where MAVSDK would put it in BRAKE
        (see ``_ARDUCOPTER_ARM_VIA_BRAKE``): the next mission after a landing, found by
        the service soak; the takeoff then goes to GUIDED as from the start."""
        if self.flavour is Flavour.ARDUPILOT and await self._mode() in _ARDUCOPTER_ARM_VIA_BRAKE:
            await self._ardupilot_mode(_ARDUCOPTER_LOITER, "loiter (to arm)")
            # MAVSDK's arm() reads the mode of the last HEARTBEAT (1 Hz): wait for it.
            loop = asyncio.get_running_loop()
            deadline = loop.time() + 5.0
            while loop.time() < deadline:
                if await self._mode() not in _ARDUCOPTER_ARM_VIA_BRAKE:
                    break
                await asyncio.sleep(0.1)
        await self.link.call("arm", self.link.action.arm())

    async def _mode(self) -> str | None:
        """MAVSDK's name of the flight mode now; None: none within 2 s."""
        try:
            async with asyncio.timeout(2.0):
                mode = await self.link.telemetry.flight_mode()
        except TimeoutError:
            return None
        return str(getattr(mode, "name", mode))

    async def takeoff(self, altitude_m: float) -> None:
        action = self.link.action
        await self.link.call("set takeoff altitude", action.set_takeoff_altitude(altitude_m))
        await self.link.call("takeoff", action.takeoff())

    async def start_offboard(self, first: BodyVelocity) -> None:
        """MAVSDK's order: one setpoint, then OFFBOARD (PX4) / GUIDED (ArduPilot)."""
        await self.send(first)
        await self.link.call("start offboard", self.link.offboard.start())
        self.offboard_active = True
        self.link.offboard_started = True

    async def send(self, setpoint: BodyVelocity) -> None:
        from mavsdk.asyncio.plugins.offboard import VelocityBodyYawspeed

        await self.link.offboard.set_velocity_body(
            VelocityBodyYawspeed(
                setpoint.forward_m_s,
                setpoint.right_m_s,
                setpoint.down_m_s,
                setpoint.yawspeed_deg_s,
            )
        )

    async def hold(self, reason: str) -> None:
        """Stop where it is: PX4 HOLD; ArduPilot BRAKE, then LOITER once stopped."""
        log.warning("hold: %s", reason)
        if self.offboard_active:
            await self.send(BodyVelocity(0.0, 0.0, 0.0, 0.0))
        if self.flavour is Flavour.PX4:
            await self.link.call("hold", self.link.action.hold())
        else:
            await self._ardupilot_mode(_ARDUCOPTER_BRAKE, "brake")
            await self._wait_stopped(5.0)
            await self._ardupilot_mode(_ARDUCOPTER_LOITER, "loiter")
        self.offboard_active = False
        self.link.offboard_started = False

    def release(self, reason: str) -> None:
        """Leave the vehicle to whoever took it out of offboard: no command now, and
        none at the link's close (its failsafe stop would send HOLD)."""
        log.warning("released: %s", reason)
        self.offboard_active = False
        self.link.offboard_started = False

    async def end_action(self, action: str) -> None:
        """The mission's end: ``land``, ``rtl`` or ``hold``."""
        if action == "hold":
            await self.hold("end action")
            return
        self.offboard_active = False
        self.link.offboard_started = False
        if action == "rtl":
            await self.link.call("return to launch", self.link.action.return_to_launch())
        else:
            await self.link.call("land", self.link.action.land())

    async def _ardupilot_mode(self, custom_mode: int, what: str) -> None:
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
        from mavsdk.plugins.mavlink_direct.mavlink_direct import MavlinkMessage

        system_id = int(await self.link.system.get_system_id())
        fields = {
            "target_system": system_id,
            "target_component": 1,
            "command": _MAV_CMD_DO_SET_MODE,
            "confirmation": 0,
            "param1": 1.0,  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            "param2": float(custom_mode),
            "param3": 0.0,
            "param4": 0.0,
            "param5": 0.0,
            "param6": 0.0,
            "param7": 0.0,
        }
        message = MavlinkMessage("COMMAND_LONG", 0, 0, system_id, 1, json.dumps(fields))
        direct = MavlinkDirectAsync(self.link.system)
        try:
            async with asyncio.timeout(5.0):
                ack: Any = await direct.send_command(message)
        except TimeoutError as exc:
            raise VehicleRefused(what, "no answer within 5 s") from exc
        result = json.loads(ack.fields_json or "{}").get("result")
        if result != 0:
            raise VehicleRefused(what, f"MAV_RESULT {result}")

    async def _wait_stopped(self, timeout_s: float) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while loop.time() < deadline:
            pv = await self.link.telemetry.position_velocity_ned()
            v = pv.velocity
            if math.hypot(v.north_m_s, v.east_m_s) < 0.3:
                return
            await asyncio.sleep(0.1)
