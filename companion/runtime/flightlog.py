"""The flight log: one MCAP file per flight, JSON messages with a JSON Schema per channel.

Format
------
`MCAP <https://mcap.dev/spec>`_ (an open, documented container), zstd-compressed
chunks, message encoding ``json``, schema encoding ``jsonschema``: Foxglove
Studio opens it as it is, and :func:`read_log` (or any MCAP reader plus a JSON
parser) reads it back. A message's MCAP ``log_time`` and ``publish_time`` are
its vehicle time (seconds since the autopilot booted) in nanoseconds, and the
payload repeats it as ``time_s``. Every channel is registered when the log
opens, so an empty channel still shows in a viewer. The file's metadata record
``companion.flightlog`` holds ``format_version``.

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
                   cycle_ms, replanned, target_north_m, target_east_m, top (best rollouts:
                   [{forward_m_s, yawspeed_deg_s, total, scores: {critic: value}}])
``/mission``       time_s, from_state, to_state, reason
``/events``        time_s, kind, severity (``info`` | ``warning`` | ``critical``), message
``/log/stats``     written by the log itself, once, last, at close: time_s (the latest
                   message time), written (messages before this one), dropped (messages
                   refused because the queue was full or the writer failed), max_queue
=================  ==========================================================================

NaN and infinite numbers, which JSON lacks, are written as null in any field (the
schemas' descriptions say so): a reader takes null in a number field as unknown.

Writing never waits for the disk: :meth:`FlightLog.write` checks and encodes
the payload in the caller's thread and puts it on a bounded queue that one
writer thread drains; a full queue refuses the message (``False``, counted in
:attr:`FlightLog.dropped`) instead of blocking the control loop. The writer
closes a chunk at least every ``flush_interval_s`` so that a crash loses at most
about that much, and :func:`read_log` reads a file cut short up to its last
complete chunk.
"""

from __future__ import annotations

import asyncio
import base64
import io
import json
import logging
import math
import queue
import struct
import threading
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType, TracebackType
from typing import IO, Any, Final, Protocol, cast

import cv2
import numpy as np
import numpy.typing as npt
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import CompressionType, Writer

log = logging.getLogger(__name__)

FORMAT_VERSION: Final = "1"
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


def time_ns(time_s: float) -> int:
    """Vehicle seconds as MCAP's unsigned nanoseconds; ValueError for negative or non-finite."""
    if not (math.isfinite(time_s) and time_s >= 0):
        raise ValueError(f"time_s must be finite and >= 0, got {time_s}")
    return round(time_s * 1e9)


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


class _McapWriter(Protocol):
    """The part of :class:`mcap.writer.Writer` used here, typed (some of its methods are not)."""

    def start(self, profile: str = ..., library: str = ...) -> None: ...
    def register_schema(self, name: str, encoding: str, data: bytes) -> int: ...
    def register_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str] = ...
    ) -> int: ...
    def add_metadata(self, name: str, data: dict[str, str]) -> None: ...
    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = ...
    ) -> None: ...
    def finish(self) -> None: ...


_Item = tuple[int, int, bytes]  # channel id, log time (ns), encoded payload
_STOP: Final = object()


