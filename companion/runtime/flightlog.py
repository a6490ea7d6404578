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

The channels, their fields and schemas: :mod:`companion.runtime.log_channels`.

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
import contextlib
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
from types import TracebackType
from typing import IO, Any, Final, Protocol, cast

from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import CompressionType, Writer

from companion.errors import ConfigError
from companion.runtime.log_channels import (
    CHANNELS,
    SCHEMAS,
    STATS_CHANNEL,
    check_payload,
    decode_png_b64,
    encode_png_b64,
)

log = logging.getLogger(__name__)

FORMAT_VERSION: Final = "1"


def time_ns(time_s: float) -> int:
    """Vehicle seconds as MCAP's unsigned nanoseconds; ValueError for negative or non-finite."""
    if not (math.isfinite(time_s) and time_s >= 0):
        raise ValueError(f"time_s must be finite and >= 0, got {time_s}")
    return round(time_s * 1e9)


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
        """Create the file, register every channel and start the writer thread. A log
        that cannot be created or written raises :class:`ConfigError` (``log``), before
        anything flies: the operator's one-line error, not a traceback."""
        with self._lock:
            if self._state != "new":
                raise RuntimeError(f"flight log {self.path} already {self._state}")
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._file = self.path.open("wb")
                writer = cast(_McapWriter, Writer(self._file, compression=CompressionType.ZSTD))
                writer.start(profile="", library="semantic-companion flightlog")
                self._file.flush()  # from now on the file reads as MCAP, even after a crash
            except OSError as exc:
                if self._file is not None:
                    with contextlib.suppress(OSError):
                        self._file.close()
                raise ConfigError("log", f"cannot write the flight log {self.path}: {exc}") from exc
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
            try:
                self.close()
            except OSError as log_exc:
                # A full or failing disk: the flight's outcome stands (a done mission
                # made exit 1 would be restarted by systemd and flown again); the
                # log's loss is reported, here and when the writer failed.
                log.error("flight log %s: lost: %s", self.path, log_exc)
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
            try:
                stream.close()  # flushes its buffer: fails too on a full disk
            except OSError as exc:
                log.error("flight log %s: closing failed: %s", self.path, exc)
                self._error = self._error or exc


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


__all__ = [
    "CHANNELS",
    "FORMAT_VERSION",
    "SCHEMAS",
    "STATS_CHANNEL",
    "FlightLog",
    "LogRecord",
    "check_payload",
    "decode_png_b64",
    "encode_png_b64",
    "read_log",
    "time_ns",
]
