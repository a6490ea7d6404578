"""The MAVLink services of the mock: what turns messages into autopilot requests and back.

:class:`MavlinkServices` decodes COMMAND_LONG / COMMAND_INT, SET_MODE and
SET_POSITION_TARGET_LOCAL_NED into :class:`~sitl_mock.autopilot.Autopilot`
requests and answers with COMMAND_ACKs addressed to the sender; it serves the
parameter protocol, message intervals (SET/GET_MESSAGE_INTERVAL,
REQUEST_MESSAGE, REQUEST_DATA_STREAM and ArduPilot's SRn_* stream-rate
parameters), STATUSTEXT, an empty mission list, PING and TIMESYNC; and it
schedules the telemetry of every channel.

Stream rates belong to the *link*, not to one client's connection: what a
client asked for stays in force for the next client on the same link, as on a
real autopilot's MAVLink instance. PX4 streams its default set unasked;
ArduCopter streams only HEARTBEAT, TIMESYNC and STATUSTEXT until a client
asks (its SRn_* rates default to 0).

Everything here runs on the vehicle's event loop. A handler that raises is
logged and recorded in :attr:`MavlinkServices.handler_errors`; the link stays up.
"""

from __future__ import annotations

import logging
import math
import traceback
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock import telemetry as tm
from sitl_mock.autopilot import (
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_UNSUPPORTED,
    Autopilot,
    Setpoint,
)
from sitl_mock.dynamics import Vec3, VehicleState, _vec
from sitl_mock.faults import FaultPlan
from sitl_mock.links import Channel
from sitl_mock.modes import Flavour, decode_do_set_mode, mode_by_custom
from sitl_mock.params import ParamStore, parse_stream_rate_param, stream_rate_param

log = logging.getLogger(__name__)

FORCE_MAGIC = 21196  # param2 of ARM_DISARM that forces it, per the MAVLink spec
MIN_INTERVAL_S = 0.005  # fastest stream the mock serves (200 Hz)

# SET_POSITION_TARGET_LOCAL_NED type_mask bits (MAVLink POSITION_TARGET_TYPEMASK).
_IGNORE_POS = 0b111
_IGNORE_VEL = 0b111 << 3
_IGNORE_YAW = 1 << 10
_IGNORE_YAW_RATE = 1 << 11

Handler = Callable[[Channel, Any], None]


@dataclass(frozen=True)
class HandlerError:
    """A message handler that raised (a bug in the mock, or a message it mishandles).

    Attributes:
        time_s: vehicle time, seconds since start.
        channel: name of the channel the message came in on.
        message_type: the MAVLink message name, e.g. ``COMMAND_LONG``.
        error: ``repr`` of the exception.
        traceback: the formatted traceback.
    """

    time_s: float
    channel: str
    message_type: str
    error: str
    traceback: str


def _int(value: float, default: int = 0) -> int:
    """A command parameter as an int; NaN (MAVLink's "unused") gives ``default``."""
    return int(value) if math.isfinite(value) else default


def _rotate_yaw(body: Sequence[float], yaw_rad: float) -> Vec3:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    x, y, z = body
    return _vec((c * x - s * y, s * x + c * y, z))