class FlightLog:
    """An MCAP flight log written by a background thread.

    Use as ``with FlightLog(path) as log:`` or ``async with``; :meth:`write` is
    thread-safe and never blocks, so it may be called from the event loop.
    The async form opens and closes the file in a worker thread.

    Args:
        path: the ``.mcap`` file to create (parent folders are created).
        max_queue: messages that may wait for the writer; beyond that they are dropped.
        flush_interval_s: longest time, s, between closing chunks (the most a crash loses).
    """

    def __init__(self, path: Path | str, max_queue: int = 10000, flush_interval_s: float = 1.0):
        if max_queue < 1:
            raise ValueError("max_queue must be >= 1")
        if not flush_interval_s > 0:
            raise ValueError("flush_interval_s must be > 0")
        self.path = Path(path)
        self.max_queue = max_queue
        self.flush_interval_s = flush_interval_s
        self._queue: queue.Queue[_Item | object] = queue.Queue(maxsize=max_queue)
        self._lock = threading.Lock()
        self._state = "new"  # new -> open -> closed
        self._dropped = 0
        self._accepted = 0
        self._latest_ns = 0
        self._channel_ids: dict[str, int] = {}
        self._thread: threading.Thread | None = None
        self._file: IO[bytes] | None = None
        self._writer: _McapWriter | None = None
        self._error: BaseException | None = None

    @property
    def dropped(self) -> int:
        """Messages refused so far: the queue was full, or the writer had failed."""
        with self._lock:
            return self._dropped

    @property
    def error(self) -> BaseException | None:
        """The exception that stopped the writer thread; None while it works."""
        return self._error

    def open(self) -> FlightLog:
        """Create the file, register every channel and start the writer thread."""
        with self._lock:
            if self._state != "new":
                raise RuntimeError(f"flight log {self.path} already {self._state}")
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = self.path.open("wb")
            writer = cast(_McapWriter, Writer(self._file, compression=CompressionType.ZSTD))
            writer.start(profile="", library="semantic-companion flightlog")
            self._file.flush()  # from now on the file reads as MCAP, even after a crash
            writer.add_metadata("companion.flightlog", {"format_version": FORMAT_VERSION})
            for channel, schema in SCHEMAS.items():
                schema_id = writer.register_schema(
                    schema["title"], "jsonschema", json.dumps(schema).encode()
                )
                self._channel_ids[channel] = writer.register_channel(channel, "json", schema_id)
            self._writer = writer
            self._state = "open"
        self._thread = threading.Thread(target=self._run, name="flightlog-writer", daemon=True)
        self._thread.start()
        return self

    def write(self, channel: str, time_s: float, payload: Mapping[str, Any]) -> bool:
        """Queue one message; True if accepted, False if dropped (queue full, writer failed).

        ``time_s`` is vehicle time, s; the payload gets it as ``time_s`` when it lacks
        one. Raises ValueError for an unknown channel, a reserved one (``/log/stats``),
        a payload that does not fit the channel's schema, or a bad time; RuntimeError
        when the log is not open.
        """
        if channel == STATS_CHANNEL:
            raise ValueError(f"{channel} is written by the log itself")
        stamp_ns = time_ns(time_s)
        body = dict(payload)
        if body.setdefault("time_s", time_s) != time_s:
            raise ValueError(f"{channel}: payload time_s {body['time_s']} != time_s {time_s}")
        data = json.dumps(check_payload(channel, body), separators=(",", ":")).encode()
        with self._lock:
            if self._state != "open":
                raise RuntimeError(f"flight log {self.path} is {self._state}, not open")
            if self._error is None:
                try:
                    self._queue.put_nowait((self._channel_ids[channel], stamp_ns, data))
                except queue.Full:
                    pass
                else:
                    self._accepted += 1
                    self._latest_ns = max(self._latest_ns, stamp_ns)
                    return True
            self._dropped += 1
            return False

    def close(self) -> None:
        """Write what is queued and the ``/log/stats`` message, finish the file.

        Blocks until the writer is done (use ``async with`` on the event loop).
        Raises the writer thread's exception, if it had one. Idempotent.
        """
        with self._lock:
            if self._state != "open":
                self._state = "closed"
                return
            self._state = "closed"
        self._queue.put(_STOP)  # may wait for room: the writer is draining
        assert self._thread is not None
        self._thread.join()
        if self._error is not None:
            raise self._error

    def __enter__(self) -> FlightLog:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._close_after(exc)

    async def __aenter__(self) -> FlightLog:
        return await asyncio.to_thread(self.open)

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await asyncio.to_thread(self._close_after, exc)

    def _close_after(self, exc: BaseException | None) -> None:
        if exc is None:
            self.close()
            return
        # Leaving on an exception: that one says what went wrong with the flight, so a
        # failing log is reported beside it rather than raised over it.
        try:
            self.close()
        except Exception as log_exc:
            log.error("flight log %s: %s (while leaving on %r)", self.path, log_exc, exc)

    def _run(self) -> None:
        writer, stream = self._writer, self._file
        assert writer is not None and stream is not None
        last_flush = time.monotonic()
        while True:
            try:
                item = self._queue.get(timeout=self.flush_interval_s)
            except queue.Empty:
                item = None
            if item is _STOP:
                break
            if self._error is not None:
                continue  # keep draining so that producers never wait on a dead writer
            try:
                if item is not None:
                    channel_id, stamp_ns, data = cast(_Item, item)
                    writer.add_message(channel_id, stamp_ns, data, stamp_ns)
                now = time.monotonic()
                if now - last_flush >= self.flush_interval_s:
                    self._flush(writer, stream)
                    last_flush = now
            except Exception as exc:  # disk full, file gone: the flight must go on
                log.error("flight log %s: writer failed: %s", self.path, exc)
                self._error = exc
        self._finish(writer, stream)

    @staticmethod
    def _flush(writer: _McapWriter, stream: IO[bytes]) -> None:
        # Writer.flush (mcap >= 1.6) closes the open chunk; older versions only write
        # full chunks, so there a crash may lose up to one chunk (1 MiB).
        flush = getattr(writer, "flush", None)
        if flush is not None:
            flush()
        stream.flush()

    def _finish(self, writer: _McapWriter, stream: IO[bytes]) -> None:
        try:
            if self._error is None:
                with self._lock:
                    stats = {
                        "time_s": self._latest_ns / 1e9,
                        "written": self._accepted,
                        "dropped": self._dropped,
                        "max_queue": self.max_queue,
                    }
                channel_id = self._channel_ids[STATS_CHANNEL]
                data = json.dumps(check_payload(STATS_CHANNEL, stats)).encode()
                writer.add_message(channel_id, self._latest_ns, data, self._latest_ns)
                writer.finish()
        except Exception as exc:
            log.error("flight log %s: finishing failed: %s", self.path, exc)
            self._error = exc
        finally:
            stream.close()


