"""The flight log: schemas, round trip, the never-blocking queue, files cut short."""

from __future__ import annotations

import asyncio
import json
import math
import resource
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from companion.runtime import log_channels
from companion.runtime.flightlog import (
    CHANNELS,
    SCHEMAS,
    STATS_CHANNEL,
    FlightLog,
    LogRecord,
    decode_png_b64,
    encode_png_b64,
    read_log,
)

# The names the rest of the application writes; renaming one breaks its producers.
EXPECTED_CHANNELS = {
    "/telemetry",
    "/setpoints",
    "/keyframes",
    "/costmap",
    "/planner",
    "/mission",
    "/events",
    STATS_CHANNEL,
}


def payloads() -> dict[str, dict[str, Any]]:
    """One valid payload per writable channel, with numpy values where producers have them."""
    cost = np.arange(12, dtype=np.uint8).reshape(3, 4) * 20
    return {
        "/telemetry": {
            "north_m": np.float64(1.5),
            "east_m": np.float32(-2.25),
            "down_m": -10.0,
            "vn_m_s": 0.5,
            "ve_m_s": 0.0,
            "vd_m_s": 0,
            "roll_deg": 1.0,
            "pitch_deg": -2.0,
            "yaw_deg": 90.0,
            "battery_pct": None,
            "mode": "OFFBOARD",
            "armed": np.bool_(True),
            "connected": True,
        },
        "/setpoints": {
            "forward_m_s": 2.0,
            "right_m_s": 0.0,
            "down_m_s": 0.0,
            "yawspeed_deg_s": 5.0,
            "source": "planner",
            "command_age_s": 0.12,
        },
        "/keyframes": {
            "capture_time_s": 11.95,
            "keyframe": True,
            "gate_probability": np.float32(0.75),
            "segment_ms": 42.0,
            "mask_png_b64": None,
        },
        "/costmap": {
            "origin_north_m": -5.0,
            "origin_east_m": -5.0,
            "resolution_m": 0.5,
            "rows": np.int64(3),
            "cols": 4,
            "cost_png_b64": encode_png_b64(cost),
            "obstacle_png_b64": None,
        },
        "/planner": {
            "kind": "semantic-dwa",
            "forward_m_s": 2.0,
            "yawspeed_deg_s": 5.0,
            "admissible": True,
            "reason": None,
            "cycle_ms": 7.5,
            "replanned": False,
            "target_north_m": 30.0,
            "target_east_m": 40.0,
            "top": [
                {
                    "forward_m_s": 2.0,
                    "yawspeed_deg_s": 5.0,
                    "total": 0.8,
                    "scores": {"heading": np.float32(0.5), "cost": 0.25},
                }
            ],
        },
        "/mission": {"from_state": "TAKEOFF", "to_state": "CRUISE", "reason": "altitude reached"},
        "/events": {"kind": "link_lost", "severity": "warning", "message": "no heartbeat for 1 s"},
    }


def plain(value: Any) -> Any:
    """What JSON gives back for a payload (numpy values as Python numbers)."""
    return json.loads(json.dumps(value, default=lambda v: v.item()))


def test_the_channels_are_the_documented_ones() -> None:
    assert set(CHANNELS) == EXPECTED_CHANNELS
    doc = log_channels.__doc__ or ""
    for channel, schema in SCHEMAS.items():
        assert f"``{channel}``" in doc, f"{channel} missing from the module's table"
        assert schema["type"] == "object"
        assert "time_s" in schema["required"]
        assert set(schema["required"]) <= set(schema["properties"])
        for name in schema["properties"]:
            assert name in doc, f"{channel}.{name} missing from the module's table"


