"""The flight log's channels: each one's fields, its JSON Schema and the check every
payload passes before it is written (:mod:`companion.runtime.flightlog` writes and
reads the file).

Channels (:data:`SCHEMAS` holds each one's JSON Schema; every field listed is
required, ``|null`` marks those that may be null, ``?`` one that may be left out):

=================  ==========================================================================
channel            fields (units in the names; vehicle time in seconds)
=================  ==========================================================================
``/telemetry``     time_s, north_m, east_m, down_m (estimated NED position from home),
                   vn_m_s, ve_m_s, vd_m_s, roll_deg, pitch_deg, yaw_deg,
                   battery_pct|null (0-100; null: not reported), mode (flight mode),
                   armed, connected
``/setpoints``     time_s, forward_m_s, right_m_s, down_m_s, yawspeed_deg_s (body-frame
                   velocity sent), source (``planner`` | ``zero`` | ``hold``),
                   command_age_s|null (age of the planner command used; null: none)
``/keyframes``     time_s, capture_time_s (camera frame's vehicle time), keyframe (the gate
                   kept it), gate_probability (0-1), segment_ms|null (segmentation time;
                   null: not segmented), mask_png_b64?|null (small class-index PNG, base64)
``/costmap``       time_s, origin_north_m, origin_east_m (south-west corner), resolution_m,
                   rows, cols, cost_png_b64 (uint8 grey PNG, 0-255 = cost 0-1, row 0 =
                   south: pixel (i, j) is north index i, east index j), obstacle_png_b64|null
                   (uint8 PNG, non-zero = obstacle, same layout; null: none sent)
``/planner``       time_s, kind (planner name), forward_m_s, yawspeed_deg_s (chosen command),
                   admissible, reason|null (why not admissible / why held; null: no reason),
                   cycle_ms, replanned, replan_reason? ("" when not replanned),
                   seen_ahead_m?|null (seen ground along the heading, m) and
                   speed_limit_m_s?|null (the bound it set; null: bound off),
                   target_north_m, target_east_m, top (best rollouts:
                   [{forward_m_s, yawspeed_deg_s, total, scores: {critic: value}}])
``/mission``       time_s, from_state, to_state, reason
``/events``        time_s, kind, severity (``info`` | ``warning`` | ``critical``), message
``/log/stats``     written by the log itself, once, last, at close: time_s (the latest
                   message time), written (messages before this one), dropped (messages
                   refused because the queue was full or the writer failed), max_queue
=================  ==========================================================================

NaN and infinite numbers, which JSON lacks, are written as null in any field (the
schemas' descriptions say so): a reader takes null in a number field as unknown.
"""

from __future__ import annotations

import base64
import math
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any, Final

import cv2
import numpy as np
import numpy.typing as npt

STATS_CHANNEL: Final = "/log/stats"

JsonSchema = dict[str, Any]


def _field(kind: str | list[str], description: str, **extra: Any) -> JsonSchema:
    return {"type": kind, "description": description, **extra}


def _num(description: str) -> JsonSchema:
    return _field("number", description)


def _num_or_null(description: str) -> JsonSchema:
    return _field(["number", "null"], description)


def _object(
    title: str, description: str, fields: Mapping[str, JsonSchema], *optional: str
) -> JsonSchema:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": f"{description} NaN or infinite numbers are written as null.",
        "type": "object",
        "properties": dict(fields),
        "required": [name for name in fields if name not in optional],
    }


_TIME = _num("vehicle time, seconds since the autopilot booted")