def decode_setpoint(msg: Any, now_s: float, state: VehicleState) -> Setpoint | None:
    """Resolve a SET_POSITION_TARGET_LOCAL_NED as the MAVLink spec defines its frames.

    Returns None for frames the mock does not fly and for non-finite values (it
    then ignores the message, as PX4 does for unsupported frames).
    """
    frame, mask = int(msg.coordinate_frame), int(msg.type_mask)
    pos = None if mask & _IGNORE_POS == _IGNORE_POS else (msg.x, msg.y, msg.z)
    vel = None if mask & _IGNORE_VEL == _IGNORE_VEL else (msg.vx, msg.vy, msg.vz)
    yaw = state.yaw_rad
    here = state.position_ned_m
    if frame == mavlink.MAV_FRAME_LOCAL_NED:
        p = _vec(pos) if pos else None
        v = _vec(vel) if vel else None
    elif frame == mavlink.MAV_FRAME_LOCAL_OFFSET_NED:
        p = here + _vec(pos) if pos else None
        v = _vec(vel) if vel else None
    elif frame == mavlink.MAV_FRAME_BODY_NED:
        # Deprecated frame: positions as LOCAL_NED, velocities in the body's heading frame.
        p = _vec(pos) if pos else None
        v = _rotate_yaw(vel, yaw) if vel else None
    elif frame in (mavlink.MAV_FRAME_BODY_OFFSET_NED, mavlink.MAV_FRAME_BODY_FRD):
        p = here + _rotate_yaw(pos, yaw) if pos else None
        v = _rotate_yaw(vel, yaw) if vel else None
    else:
        return None
    yaw_target = None if mask & _IGNORE_YAW else float(msg.yaw)
    rate_target = None if mask & _IGNORE_YAW_RATE else float(msg.yaw_rate)
    if frame in (mavlink.MAV_FRAME_BODY_OFFSET_NED, mavlink.MAV_FRAME_BODY_FRD) and (
        yaw_target is not None
    ):
        yaw_target = yaw + yaw_target
    values = [x for x in (p, v) if x is not None]
    if any(not np.all(np.isfinite(x)) for x in values):
        return None
    if yaw_target is not None and not math.isfinite(yaw_target):
        yaw_target = None
    if rate_target is not None and not math.isfinite(rate_target):
        rate_target = None
    return Setpoint(now_s, p, v, yaw_target, rate_target)