def test_round_trip_gives_the_payloads_back(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    sent = payloads()
    with FlightLog(path) as log:
        for k, (channel, payload) in enumerate(sent.items()):
            assert log.write(channel, 10.0 + 0.5 * k, payload)
    records = list(read_log(path))
    assert [r.channel for r in records] == [*sent, STATS_CHANNEL]
    for k, (record, (channel, payload)) in enumerate(zip(records, sent.items(), strict=False)):
        assert record.time_s == pytest.approx(10.0 + 0.5 * k, abs=1e-9)
        assert record.payload == {"time_s": 10.0 + 0.5 * k, **plain(payload)}, channel
    stats = records[-1].payload
    assert stats == {"time_s": 13.0, "written": len(sent), "dropped": 0, "max_queue": 10000}
    cost = decode_png_b64(records[3].payload["cost_png_b64"])
    np.testing.assert_array_equal(cost, np.arange(12, dtype=np.uint8).reshape(3, 4) * 20)


def test_records_come_back_in_time_order(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    times = [3.0, 1.0, 2.0, 1.0]
    with FlightLog(path) as log:
        for k, t in enumerate(times):
            log.write("/mission", t, {"from_state": str(k), "to_state": "x", "reason": "r"})
    got = [(r.time_s, r.payload["from_state"]) for r in read_log(path) if r.channel == "/mission"]
    assert got == [(1.0, "1"), (1.0, "3"), (2.0, "2"), (3.0, "0")]


def test_the_file_is_foxglove_ready_mcap(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    with FlightLog(path) as log:
        log.write("/events", 1.0, payloads()["/events"])
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    topics = {c.topic: c for c in summary.channels.values()}
    assert set(topics) == EXPECTED_CHANNELS  # every channel registered, even empty ones
    for topic, channel in topics.items():
        schema = summary.schemas[channel.schema_id]
        assert channel.message_encoding == "json"
        assert schema.encoding == "jsonschema"
        assert json.loads(schema.data) == SCHEMAS[topic]
    assert summary.statistics is not None
    assert summary.statistics.message_start_time == 1_000_000_000  # vehicle time in ns


@pytest.mark.parametrize(
    ("channel", "change", "match"),
    [
        ("/telemetry", {"north_m": "1"}, r"/telemetry\.north_m"),
        ("/telemetry", {"north_m": True}, r"north_m"),  # a bool is no number in JSON Schema
        ("/telemetry", {"mode": float("nan")}, r"mode: None is not of type string"),
        ("/telemetry", {"armed": 1}, r"armed"),
        ("/telemetry", {"extra_m": 1.0}, r"unknown fields \['extra_m'\]"),
        ("/setpoints", {"source": "joystick"}, r"source.*not one of"),
        ("/events", {"severity": "fatal"}, r"severity"),
        ("/costmap", {"rows": 3.5}, r"rows"),
        ("/planner", {"top": [{"scores": {"a": object()}}]}, r"not JSON-serialisable"),
        ("/planner", {"top": {1: 2}}, r"not a string"),
    ],
)
def test_bad_payloads_are_refused(
    tmp_path: Path, channel: str, change: dict[str, Any], match: str
) -> None:
    with FlightLog(tmp_path / "f.mcap") as log:
        with pytest.raises(ValueError, match=match):
            log.write(channel, 1.0, {**payloads()[channel], **change})
        assert log.write(channel, 1.0, payloads()[channel])  # the unchanged one is fine


def test_nan_and_infinity_are_written_as_null(tmp_path: Path) -> None:
    path = tmp_path / "f.mcap"
    planner = payloads()["/planner"]
    planner["top"][0]["scores"]["heading"] = np.float32("nan")
    with FlightLog(path) as log:
        telemetry = {**payloads()["/telemetry"], "vn_m_s": math.inf, "battery_pct": math.nan}
        assert log.write("/telemetry", 1.0, {**telemetry, "north_m": np.float64("nan")})
        assert log.write("/planner", 1.0, planner)
    tel, plan = (r.payload for r in list(read_log(path))[:2])
    assert (tel["north_m"], tel["vn_m_s"], tel["battery_pct"]) == (None, None, None)
    assert tel["east_m"] == -2.25
    assert plan["top"][0]["scores"] == {"heading": None, "cost": 0.25}


def test_missing_fields_are_named(tmp_path: Path) -> None:
    with FlightLog(tmp_path / "f.mcap") as log:
        payload = dict(payloads()["/telemetry"])
        del payload["battery_pct"]  # nullable, but still required: say None
        with pytest.raises(ValueError, match=r"missing fields \['battery_pct'\]"):
            log.write("/telemetry", 1.0, payload)
        keyframe = dict(payloads()["/keyframes"])
        del keyframe["mask_png_b64"]  # the one optional field
        assert log.write("/keyframes", 1.0, keyframe)


def test_unknown_and_reserved_channels_raise(tmp_path: Path) -> None:
    with FlightLog(tmp_path / "f.mcap") as log:
        with pytest.raises(ValueError, match="/telemetri"):
            log.write("/telemetri", 1.0, payloads()["/telemetry"])
        with pytest.raises(ValueError, match="/log/stats"):
            log.write(STATS_CHANNEL, 1.0, {"written": 0, "dropped": 0, "max_queue": 1})
    assert [r.channel for r in read_log(tmp_path / "f.mcap")] == [STATS_CHANNEL]


def test_time_stamps(tmp_path: Path) -> None:
    with FlightLog(tmp_path / "f.mcap") as log:
        with pytest.raises(ValueError, match="time_s"):
            log.write("/events", -0.1, payloads()["/events"])
        with pytest.raises(ValueError, match="time_s"):
            log.write("/events", float("inf"), payloads()["/events"])
        with pytest.raises(ValueError, match=r"payload time_s 2\.0 != time_s 1\.0"):
            log.write("/events", 1.0, {**payloads()["/events"], "time_s": 2.0})
        assert log.write("/events", 1.0, {**payloads()["/events"], "time_s": 1.0})
        assert log.write("/events", 1234.000000001, payloads()["/events"])
    with (tmp_path / "f.mcap").open("rb") as f:
        stamps = [m.log_time for _, _, m in make_reader(f).iter_messages()]
    assert stamps[:2] == [1_000_000_000, 1_234_000_000_001]


def test_write_outside_open_raises(tmp_path: Path) -> None:
    log = FlightLog(tmp_path / "f.mcap")
    with pytest.raises(RuntimeError, match="new"):
        log.write("/events", 1.0, payloads()["/events"])
    with log:
        pass
    with pytest.raises(RuntimeError, match="closed"):
        log.write("/events", 1.0, payloads()["/events"])
    log.close()  # idempotent
    with pytest.raises(RuntimeError, match="already closed"):
        log.open()


class StalledDisk:
    """Makes every MCAP add_message wait until released: a disk that has stopped."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.entered = threading.Event()
        self.release = threading.Event()
        original = Writer.add_message

        def add_message(writer: Writer, *args: Any, **kwargs: Any) -> None:
            self.entered.set()
            assert self.release.wait(30.0), "the test never released the disk"
            original(writer, *args, **kwargs)

        monkeypatch.setattr(Writer, "add_message", add_message)


def test_a_full_queue_drops_and_counts_without_blocking(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    disk = StalledDisk(monkeypatch)
    path = tmp_path / "f.mcap"
    event = payloads()["/events"]
    log = FlightLog(path, max_queue=8).open()
    try:
        assert log.write("/events", 0.0, event)
        assert disk.entered.wait(5.0)  # the writer holds message 0, stuck on the disk
        results: list[bool] = []

        def producer() -> None:
            results.extend(log.write("/events", 1.0 + k, event) for k in range(1000))

        thread = threading.Thread(target=producer)
        started = time.monotonic()
        thread.start()
        thread.join(10.0)
        assert not thread.is_alive(), "write() blocked on a full queue"
        assert time.monotonic() - started < 5.0
    finally:
        disk.release.set()
    log.close()
    assert results == [True] * 8 + [False] * 992  # the queue holds 8; the rest are refused
    assert log.dropped == 992
    records = list(read_log(path))
    assert [r.time_s for r in records[:-1]] == [0.0, *[1.0 + k for k in range(8)]]
    assert records[-1].channel == STATS_CHANNEL
    assert records[-1].payload == {"time_s": 8.0, "written": 9, "dropped": 992, "max_queue": 8}


async def test_the_event_loop_never_waits_for_the_disk(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    disk = StalledDisk(monkeypatch)
    path = tmp_path / "f.mcap"
    ticks = 0

    async def ticker() -> None:
        nonlocal ticks
        while True:
            await asyncio.sleep(0.01)
            ticks += 1

    tick_task = asyncio.create_task(ticker())
    try:
        async with FlightLog(path, max_queue=4) as log:
            assert log.write("/events", 0.0, payloads()["/events"])
            assert await asyncio.to_thread(disk.entered.wait, 5.0)
            for k in range(1, 10):
                log.write("/events", float(k), payloads()["/events"])
            before = ticks
            # Leaving the block closes the log in a worker thread: the loop keeps running
            # while close() waits for the stalled writer.
            loop = asyncio.get_running_loop()
            loop.call_later(0.3, disk.release.set)
        assert ticks - before >= 10, f"the loop ticked {ticks - before} times in 0.3 s"
    finally:
        disk.release.set()
        tick_task.cancel()
    assert log.dropped == 5  # one held by the writer, four queued, five refused
    assert len(list(read_log(path))) == 5 + 1


def test_a_failed_disk_drops_and_close_raises(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken(*args: Any, **kwargs: Any) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Writer, "add_message", broken)
    log = FlightLog(tmp_path / "f.mcap").open()
    assert log.write("/events", 1.0, payloads()["/events"])
    deadline = time.monotonic() + 5.0
    while log.error is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert isinstance(log.error, OSError)
    assert not log.write("/events", 2.0, payloads()["/events"])
    assert log.dropped == 1
    with pytest.raises(OSError, match="No space"):
        log.close()


def _wait_for_records(path: Path, count: int, timeout_s: float) -> list[LogRecord]:
    deadline = time.monotonic() + timeout_s
    while True:
        records = list(read_log(path))
        if len(records) >= count or time.monotonic() > deadline:
            return records
        time.sleep(0.05)


def test_a_crash_loses_at_most_the_flush_interval(tmp_path: Path) -> None:
    path = tmp_path / "f.mcap"
    event = payloads()["/events"]
    with FlightLog(path, flush_interval_s=0.1) as log:
        for k in range(50):
            log.write("/events", float(k), event)
        # The log is still open: the file has no summary, as after a crash.
        records = _wait_for_records(path, 50, 5.0)
        assert [r.time_s for r in records] == [float(k) for k in range(50)]
        crashed = path.read_bytes()
        for k in range(50, 60):
            log.write("/events", float(k), event)
        records = _wait_for_records(path, 60, 5.0)
        assert len(records) == 60
    # Cut inside the second chunk's record (its header alone is longer than 30 bytes):
    # the first chunk comes back whole, the broken one not at all.
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: len(crashed) + 30])
    assert [r.time_s for r in read_log(cut)] == [float(k) for k in range(50)]


def test_read_log_refuses_other_files(tmp_path: Path) -> None:
    other = tmp_path / "notes.mcap"
    other.write_text("not a flight log")
    with pytest.raises(ValueError, match="not an MCAP file"):
        list(read_log(other))


def test_an_empty_file_is_an_empty_log(tmp_path: Path) -> None:
    empty = tmp_path / "crashed-at-once.mcap"
    empty.write_bytes(b"\x89MCA")  # cut inside the magic: the companion died opening it
    assert list(read_log(empty)) == []


def test_a_failing_log_does_not_hide_the_flights_exception(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken(*args: Any, **kwargs: Any) -> None:
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(Writer, "add_message", broken)
    with pytest.raises(KeyError, match="the flight's own"), FlightLog(tmp_path / "f.mcap") as log:
        log.write("/events", 1.0, payloads()["/events"])
        raise KeyError("the flight's own")


def test_a_log_that_cannot_grow_is_reported_not_raised_over_the_flight(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    # RLIMIT_FSIZE makes a write past 64 KiB fail with EFBIG (CPython ignores
    # SIGXFSZ), as a full disk fails one with ENOSPC: mid-flight, after the header.
    event = payloads()["/events"]
    escaped: list[threading.ExceptHookArgs] = []
    monkeypatch.setattr(threading, "excepthook", escaped.append)
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (64 * 1024, hard))
    try:
        with FlightLog(tmp_path / "flight.mcap") as log:
            for k in range(5000):
                log.write("/events", 1.0 + 0.01 * k, event)
        direct = FlightLog(tmp_path / "direct.mcap").open()
        for k in range(5000):
            direct.write("/events", 1.0 + 0.01 * k, event)
        with pytest.raises(OSError, match="File too large"):
            direct.close()  # close() itself still raises the writer's error
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    assert "File too large" in caplog.text
    assert "lost" in caplog.text  # the context manager reported it, did not raise
    # Nothing escaped the writer thread (closing its stream fails too on a full disk).
    assert [str(e.exc_value) for e in escaped] == []


def test_a_log_that_cannot_be_written_is_a_one_line_config_error() -> None:
    # /dev/full: every write fails with ENOSPC (the fault matrix's log-dev-full row).
    from companion.errors import ConfigError

    with pytest.raises(ConfigError) as info:
        FlightLog("/dev/full").open()
    assert info.value.field == "log"
    assert "/dev/full" in info.value.reason and "No space left" in info.value.reason
