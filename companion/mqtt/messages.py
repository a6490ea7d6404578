"""Topics and JSON payloads of ``companion/<vehicle_id>/...`` (the README's table).

Every payload is a frozen dataclass, serialised by :func:`encode` (UTF-8 JSON,
NaN/inf written as null). Distances in metres, speeds in m/s, angles in degrees,
times in seconds where named so.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any

from companion.runtime.run_types import Progress

COMMANDS = ("start", "abort", "pause", "resume", "rtl", "land")

# (QoS, retained) of each topic the companion publishes.
QOS_TELEMETRY = 0  # a lost one is replaced 0.25 s later
QOS_RELIABLE = 1  # status, acks, events


@dataclass(frozen=True)
class Topics:
    """The topic names for one vehicle."""

    vehicle_id: str

    @property
    def root(self) -> str:
        return f"companion/{self.vehicle_id}"

    @property
    def telemetry(self) -> str:
        return f"{self.root}/telemetry"

    @property
    def status(self) -> str:
        return f"{self.root}/status"

    @property
    def events(self) -> str:
        return f"{self.root}/events"

    @property
    def upload(self) -> str:
        return f"{self.root}/mission/upload"

    @property
    def mission_ack(self) -> str:
        return f"{self.root}/mission/ack"

    @property
    def command(self) -> str:
        return f"{self.root}/command"

    @property
    def command_ack(self) -> str:
        return f"{self.root}/command/ack"

    def reply(self, token: str) -> str:
        """A response topic an operator listens on for one request."""
        return f"{self.root}/reply/{token}"


@dataclass(frozen=True)
class Telemetry:
    """``telemetry`` (QoS 0, not retained), at ``mqtt.telemetry_rate_hz``.

    Attributes:
        time_s: wall-clock UNIX seconds when it was sent.
        vehicle_time_s: the estimate's vehicle time (autopilot boot seconds); None
            before the first pose.
        north_m, east_m, down_m, yaw_deg: pose NED from home; None before the first.
        latitude_deg, longitude_deg, altitude_amsl_m: None where the autopilot sends none.
        vn_m_s, ve_m_s, vd_m_s: velocity NED.
        flight_mode, armed, battery_pct (None: not reported), link: ``up`` / ``down``.
        mission_state: the runner's phase (``idle`` without a mission, ``paused``).
        mission_id, mission_digest: the mission loaded or flying (None: none).
        keyframe_rate_per_s: keyframes segmented per second over the last 2 s.
        cost_under_vehicle: cost 0..1 of the newest planning map under the vehicle;
            None without a map (idle) or off the map.
    """

    time_s: float
    vehicle_id: str
    vehicle_time_s: float | None
    north_m: float | None
    east_m: float | None
    down_m: float | None
    yaw_deg: float | None
    latitude_deg: float | None
    longitude_deg: float | None
    altitude_amsl_m: float | None
    vn_m_s: float | None
    ve_m_s: float | None
    vd_m_s: float | None
    flight_mode: str
    armed: bool
    battery_pct: float | None
    link: str
    mission_state: str
    mission_id: str | None
    mission_digest: str | None
    progress: Progress
    keyframe_rate_per_s: float
    cost_under_vehicle: float | None


@dataclass(frozen=True)
class Status:
    """``status`` (QoS 1, retained); the last will is ``{"state": "offline", ...}``.

    ``state``: ``idle`` (connected, no mission), ``loaded``, ``flying``, ``paused``,
    ``offline`` (the last will, or a clean stop). ``time_s``: wall-clock UNIX seconds.
    """

    state: str
    vehicle_id: str
    mission_id: str | None
    time_s: float


@dataclass(frozen=True)
class FieldErrorInfo:
    """One reason an upload was refused: the field's dotted path and why."""

    path: str
    reason: str


@dataclass(frozen=True)
class MissionAck:
    """``mission/ack`` (QoS 1), and the request's ResponseTopic when it has one.

    ``duplicate``: the same mission id and digest was already loaded or flying
    (nothing changed). ``replaced``: it took the place of a loaded or flying mission.
    """

    accepted: bool
    mission_id: str | None
    digest: str | None
    errors: tuple[FieldErrorInfo, ...] = ()
    replaced: bool = False
    duplicate: bool = False


@dataclass(frozen=True)
class CommandRequest:
    """``command`` (QoS 1). ``mission_id``: checked against the mission when given;
    ``id``: echoed in the ack."""

    command: str
    mission_id: str | None = None
    id: str | int | None = None


@dataclass(frozen=True)
class CommandAck:
    """``command/ack`` (QoS 1). ``reason``: why it was refused, or what was done."""

    command: str | None
    accepted: bool
    reason: str
    id: str | int | None = None


@dataclass(frozen=True)
class Event:
    """``events`` (QoS 1): a mission transition (``kind`` = ``transition``) or a
    failsafe, warning or notice. ``time_s``: wall-clock UNIX seconds;
    ``vehicle_time_s``: the flight log's stamp. ``data``: a transition's
    ``from_state``, ``to_state`` and ``reason``; ``mission_end`` (``not_started`` /
    ``not_flown``) on the event of a started mission that was never flown."""

    kind: str
    severity: str
    message: str
    mission_id: str | None
    time_s: float
    vehicle_time_s: float | None
    data: dict[str, Any] = field(default_factory=dict)


class PayloadError(ValueError):
    """A request that is not the JSON the topic takes. ``reason`` says why."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def _json(payload: bytes) -> Any:
    """``payload`` as JSON; PayloadError when it is not (nesting too deep for the
    decoder included: a RecursionError would otherwise escape into the bridge)."""
    try:
        return json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PayloadError(f"not JSON: {exc}") from exc
    except RecursionError:
        raise PayloadError("not JSON: nested too deep") from None


def parse_command(payload: bytes) -> CommandRequest:
    """A ``command`` payload; PayloadError names what is wrong."""
    data = _json(payload)
    if not isinstance(data, dict):
        raise PayloadError("must be a JSON object")
    unknown = sorted(set(data) - {"command", "mission_id", "id"})
    if unknown:
        raise PayloadError(f"{unknown[0]}: unknown key")
    command = data.get("command")
    if command not in COMMANDS:
        raise PayloadError(f"command: {command!r} is not one of {', '.join(COMMANDS)}")
    mission_id = data.get("mission_id")
    if mission_id is not None and not isinstance(mission_id, str):
        raise PayloadError("mission_id: must be a string")
    request_id = data.get("id")
    if request_id is not None and (
        isinstance(request_id, bool) or not isinstance(request_id, str | int)
    ):
        raise PayloadError("id: must be a string or an integer")
    return CommandRequest(command, mission_id, request_id)


def _clean(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


def encode(message: Any) -> bytes:
    """A payload dataclass as UTF-8 JSON (non-finite numbers as null)."""
    return json.dumps(_clean(dataclasses.asdict(message)), allow_nan=False).encode()


def command_id(payload: bytes) -> str | int | None:
    """The ``id`` of a command that failed to parse, when it has one (for the ack)."""
    try:
        data = _json(payload)
    except PayloadError:
        return None
    value = data.get("id") if isinstance(data, dict) else None
    return value if isinstance(value, str | int) and not isinstance(value, bool) else None