class MavlinkServices:
    """MAVLink in and out for one vehicle: requests, parameters, streams, texts.

    Args:
        autopilot: the flight stack the requests go to (its clock is the services' clock).
        params: the parameter store shared with the autopilot.
        links: how many links the vehicle serves (each keeps its own stream rates).
        system_id, component_id: the vehicle's MAVLink identity.
        snapshot: builds the telemetry snapshot of the vehicle now.
        truth: the true state now (body-frame setpoints are resolved against it).
        faults: the fault plan in force.
    """

    def __init__(
        self,
        autopilot: Autopilot,
        params: ParamStore,
        *,
        links: int,
        system_id: int,
        component_id: int,
        snapshot: Callable[[], tm.Snapshot],
        truth: Callable[[], VehicleState],
        faults: Callable[[], FaultPlan],
    ) -> None:
        self._autopilot = autopilot
        self._flavour = autopilot.flavour
        self._params = params
        self._system_id = system_id
        self._component_id = component_id
        self._snapshot = snapshot
        self._truth = truth
        self._faults = faults
        self._channels: list[Channel] = []
        # Per link: message id -> interval (s; inf = off) a client set explicitly.
        self._intervals_s: list[dict[int, float]] = [{} for _ in range(links)]
        self._statustext_log: deque[str] = deque(maxlen=200)
        self.handler_errors: list[HandlerError] = []
        # Message type -> handler. Public so that a test can put a broken one in.
        self.handlers: dict[str, Handler] = {
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_set_position_target_local_ned,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "PING": self._on_ping,
            "TIMESYNC": self._on_timesync,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_CLEAR_ALL": self._on_mission_clear_all,
            "MISSION_COUNT": self._on_mission_count,
        }

    # ------------------------------------------------------------- channels
    def channel_opened(self, channel: Channel) -> None:
        channel.next_due_s.clear()  # every stream is due at once
        self._channels.append(channel)

    def channel_closed(self, channel: Channel) -> None:
        if channel in self._channels:
            self._channels.remove(channel)

    @property
    def statustexts(self) -> list[str]:
        """STATUSTEXT messages sent so far (newest last, at most 200)."""
        return list(self._statustext_log)

    # ------------------------------------------------------------- messages
    def on_message(self, channel: Channel, msg: Any) -> None:
        """Handle one message from ``channel``; a handler's crash is recorded, not raised."""
        kind = msg.get_type()
        if hasattr(msg, "target_system") and msg.target_system not in (0, self._system_id):
            return
        if (
            hasattr(msg, "target_component")
            and msg.target_component not in (0, self._component_id)
            and kind != "PING"
        ):
            return
        handler = self.handlers.get(kind)
        if handler is None:
            return
        try:
            handler(channel, msg)
        except Exception as exc:
            # A message the mock cannot handle must not take the link down with it,
            # but it must not pass unseen either: tests fail on handler_errors.
            log.exception("%s: handling %s failed", channel.name, kind)
            self.handler_errors.append(
                HandlerError(
                    self._autopilot.time_s,
                    channel.name,
                    kind,
                    repr(exc),
                    traceback.format_exc(),
                )
            )

    def _ack(self, channel: Channel, msg: Any, command: int, result: int) -> None:
        channel.send(
            channel.mav.command_ack_encode(
                command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def _on_command_long(self, channel: Channel, msg: Any) -> None:
        params = (
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.param5,
            msg.param6,
            msg.param7,
        )
        self._command(channel, msg, int(msg.command), params)

    def _on_command_int(self, channel: Channel, msg: Any) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7, msg.z)
        self._command(channel, msg, int(msg.command), params)

    def _command(self, channel: Channel, msg: Any, command: int, p: tuple[float, ...]) -> None:
        plan = self._faults()
        if command in plan.ignored_commands:
            return
        if command in plan.refused_commands:
            self._ack(channel, msg, command, MAV_RESULT_DENIED)
            return
        result = self._execute(channel, command, p)
        # The autopilot's reasons go out before its answer, as the real ones send them.
        self.flush_texts()
        self._ack(channel, msg, command, result)

    def _execute(self, channel: Channel, command: int, p: tuple[float, ...]) -> int:
        c = mavlink
        ap = self._autopilot
        if command == c.MAV_CMD_COMPONENT_ARM_DISARM:
            return ap.arm_disarm(p[0] >= 0.5, _int(p[1]) == FORCE_MAGIC)
        if command == c.MAV_CMD_NAV_TAKEOFF:
            return ap.takeoff(p[6])
        if command == c.MAV_CMD_NAV_LAND:
            return ap.land()
        if command == c.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return ap.return_to_launch()
        if command == c.MAV_CMD_DO_SET_MODE:
            mode = decode_do_set_mode(self._flavour, _int(p[1]), _int(p[2]))
            return ap.request_mode(mode, number=_int(p[1]))
        if command == c.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(channel, _int(p[0], -1), p[1] if math.isfinite(p[1]) else 0.0)
        if command == c.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = _int(p[0], -1)
            interval = self.interval_s(channel.link_index, msg_id)
            # MESSAGE_INTERVAL: -1 a stream that is off, 0 one the vehicle cannot send.
            if not self._streamable(msg_id):
                us = 0
            else:
                us = -1 if math.isinf(interval) else int(interval * 1e6)
            channel.send(channel.mav.message_interval_encode(max(msg_id, 0), us))
            return MAV_RESULT_ACCEPTED
        if command == c.MAV_CMD_REQUEST_MESSAGE:
            return self._send_once(channel, _int(p[0], -1))
        if command == c.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self._send_once(channel, tm.MSG_AUTOPILOT_VERSION)
        if command == c.MAV_CMD_GET_HOME_POSITION:
            return self._send_once(channel, tm.MSG_HOME_POSITION)
        return MAV_RESULT_UNSUPPORTED

    def _on_set_mode(self, channel: Channel, msg: Any) -> None:
        custom = int(msg.custom_mode)
        result = self._autopilot.request_mode(mode_by_custom(self._flavour, custom), number=custom)
        self.flush_texts()
        if self._flavour is Flavour.PX4:
            # PX4 answers SET_MODE with a COMMAND_ACK carrying the message id;
            # ArduPilot stopped acknowledging SET_MODE in 2024.
            self._ack(channel, msg, int(mavlink.MAVLINK_MSG_ID_SET_MODE), result)

    def _on_set_position_target_local_ned(self, channel: Channel, msg: Any) -> None:
        sp = decode_setpoint(msg, self._autopilot.time_s, self._truth())
        if sp is not None:
            self._autopilot.setpoint(sp)

    def _on_ping(self, channel: Channel, msg: Any) -> None:
        if msg.target_system == 0 and msg.target_component == 0:
            channel.send(
                channel.mav.ping_encode(
                    msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                )
            )

    def _on_timesync(self, channel: Channel, msg: Any) -> None:
        if msg.tc1 == 0:  # a request; a reply to the vehicle's own request needs no answer
            channel.send(channel.mav.timesync_encode(int(self._autopilot.time_s * 1e9), msg.ts1))

    # -------------------------------------------------------------- streams
    def interval_s(self, link_index: int, msg_id: int) -> float:
        """The interval at which ``msg_id`` streams on link ``link_index``, seconds (inf: off)."""
        if not 0 <= link_index < len(self._intervals_s) or not self._streamable(msg_id):
            return math.inf
        asked = self._intervals_s[link_index].get(msg_id)
        if asked is not None:
            return asked
        return self._default_interval_s(link_index, msg_id)

    def _streamable(self, msg_id: int) -> bool:
        """Whether the flavour can send ``msg_id`` at all."""
        if msg_id not in tm.BUILDERS:
            return False
        return self._flavour is Flavour.ARDUPILOT or msg_id not in tm.ARDUPILOT_ONLY

    def _default_interval_s(self, link_index: int, msg_id: int) -> float:
        if self._flavour is Flavour.PX4:
            hz = tm.DEFAULT_RATES_HZ.get(msg_id)
            return 1.0 / hz if hz else math.inf
        hz = tm.ARDUPILOT_FIXED_RATES_HZ.get(msg_id)
        if hz:
            return 1.0 / hz
        group = tm.group_of(msg_id)
        if group is None:
            return math.inf
        rate_hz = self._params.get(stream_rate_param(link_index, group.param_suffix))
        return 1.0 / rate_hz if rate_hz > 0 else math.inf

    def _restart(self, link_index: int, msg_ids: Sequence[int]) -> None:
        """Make ``msg_ids`` due at once on every channel of the link (after a rate change)."""
        for channel in self._channels:
            if channel.link_index == link_index:
                for msg_id in msg_ids:
                    channel.next_due_s.pop(msg_id, None)

    def _set_interval(self, channel: Channel, msg_id: int, interval_us: float) -> int:
        if not self._streamable(msg_id):
            return MAV_RESULT_DENIED
        intervals = self._intervals_s[channel.link_index]
        if interval_us < 0:
            intervals[msg_id] = math.inf
        elif interval_us == 0:
            intervals.pop(msg_id, None)  # back to the default
        else:
            intervals[msg_id] = max(interval_us * 1e-6, MIN_INTERVAL_S)
        self._restart(channel.link_index, (msg_id,))
        return MAV_RESULT_ACCEPTED

    def _on_request_data_stream(self, channel: Channel, msg: Any) -> None:
        rate_hz = 0 if msg.start_stop == 0 else int(msg.req_message_rate)
        link = channel.link_index
        for group in tm.stream_groups(int(msg.req_stream_id)):
            if self._flavour is Flavour.ARDUPILOT:
                # ArduPilot sets the link's stream-rate parameter, which also
                # replaces intervals set per message for the group's members.
                self._params.set(stream_rate_param(link, group.param_suffix), rate_hz)
                for msg_id in group.messages:
                    self._intervals_s[link].pop(msg_id, None)
            else:
                for msg_id in group.messages:
                    self._intervals_s[link][msg_id] = 1.0 / rate_hz if rate_hz else math.inf
            self._restart(link, group.messages)

    def _withheld(self, msg_id: int, snap: tm.Snapshot) -> bool:
        """Messages ArduCopter has nothing for yet: no local position or home before its EKF."""
        return (
            self._flavour is Flavour.ARDUPILOT
            and not snap.estimate_ready
            and msg_id in (tm.MSG_LOCAL_POSITION_NED, tm.MSG_HOME_POSITION)
        )

    def _send_once(self, channel: Channel, msg_id: int) -> int:
        if msg_id == tm.MSG_AUTOPILOT_VERSION:
            channel.send(tm.autopilot_version(channel.mav, self._flavour, self._system_id))
            return MAV_RESULT_ACCEPTED
        builder = tm.BUILDERS.get(msg_id)
        if builder is None or not self._streamable(msg_id):
            return MAV_RESULT_DENIED
        snap = self._snapshot()
        # Accepted even when there is nothing to send yet, as ArduPilot does for home.
        if not self._withheld(msg_id, snap):
            channel.send(builder(channel.mav, snap))
        return MAV_RESULT_ACCEPTED

    def send_telemetry(self) -> None:
        """Send whatever is due on every channel (call once a physics tick)."""
        if not self._channels:
            return
        now = self._autopilot.time_s
        snap: tm.Snapshot | None = None
        heartbeat_stopped = self._faults().heartbeat_stopped(now)
        for channel in list(self._channels):
            for msg_id, builder in tm.BUILDERS.items():
                interval = self.interval_s(channel.link_index, msg_id)  # inf if not streamable
                if math.isinf(interval):
                    channel.next_due_s.pop(msg_id, None)
                    continue
                due = channel.next_due_s.get(msg_id, now)
                if now < due:
                    continue
                # Keep the phase; skip missed slots rather than bursting.
                channel.next_due_s[msg_id] = max(due + interval, now)
                if msg_id == tm.MSG_HEARTBEAT and heartbeat_stopped:
                    continue
                snap = snap or self._snapshot()
                if not self._withheld(msg_id, snap):
                    channel.send(builder(channel.mav, snap))

    # ---------------------------------------------------------- status text
    def statustext(self, severity: int, text: str) -> None:
        """Send a STATUSTEXT on every channel and keep it in :attr:`statustexts`."""
        self._statustext_log.append(text)
        log.info("STATUSTEXT %s", text)
        for channel in list(self._channels):
            channel.send(channel.mav.statustext_encode(severity, text.encode()[:50]))

    def flush_texts(self) -> None:
        """Send the status texts the autopilot has queued."""
        for text in self._autopilot.take_texts():
            self.statustext(text.severity, text.text)

    # ---------------------------------------------------------------- params
    def _param_value(self, channel: Channel, index: int) -> None:
        spec = self._params.spec(index)
        channel.send(
            channel.mav.param_value_encode(
                spec.name.encode(),
                self._params.encode(index),
                spec.param_type,
                len(self._params),
                index,
            )
        )

    def _on_param_request_list(self, channel: Channel, msg: Any) -> None:
        for index in range(len(self._params)):
            self._param_value(channel, index)

    def _on_param_request_read(self, channel: Channel, msg: Any) -> None:
        index: int | None = int(msg.param_index)
        if index is None or index < 0:
            index = self._params.index_of(str(msg.param_id).rstrip("\x00"))
        if index is None or index >= len(self._params):
            return  # real autopilots stay silent; the client times out
        self._param_value(channel, index)

    def _on_param_set(self, channel: Channel, msg: Any) -> None:
        name = str(msg.param_id).rstrip("\x00")
        index = self._params.index_of(name)
        if index is None:
            self.statustext(int(mavlink.MAV_SEVERITY_WARNING), f"Unknown parameter {name}")
            return
        try:
            self._params.set(name, self._params.decode(index, float(msg.param_value)))
        except ValueError as exc:
            self.statustext(int(mavlink.MAV_SEVERITY_WARNING), str(exc)[:50])
        else:
            self._stream_rate_changed(name)
        for ch in list(self._channels):
            self._param_value(ch, index)

    def _stream_rate_changed(self, name: str) -> None:
        """After a PARAM_SET: an ArduPilot group rate replaces what was asked per message."""
        rate = parse_stream_rate_param(name) if self._flavour is Flavour.ARDUPILOT else None
        if rate is None:
            return
        link, suffix = rate
        group = tm.group_by_suffix(suffix)
        if group is None or link >= len(self._intervals_s):
            return
        for msg_id in group.messages:
            self._intervals_s[link].pop(msg_id, None)
        self._restart(link, group.messages)

    # --------------------------------------------------------------- mission
    def _on_mission_request_list(self, channel: Channel, msg: Any) -> None:
        channel.send(
            channel.mav.mission_count_encode(
                msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0)
            )
        )

    def _on_mission_clear_all(self, channel: Channel, msg: Any) -> None:
        channel.send(
            channel.mav.mission_ack_encode(
                msg.get_srcSystem(),
                msg.get_srcComponent(),
                mavlink.MAV_MISSION_ACCEPTED,
                getattr(msg, "mission_type", 0),
            )
        )

    def _on_mission_count(self, channel: Channel, msg: Any) -> None:
        # Missions are the companion's business; the mock does not fly them.
        result = mavlink.MAV_MISSION_ACCEPTED if msg.count == 0 else mavlink.MAV_MISSION_UNSUPPORTED
        channel.send(
            channel.mav.mission_ack_encode(
                msg.get_srcSystem(),
                msg.get_srcComponent(),
                result,
                getattr(msg, "mission_type", 0),
            )
        )