SCHEMAS: Mapping[str, JsonSchema] = MappingProxyType(
    {
        "/telemetry": _object(
            "companion.Telemetry",
            "The vehicle's state as the autopilot reports it (estimate, NED from home).",
            {
                "time_s": _TIME,
                "north_m": _num("estimated position north of home, m"),
                "east_m": _num("estimated position east of home, m"),
                "down_m": _num("estimated position below home, m"),
                "vn_m_s": _num("velocity north, m/s"),
                "ve_m_s": _num("velocity east, m/s"),
                "vd_m_s": _num("velocity down, m/s"),
                "roll_deg": _num("roll, degrees"),
                "pitch_deg": _num("pitch, degrees"),
                "yaw_deg": _num("yaw (heading) from north, degrees"),
                "battery_pct": _num_or_null("battery remaining, 0-100 %; null: not reported"),
                "mode": _field("string", "flight mode name"),
                "armed": _field("boolean", "motors armed"),
                "connected": _field("boolean", "autopilot heartbeat seen recently"),
            },
        ),
        "/setpoints": _object(
            "companion.Setpoint",
            "A velocity setpoint sent to the autopilot (body frame, yaw rate).",
            {
                "time_s": _TIME,
                "forward_m_s": _num("forward velocity, m/s"),
                "right_m_s": _num("rightward velocity, m/s"),
                "down_m_s": _num("downward velocity, m/s"),
                "yawspeed_deg_s": _num("yaw rate, degrees/s, clockwise from above"),
                "source": _field("string", "where it came from", enum=["planner", "zero", "hold"]),
                "command_age_s": _num_or_null(
                    "age of the planner command it was made from, s; null: no command"
                ),
            },
        ),
        "/keyframes": _object(
            "companion.Keyframe",
            "One camera frame through the keyframe gate (and the segmenter if kept).",
            {
                "time_s": _TIME,
                "capture_time_s": _num("the frame's capture time, vehicle seconds"),
                "keyframe": _field("boolean", "the gate kept the frame"),
                "gate_probability": _num("the gate's keyframe probability, 0-1"),
                "segment_ms": _num_or_null("segmentation time, ms; null: not segmented"),
                "mask_png_b64": _field(
                    ["string", "null"],
                    "small uint8 class-index PNG, base64; null or absent: not sent",
                ),
            },
            "mask_png_b64",
        ),
        "/costmap": _object(
            "companion.CostMap",
            "The planner's cost map. Pixel (i, j) of the PNGs is grid cell (i, j): i counts "
            "north, j east, from the south-west corner (PNG row 0 = south edge).",
            {
                "time_s": _TIME,
                "origin_north_m": _num("south-west corner, m north of home"),
                "origin_east_m": _num("south-west corner, m east of home"),
                "resolution_m": _num("cell side, m"),
                "rows": _field("integer", "cells north"),
                "cols": _field("integer", "cells east"),
                "cost_png_b64": _field(
                    "string", "uint8 grey PNG of the planning cost, 0-255 = 0-1, base64"
                ),
                "obstacle_png_b64": _field(
                    ["string", "null"],
                    "uint8 PNG, non-zero = obstacle, base64; null: not sent",
                ),
            },
        ),
        "/planner": _object(
            "companion.PlannerCycle",
            "One planning cycle: the command chosen and the best-scored rollouts.",
            {
                "time_s": _TIME,
                "kind": _field("string", "planner name"),
                "forward_m_s": _num("chosen forward velocity, m/s"),
                "yawspeed_deg_s": _num("chosen yaw rate, degrees/s"),
                "admissible": _field("boolean", "a collision-free command was found"),
                "reason": _field(["string", "null"], "why not admissible or held; null: none"),
                "cycle_ms": _num("time the cycle took, ms"),
                "replanned": _field("boolean", "the global path was recomputed this cycle"),
                "replan_reason": _field("string", "why it was recomputed; empty: it was not"),
                "seen_ahead_m": _field(
                    ["number", "null"], "seen ground along the heading, m; null: bound off"
                ),
                "speed_limit_m_s": _field(
                    ["number", "null"],
                    "speed the seen ground allowed the chosen command, m/s; null: bound off",
                ),
                "target_north_m": _num("current target, m north of home"),
                "target_east_m": _num("current target, m east of home"),
                "top": _field(
                    "array",
                    "best rollouts, best first",
                    items={
                        "type": "object",
                        "properties": {
                            "forward_m_s": _num("rollout forward velocity, m/s"),
                            "yawspeed_deg_s": _num("rollout yaw rate, degrees/s"),
                            "total": _num("total score (higher is better)"),
                            "scores": {
                                "type": "object",
                                "description": "score of each critic, by name",
                                "additionalProperties": {"type": "number"},
                            },
                        },
                        "required": ["forward_m_s", "yawspeed_deg_s", "total", "scores"],
                    },
                ),
            },
            # Written since the speed bound; logs from before it have none.
            "replan_reason",
            "seen_ahead_m",
            "speed_limit_m_s",
        ),
        "/mission": _object(
            "companion.MissionTransition",
            "A state change of the mission runner.",
            {
                "time_s": _TIME,
                "from_state": _field("string", "state left"),
                "to_state": _field("string", "state entered"),
                "reason": _field("string", "why"),
            },
        ),
        "/events": _object(
            "companion.Event",
            "A notable event: failsafes, warnings, link changes.",
            {
                "time_s": _TIME,
                "kind": _field("string", "machine-readable event name"),
                "severity": _field("string", "how bad", enum=["info", "warning", "critical"]),
                "message": _field("string", "human-readable description"),
            },
        ),
        STATS_CHANNEL: _object(
            "companion.LogStats",
            "Written once by the log itself when it closes.",
            {
                "time_s": _num("latest message time, vehicle seconds"),
                "written": _field("integer", "messages accepted before this one"),
                "dropped": _field("integer", "messages refused: queue full, or the writer failed"),
                "max_queue": _field("integer", "the queue's capacity, messages"),
            },
        ),
    }
)
"""JSON Schema of each channel, by topic name."""