@dataclass(frozen=True)
class LogRecord:
    """One message of a flight log.

    Attributes:
        channel: topic name, e.g. ``/telemetry``.
        time_s: vehicle time, s (the MCAP log time).
        payload: the decoded JSON object.
    """

    channel: str
    time_s: float
    payload: dict[str, Any]


_MAGIC: Final = b"\x89MCAP0\r\n"  # the first 8 bytes of every MCAP file (the spec's magic)

# What mcap's readers raise on a file cut short: its own errors, or struct's on a short
# record header.
_READ_ERRORS: Final = (McapError, EOFError, struct.error)


def _record(topic: str, log_time_ns: int, data: bytes) -> LogRecord:
    payload = json.loads(data)
    if not isinstance(payload, dict):
        raise ValueError(f"{topic}: message is not a JSON object")
    return LogRecord(topic, log_time_ns / 1e9, payload)


def read_log(path: Path | str) -> Iterator[LogRecord]:
    """The messages of a flight log in time order (equal times in file order).

    A file cut short (the companion crashed or lost power) has no index; then
    its chunks are read in order up to the first incomplete one, a warning is
    logged and the records read so far come back, sorted by time. ValueError
    if the file is not MCAP at all.
    """
    with Path(path).open("rb") as stream:
        head = stream.read(len(_MAGIC))
        if head != _MAGIC:
            if _MAGIC.startswith(head):  # empty or shorter: cut short before the first write
                log.warning("flight log %s is empty (%d bytes)", path, len(head))
                return
            raise ValueError(f"{path}: not an MCAP file")
        stream.seek(0)
        try:
            reader = make_reader(stream)
            summary = reader.get_summary()
        except (*_READ_ERRORS, OSError):  # OSError: seeking before the start of a stub
            summary = None
        if summary is not None:
            for _, channel, message in reader.iter_messages(log_time_order=True):
                yield _record(channel.topic, message.log_time, message.data)
            return
    yield from _read_truncated(Path(path))


def _read_truncated(path: Path) -> Iterator[LogRecord]:
    records: list[LogRecord] = []
    with path.open("rb") as stream:
        try:
            for _, channel, message in NonSeekingReader(io.BufferedReader(stream)).iter_messages(
                log_time_order=False
            ):
                records.append(_record(channel.topic, message.log_time, message.data))
        except _READ_ERRORS as exc:
            log.warning(
                "flight log %s is incomplete (%r): %d messages read",
                path,
                exc,
                len(records),
            )
    records.sort(key=lambda r: r.time_s)
    yield from records
