"""A small blocking pymavlink ground station for tests."""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from pymavlink import mavutil

from sitl_mock import Flavour, LinkSpec, VehicleConfig, VehicleThread
from sitl_mock.modes import mode_by_name
from sitl_mock.testing import QUICK_READY_S

m = mavutil.mavlink

VELOCITY_ONLY_MASK = 0x0DC7  # position, acceleration, force, yaw and yaw rate ignored
VELOCITY_YAWRATE_MASK = 0x05C7


@dataclass
class Seen:
    """Latest telemetry the pilot has received."""

    north_m: float = math.nan
    east_m: float = math.nan
    down_m: float = math.nan
    vn_m_s: float = math.nan
    yaw_deg: float = math.nan
    custom_mode: int = -1
    armed: bool = False
    mode_changes: list[tuple[float, int]] = field(default_factory=list)
    texts: list[str] = field(default_factory=list)


class Pilot:
    def __init__(self, url: str) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        self.seen = Seen()
        self.history: list[Any] = []  # every message received, in order
        hb = self.conn.wait_heartbeat(timeout=10)
        assert hb is not None, f"no heartbeat on {url}"
        self.first_heartbeat = hb
        self.conn.target_system, self.conn.target_component = 1, 1
        self.autopilot = hb.autopilot

    def close(self) -> None:
        self.conn.close()

    def ask_for_streams(self, rate_hz: int = 20) -> None:
        """Ask for position, attitude and status, as a ground station must on ArduPilot.

        A real ArduCopter streams none of them until asked (its SRn_* rates
        default to 0); PX4 streams them anyway and takes the new rate.
        """
        for stream in (
            m.MAV_DATA_STREAM_POSITION,
            m.MAV_DATA_STREAM_EXTRA1,
            m.MAV_DATA_STREAM_EXTENDED_STATUS,
        ):
            self.conn.mav.request_data_stream_send(1, 1, stream, rate_hz, 1)

    def pump(self, seconds: float = 0.0) -> list[Any]:
        """Read everything that arrives for ``seconds``; update :attr:`seen`."""
        end = time.monotonic() + seconds
        got = []
        while True:
            wait_s = max(0.0, min(0.01, end - time.monotonic()))
            msg = self.conn.recv_match(blocking=True, timeout=wait_s)
            if msg is not None:
                got.append(msg)
                self.history.append(msg)
                self._observe(msg)
            if time.monotonic() >= end and msg is None:
                return got

    def _observe(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "LOCAL_POSITION_NED":
            self.seen.north_m, self.seen.east_m, self.seen.down_m = msg.x, msg.y, msg.z
            self.seen.vn_m_s = msg.vx
        elif kind == "ATTITUDE":
            self.seen.yaw_deg = math.degrees(msg.yaw)
        elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
            if msg.custom_mode != self.seen.custom_mode:
                self.seen.mode_changes.append((time.monotonic(), msg.custom_mode))
            self.seen.custom_mode = msg.custom_mode
            self.seen.armed = bool(msg.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED)
        elif kind == "STATUSTEXT":
            self.seen.texts.append(msg.text)

    def received(self, kind: str) -> list[Any]:
        """Every message of type ``kind`` received so far."""
        return [msg for msg in self.history if msg.get_type() == kind]

    def command(self, command: int, *params: float, timeout_s: float = 3.0) -> int:
        """Send COMMAND_LONG and return the result of the matching COMMAND_ACK."""
        p = [*params, *([0.0] * (7 - len(params)))]
        self.conn.mav.command_long_send(1, 1, command, 0, *p)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for msg in self.pump(0.02):
                if msg.get_type() == "COMMAND_ACK" and msg.command == command:
                    assert msg.target_system == 255 and msg.target_component == 190
                    return int(msg.result)
        raise AssertionError(f"no COMMAND_ACK for {command} in {timeout_s} s")

    def set_param(self, name: str, value: float, int_param: bool = False) -> None:
        wire = value
        ptype = m.MAV_PARAM_TYPE_INT32 if int_param else m.MAV_PARAM_TYPE_REAL32
        if int_param and self.autopilot == m.MAV_AUTOPILOT_PX4:
            import struct

            wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        self.conn.mav.param_set_send(1, 1, name.encode(), wire, ptype)
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            for msg in self.pump(0.02):
                if msg.get_type() == "PARAM_VALUE" and msg.param_id == name:
                    return
        raise AssertionError(f"no PARAM_VALUE echo for {name}")

    def velocity(
        self,
        vn: float,
        ve: float,
        vd: float,
        yaw_rate_rad_s: float | None = None,
        body: bool = False,
    ) -> None:
        frame = m.MAV_FRAME_BODY_NED if body else m.MAV_FRAME_LOCAL_NED
        mask = VELOCITY_ONLY_MASK if yaw_rate_rad_s is None else VELOCITY_YAWRATE_MASK
        self.conn.mav.set_position_target_local_ned_send(
            0, 1, 1, frame, mask, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0, yaw_rate_rad_s or 0.0
        )

    def stream(self, seconds: float, send: Callable[[], None], rate_hz: float = 20.0) -> None:
        """Call ``send`` at ``rate_hz`` for ``seconds`` while reading telemetry."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            send()
            self.pump(1.0 / rate_hz)

    def wait(
        self,
        ok: Callable[[Seen], bool],
        timeout_s: float,
        what: str,
        send: Callable[[], None] | None = None,
    ) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if send is not None:
                send()
            self.pump(0.05)
            if ok(self.seen):
                return
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}; seen={self.seen}")


NAN = math.nan


@contextlib.contextmanager
def flying_mock(
    flavour: str, ask_for_streams: bool = True, **config: object
) -> Iterator[tuple[VehicleThread, Pilot]]:
    """A mock on a TCP link and a pilot connected to it (that asked for its telemetry).

    Readiness is :data:`QUICK_READY_S` unless ``estimator_ready_s`` is given.
    """
    config.setdefault("estimator_ready_s", QUICK_READY_S)
    cfg = VehicleConfig(
        flavour=Flavour(flavour),
        links=(LinkSpec("tcpin", "127.0.0.1", 0),),
        **config,  # type: ignore[arg-type]
    )
    with VehicleThread(cfg) as thread:
        pilot = Pilot(f"tcp:127.0.0.1:{thread.vehicle.bound_ports[0]}")
        if ask_for_streams:
            pilot.ask_for_streams()
        try:
            yield thread, pilot
        finally:
            pilot.close()


def when_ready(pilot: Pilot, command: int, *params: float, timeout_s: float = 10.0) -> None:
    """Send ``command`` until accepted (refused while the estimate is not ready)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pilot.command(command, *params) == m.MAV_RESULT_ACCEPTED:
            return
        pilot.pump(0.3)
    raise AssertionError(f"command {command} never accepted")


def arm_when_ready(pilot: Pilot) -> None:
    when_ready(pilot, m.MAV_CMD_COMPONENT_ARM_DISARM, 1)


def custom(flavour: str, name: str) -> int:
    return mode_by_name(Flavour(flavour), name).custom_mode


def take_off(pilot: Pilot, flavour: str, altitude_m: float) -> None:
    if flavour == "px4":
        pilot.set_param("MIS_TAKEOFF_ALT", altitude_m)
        arm_when_ready(pilot)
        assert pilot.command(m.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, NAN) == 0
    else:
        when_ready(pilot, m.MAV_CMD_DO_SET_MODE, 1, 4)
        arm_when_ready(pilot)
        assert pilot.command(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, altitude_m) == 0
    pilot.wait(lambda s: s.down_m < -(altitude_m - 0.2), 30.0, f"{altitude_m} m")
    pilot.pump(1.0)