CHANNELS: Final = tuple(SCHEMAS)

# What a JSON Schema type name accepts, for the light top-level check in write().
_JSON_TYPES: Final[Mapping[str, tuple[type, ...]]] = {
    "number": (int, float),
    "integer": (int,),
    "boolean": (bool,),
    "string": (str,),
    "null": (type(None),),
    "array": (list,),
    "object": (dict,),
}


def _jsonable(value: Any, where: str, nonfinite: list[str]) -> Any:
    """``value`` as plain JSON types; numpy scalars and arrays become numbers and lists,
    NaN and infinities None (their paths appended to ``nonfinite``)."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    if value is None or isinstance(value, bool | str | int):
        return value
    if isinstance(value, float):
        # JSON has neither NaN nor infinity. Sensors do report NaN for "unknown" (MAVSDK
        # does), and a log that raised on one would take the flight down with it.
        if not math.isfinite(value):
            nonfinite.append(where)
            return None
        return value
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        for key, item in value.items():
            if not isinstance(key, str):
                raise ValueError(f"{where}: key {key!r} is not a string")
            out[key] = _jsonable(item, f"{where}.{key}", nonfinite)
        return out
    if isinstance(value, list | tuple):
        return [_jsonable(item, f"{where}[{k}]", nonfinite) for k, item in enumerate(value)]
    raise ValueError(f"{where}: {type(value).__name__} is not JSON-serialisable")


def _type_ok(value: Any, kind: str | list[str]) -> bool:
    kinds = [kind] if isinstance(kind, str) else kind
    for name in kinds:
        accepted = _JSON_TYPES[name]
        # bool is an int in Python but not a number in JSON Schema.
        if isinstance(value, bool) and bool not in accepted:
            continue
        if isinstance(value, accepted):
            return True
    return False


def check_payload(channel: str, payload: Mapping[str, Any]) -> dict[str, Any]:
    """The payload as plain JSON types, checked against the channel's schema's top level.

    Checks: the channel is known, every required field is present, no unknown
    field, each field's JSON type and enum. Nested values are only converted.
    A NaN or infinite number becomes null (unknown), in any field. Raises
    ValueError naming the channel and the field.
    """
    schema = SCHEMAS.get(channel)
    if schema is None:
        raise ValueError(f"unknown flight-log channel {channel!r}; known: {', '.join(CHANNELS)}")
    nonfinite: list[str] = []
    plain = _jsonable(payload, channel, nonfinite)
    if not isinstance(plain, dict):
        raise ValueError(f"{channel}: payload must be a mapping")
    props: dict[str, JsonSchema] = schema["properties"]
    missing = [name for name in schema["required"] if name not in plain]
    if missing:
        raise ValueError(f"{channel}: missing fields {missing}")
    unknown = sorted(set(plain) - set(props))
    if unknown:
        raise ValueError(f"{channel}: unknown fields {unknown}")
    unknown_numbers = {path.removeprefix(f"{channel}.") for path in nonfinite}
    for name, value in plain.items():
        spec = props[name]
        if name in unknown_numbers and _type_ok(0.0, spec["type"]):
            continue  # a number field holding NaN: written as null, read as unknown
        if not _type_ok(value, spec["type"]):
            raise ValueError(f"{channel}.{name}: {value!r} is not of type {spec['type']}")
        if "enum" in spec and value not in spec["enum"]:
            raise ValueError(f"{channel}.{name}: {value!r} is not one of {spec['enum']}")
    return plain


def encode_png_b64(image: npt.NDArray[np.uint8]) -> str:
    """A uint8 image (grey or BGR) as base64 PNG text, for ``*_png_b64`` fields."""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image))
    if not ok:
        raise ValueError(f"cannot encode an image of shape {image.shape} as PNG")
    return base64.b64encode(buf.tobytes()).decode("ascii")


def decode_png_b64(text: str) -> npt.NDArray[np.uint8]:
    """Inverse of :func:`encode_png_b64` (channels as stored); ValueError if not a PNG."""
    raw = np.frombuffer(base64.b64decode(text), np.uint8)
    image = cv2.imdecode(raw, cv2.IMREAD_UNCHANGED)
    if image is None or image.dtype != np.uint8:
        raise ValueError("not a uint8 PNG")
    return np.asarray(image, np.uint8)


__all__ = [
    "CHANNELS",
    "SCHEMAS",
    "STATS_CHANNEL",
    "JsonSchema",
    "check_payload",
    "decode_png_b64",
    "encode_png_b64",
]
