"""``companion run`` as a service, one flight: the mission comes over MQTT.

The mock vehicle in its own process (PX4 flavour), the whole pipeline in this
process, a real mosquitto (simtools.broker) on its own port, and a test client
that does what an operator would: upload (acked on its response topic), start,
watch the telemetry, send every invalid mission and an upload without
``replace`` while the mission flies, and kill the broker mid-flight and bring
it back. The flight is the ~85 m crossing of test_flights.py at 4 m/s.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import time
from collections.abc import Callable, Coroutine
from pathlib import Path
from typing import Any

import pytest

from companion.runtime.config import MqttConfig
from companion.runtime.flightlog import read_log
from simtools.broker import Mosquitto
from simtools.demo import FlightHandles, ServiceResult, run_service
from tests.companion.mqtt.fake_systemd import fake_systemd
from tests.companion.mqtt.helpers import (
    Recorder,
    Seen,
    broker_max_packet_bytes,
    broker_refuses,
    command,
    recording,
)
from tests.companion.runtime.test_flights import FENCE, NO_FLY, fast_config
from tests.mission.invalid_cases import INVALID_CASES

pytestmark = [pytest.mark.integration, pytest.mark.slow]

VEHICLE = "uav-service"
OUTAGE_S = 6.0  # the broker is away this long, mid-transit


def crossing_yaml(mission_id: str, goal: str = "[60, 60]") -> bytes:
    return f"""
name: test-crossing
id: {mission_id}
altitude_m: 15
cruise_m_s: 4
planner: hierarchical
cost_profile: baxall
goal: {goal}
goal_tolerance_m: 3
geofence: {{polygon: {FENCE}, max_altitude_m: 40}}
no_fly: [{NO_FLY}]
end_action: hold
""".encode()


def telemetry_gaps(
    seen: list[Seen], windows: list[tuple[float, float]]
) -> tuple[float, float, int]:
    """(largest gap s, mean rate Hz, messages) of telemetry arrivals inside the windows."""
    largest, count, duration = 0.0, 0, 0.0
    for lo, hi in windows:
        times = [s.time_s for s in seen if lo <= s.time_s <= hi]
        assert len(times) > 2, (lo, hi)
        largest = max(largest, *(b - a for a, b in itertools.pairwise(times)))
        count += len(times) - 1
        duration += times[-1] - times[0]
    return largest, count / duration, count


Operator = Callable[[FlightHandles, Mosquitto, Recorder], Coroutine[Any, Any, None]]


async def fly_service(
    tmp_path: Path, operator: Operator, settle_s: float = 0.0
) -> tuple[ServiceResult, list[Seen]]:
    """``companion run`` as a service (PX4 mock, its own mosquitto, a recorder on
    ``companion/<id>/#``) while ``operator(handles, broker, recorder)`` drives it;
    the run's result and every message seen ``settle_s`` after it ended."""
    async with Mosquitto(tmp_path / "broker") as broker:
        mqtt = MqttConfig(broker_url=broker.url, vehicle_id=VEHICLE)
        async with recording(broker.host, broker.port, VEHICLE) as rec:
            result = await run_service(
                "px4",
                tmp_path / "flight",
                mqtt,
                lambda handles: operator(handles, broker, rec),
                config=fast_config(),
            )
            await asyncio.sleep(settle_s)
            return result, list(rec.seen)


async def test_a_mission_uploaded_over_mqtt_is_flown_through_a_broker_outage(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    got: dict[str, Any] = {}

    async def operator(handles: FlightHandles, broker: Mosquitto, rec: Recorder) -> None:
        await rec.wait_for("telemetry", timeout_s=90.0)  # the service is up
        upload, upload_copy = await rec.request("mission/upload", crossing_yaml("crossing-1"))
        got["upload"] = upload.payload
        got["upload_copy"] = upload_copy.payload
        start, _ = await rec.request("command", command("start", mission_id="crossing-1", id="go"))
        got["start"] = start.payload
        got["started_s"] = time.monotonic()
        await rec.wait_for(
            "telemetry", lambda s: s.payload["mission_state"] == "transit", timeout_s=120.0
        )
        got["transit_s"] = time.monotonic()
        # At once, so that the whole outage (and the reconnect) falls in transit.
        other, _ = await rec.request("mission/upload", crossing_yaml("crossing-2", "[50, 50]"))
        got["without_replace"] = other.payload
        got["kill_s"] = time.monotonic()
        got["before_kill"] = rec.on("telemetry")[-1].payload  # what the vehicle did then
        await asyncio.to_thread(broker.kill)
        await asyncio.sleep(OUTAGE_S)  # longer than mqtt.reconnect_max_s (2 s)
        await asyncio.to_thread(broker.start)
        got["restart_s"] = time.monotonic()
        resumed = await rec.wait_for(
            "telemetry", lambda s: s.time_s > got["restart_s"], timeout_s=10.0
        )
        got["resumed_s"] = resumed.time_s
        got["resumed"] = resumed.payload
        limit = broker_max_packet_bytes()
        got["invalid"] = []
        for name, payload, path in INVALID_CASES:
            if len(payload) > limit:  # refused by the broker itself: never reaches the vehicle
                refused = await broker_refuses(
                    broker.host, broker.port, rec.topic("mission/upload"), payload
                )
                got["invalid"].append((name, path, {"broker_refused": refused}))
                continue
            reply, _ = await rec.request("mission/upload", payload)
            got["invalid"].append((name, path, reply.payload))
        got["invalid_done_s"] = time.monotonic()
        got["state_after_invalid"] = rec.on("telemetry")[-1].payload["mission_state"]
        done = await rec.wait_for(
            "events",
            lambda s: (
                s.payload["kind"] == "transition"
                and s.payload["data"]["to_state"] in ("done", "aborted")
            ),
            timeout_s=180.0,
        )
        got["done"] = done.payload
        got["done_s"] = done.time_s
        await asyncio.sleep(2.0)  # idle again: still serving, still pinging
        got["shutdown_s"] = time.monotonic()

    with fake_systemd(tmp_path, monkeypatch, 1_000_000) as systemd:
        result, seen = await fly_service(tmp_path, operator, settle_s=0.5)

    # systemd: READY=1 once, before any mission; the mission's end sent no
    # STOPPING=1 (the service went back to idle, pinging); STOPPING=1 at shutdown.
    messages = systemd.messages()
    assert messages.count("READY=1") == 1 and messages.count("STOPPING=1") == 1, messages
    assert systemd.times("READY=1")[0] < got["started_s"]
    assert systemd.times("STOPPING=1")[0] >= got["shutdown_s"]
    idle_pings = [t for t in systemd.times("WATCHDOG=1") if got["done_s"] < t < got["shutdown_s"]]
    assert len(idle_pings) >= 3, systemd.got

    # Uploaded, acked on the response topic (and on mission/ack), started, flown.
    assert got["upload"]["accepted"] is True, got["upload"]
    assert got["upload_copy"] == got["upload"]
    digest = got["upload"]["digest"]
    assert got["start"] == {
        "command": "start",
        "accepted": True,
        "reason": "starting mission crossing-1",
        "id": "go",
    }
    assert got["done"]["data"]["to_state"] == "done", got["done"]
    assert result.run.mission_state == "done" and result.run.reached, result.run.events

    # Every invalid case refused with its path; the upload without replace refused.
    assert len(got["invalid"]) == len(INVALID_CASES)
    for name, path, ack in got["invalid"]:
        if "broker_refused" in ack:
            assert ack["broker_refused"], name
            continue
        assert ack["accepted"] is False, name
        assert path in [e["path"] for e in ack["errors"]], (name, ack)
    # ... while the mission was still flying (so "untouched" below means something).
    assert got["invalid_done_s"] < got["done_s"], (got["invalid_done_s"], got["done_s"])
    assert got["state_after_invalid"] in ("transit", "end_action"), got["state_after_invalid"]
    assert got["without_replace"]["accepted"] is False
    assert [e["path"] for e in got["without_replace"]["errors"]] == ["replace"]

    telemetry = [s for s in seen if s.topic == f"companion/{VEHICLE}/telemetry"]
    flying = [s for s in telemetry if got["started_s"] < s.time_s < got["done_s"]]
    assert flying
    # None of that touched the flying mission.
    assert {(s.payload["mission_id"], s.payload["mission_digest"]) for s in flying} == {
        ("crossing-1", digest)
    }
    in_transit = [s.payload for s in flying if s.payload["mission_state"] == "transit"]
    assert any(p["cost_under_vehicle"] is not None for p in in_transit)
    assert any(p["keyframe_rate_per_s"] > 0 for p in in_transit)
    assert all(p["north_m"] is not None and p["armed"] for p in in_transit)
    assert in_transit[-1]["progress"]["distance_to_goal_m"] < 5.0

    # Telemetry at >= 2 Hz whenever the broker was up; back within 5 s of the restart.
    windows = [
        (telemetry[0].time_s, got["kill_s"]),
        (got["resumed_s"], got["done_s"]),
    ]
    largest_gap_s, rate_hz, count = telemetry_gaps(telemetry, windows)
    resumed_after_s = got["resumed_s"] - got["restart_s"]
    # The setpoint stream at the vehicle never noticed the broker.
    outage = [
        s.time_s
        for s in result.setpoints_at_vehicle
        if got["kill_s"] - 1.0 < s.time_s < got["restart_s"] + 5.0
    ]
    setpoint_gap_ms = max(1000.0 * (b - a) for a, b in itertools.pairwise(outage))
    transit_sp = [s.time_s for s in result.setpoints_at_vehicle if s.time_s > got["transit_s"]]
    transit_gap_ms = max(1000.0 * (b - a) for a, b in itertools.pairwise(transit_sp))
    print(
        f"\ntelemetry: {count} gaps, mean {rate_hz:.2f} Hz, largest gap {largest_gap_s:.3f} s; "
        f"resumed {resumed_after_s:.2f} s after the broker restart; "
        f"setpoint gap at the vehicle during the outage {setpoint_gap_ms:.1f} ms "
        f"(whole transit {transit_gap_ms:.1f} ms)"
    )
    assert largest_gap_s <= 0.5
    assert rate_hz >= 2.0
    assert resumed_after_s <= 5.0
    assert len(outage) > 100 and setpoint_gap_ms < 100.0
    # The broker died while the mission was in transit (not before takeoff or after).
    assert got["before_kill"]["mission_state"] == "transit", got["before_kill"]
    assert got["resumed"]["mission_state"] == "transit", got["resumed"]  # and back in it
    # The companion's own setpoints (its flight log, vehicle seconds) through the
    # whole outage: MAVSDK re-sends the last setpoint by itself, so the vehicle's
    # side alone would not show a stalled companion loop.
    lo_s = got["before_kill"]["vehicle_time_s"] - 0.5
    hi_s = got["resumed"]["vehicle_time_s"] + 0.5
    records = list(read_log(result.flight_log))
    own = [r.time_s for r in records if r.channel == "/setpoints" and lo_s <= r.time_s <= hi_s]
    own_gaps_ms = [1000.0 * (b - a) for a, b in itertools.pairwise(own)]
    own_gap_ms = max(own_gaps_ms)
    print(
        f"companion's own setpoints over the {hi_s - lo_s:.1f} s outage window: "
        f"{len(own)}, largest gap {own_gap_ms:.1f} ms"
    )
    assert hi_s - lo_s > OUTAGE_S
    assert len(own) > 15 * OUTAGE_S
    # Alone on a quiet machine the largest gap is the 100 ms tick's, 54-66 ms, and the
    # whole-pipeline flights hold 150 ms (tests/companion/runtime/test_flights.py). A
    # loop that waited on the broker would stall at each of its reconnect attempts (4
    # in the outage: 0.5, 1, 2, 2 s back-off), so at most one gap may pass 150 ms: a
    # CI run once saw one of 360 ms (353 ms on this computer's clock; where in the
    # window is not known). None may pass 500 ms: PX4 wants setpoints at more than
    # 2 Hz to stay in offboard (../shared/notes/mavlink-facts.md).
    # Log times are vehicle time through the clock-offset estimate; the largest gap on
    # this computer's own clock (RunResult) goes beside them, to tell the two apart.
    slow = [round(g) for g in own_gaps_ms if g > 150.0]
    assert len(slow) <= 1 and own_gap_ms < 500.0, (slow, result.run.setpoint_gap_ms_max)
    # Status: flying while it flew, retained.
    statuses = [s for s in seen if s.topic == f"companion/{VEHICLE}/status"]
    assert any(s.payload["state"] == "flying" for s in statuses)
    # The events carried the transitions, in order.
    to_states = [
        s.payload["data"]["to_state"]
        for s in seen
        if s.topic == f"companion/{VEHICLE}/events" and s.payload["kind"] == "transition"
    ]
    assert to_states[:6] == ["arm", "takeoff", "offboard", "transit", "end_action", "done"]


async def test_pause_resume_and_a_replacement_in_the_air_through_the_operator_cli(
    tmp_path: Path,
) -> None:
    from tests.companion.mqtt.test_operator_cli import last_json, mission_cli

    first, second = tmp_path / "a.yaml", tmp_path / "b.yaml"
    first.write_bytes(crossing_yaml("cross-a"))
    second.write_bytes(crossing_yaml("cross-b", "[55, 10]"))
    got: dict[str, Any] = {}

    async def operator(handles: FlightHandles, broker: Mosquitto, rec: Recorder) -> None:
        conn = ("--broker", broker.url, "--vehicle", VEHICLE, "--timeout-s", "10")
        await rec.wait_for("telemetry", timeout_s=90.0)
        got["upload"] = await mission_cli("upload", str(first), "--start", *conn)
        await rec.wait_for(
            "telemetry", lambda s: s.payload["mission_state"] == "transit", timeout_s=120.0
        )
        await asyncio.sleep(3.0)
        got["pause"] = await mission_cli("pause", "--mission-id", "cross-a", *conn)
        paused = await rec.wait_for("telemetry", lambda s: s.payload["mission_state"] == "paused")
        got["paused_s"] = paused.time_s
        await asyncio.sleep(2.0)
        got["pause_modes"] = {row["mode"] for row in handles.truth_rows()[-15:]}
        got["resume_s"] = time.monotonic()
        got["resume"] = await mission_cli("resume", *conn)
        await asyncio.sleep(1.5)
        got["replace"] = await mission_cli("upload", str(second), "--replace", *conn)
        got["done"] = await rec.wait_for(
            "events",
            lambda s: (
                s.payload["kind"] == "transition"
                and s.payload["mission_id"] == "cross-b"
                and s.payload["data"]["to_state"] in ("done", "aborted")
            ),
            timeout_s=180.0,
        )

    result, seen = await fly_service(tmp_path, operator)

    rc, out, err = got["upload"]
    assert rc == 0, (out, err)
    assert [json.loads(line)["accepted"] for line in out.splitlines()] == [True, True]
    assert got["pause"][0] == 0 and got["resume"][0] == 0
    # Paused: zero horizontal velocity at the vehicle, still in OFFBOARD.
    while_paused = [
        s for s in result.setpoints_at_vehicle if got["paused_s"] + 0.2 < s.time_s < got["resume_s"]
    ]
    assert len(while_paused) > 20
    assert all(s.horizontal_m_s < 1e-3 for s in while_paused)
    assert got["pause_modes"] == {"OFFBOARD"}
    rc, out, err = got["replace"]
    assert rc == 0, (out, err)
    assert last_json(out)["replaced"] is True
    # A ended with a hold; B took over in the air (no arming, no takeoff) and got there.
    transitions = [
        (s.payload["mission_id"], s.payload["data"]["to_state"])
        for s in seen
        if s.topic == f"companion/{VEHICLE}/events" and s.payload["kind"] == "transition"
    ]
    a_end = transitions.index(("cross-a", "aborted"))
    assert [t for _, t in transitions[a_end + 1 :]] == [
        "offboard",
        "transit",
        "end_action",
        "done",
    ], transitions
    assert result.run.mission_state == "done" and result.run.reached, result.run.events
    import csv

    with result.truth_log.open(newline="") as f:
        end = list(csv.DictReader(f))[-1]
    assert math.hypot(float(end["true_north_m"]) - 55.0, float(end["true_east_m"]) - 10.0) < 5.0


async def test_mission_watch_until_end_follows_a_flown_mission_and_then_an_aborted_one(
    tmp_path: Path,
) -> None:
    """Two missions in one service run, each followed by its own ``mission watch
    --until-end``: A is flown to done (exit 0), B takes over in the air and is
    aborted in transit (exit 4). Before them an upload whose failsafe setting the
    vehicle's settings refuse is refused at once (not at its start)."""
    from tests.companion.mqtt.test_operator_cli import last_json, mission_cli
    from tests.companion.mqtt.test_watch import watching

    first, second, refused = tmp_path / "a.yaml", tmp_path / "b.yaml", tmp_path / "c.yaml"
    first.write_bytes(crossing_yaml("watch-a"))
    second.write_bytes(crossing_yaml("watch-b", "[55, 10]"))
    # fast_config's camera_zero_after_s is the default 1 s: 0.5 s cannot be longer.
    refused.write_bytes(crossing_yaml("watch-c") + b"failsafe: {camera_end_after_s: 0.5}\n")
    got: dict[str, Any] = {}

    async def follow(broker: Mosquitto, mission: Path, then: Any = None) -> tuple[int, list[str]]:
        conn = ("--broker", broker.url, "--vehicle", VEHICLE, "--timeout-s", "10")
        async with watching(broker, "--until-end", vehicle_id=VEHICLE) as watcher:
            await watcher.wait_for(lambda line: True, timeout_s=30.0)  # subscribed
            rc, out, err = await mission_cli("upload", str(mission), "--start", *conn)
            assert rc == 0, (out, err)
            if then is not None:
                await then(conn)
            async with asyncio.timeout(240.0):
                code = await watcher.proc.wait()
            await asyncio.sleep(0.1)
            return code, list(watcher.lines)

    async def operator(handles: FlightHandles, broker: Mosquitto, rec: Recorder) -> None:
        conn = ("--broker", broker.url, "--vehicle", VEHICLE, "--timeout-s", "10")
        await rec.wait_for("telemetry", timeout_s=90.0)
        got["refused"] = await mission_cli("upload", str(refused), *conn)
        got["a"] = await follow(broker, first)

        async def abort_in_transit(conn: tuple[str, ...]) -> None:
            await rec.wait_for(
                "telemetry",
                lambda s: (
                    s.payload["mission_id"] == "watch-b" and s.payload["mission_state"] == "transit"
                ),
                timeout_s=120.0,
            )
            await asyncio.sleep(2.0)
            got["abort"] = await mission_cli("abort", "--mission-id", "watch-b", *conn)

        got["b"] = await follow(broker, second, abort_in_transit)

    await fly_service(tmp_path, operator)

    rc, out, _ = got["refused"]
    assert rc == 1
    errors = last_json(out)["errors"]
    assert isinstance(errors, list)
    assert [e["path"] for e in errors] == ["failsafe.camera_end_after_s"]

    def transitions(lines: list[str], mission_id: str) -> list[str]:
        prefix = f"event info transition {mission_id}: "
        return [line.removeprefix(prefix) for line in lines if line.startswith(prefix)]

    code, lines = got["a"]
    assert code == 0, lines
    to_states = [t.split(": ")[0].split(" -> ")[1] for t in transitions(lines, "watch-a")]
    assert to_states == ["arm", "takeoff", "offboard", "transit", "end_action", "done"], lines
    assert all(": " in t for t in transitions(lines, "watch-a"))  # each with its reason
    first_event = next(i for i, line in enumerate(lines) if line.startswith("event "))
    last_event = max(i for i, line in enumerate(lines) if line.startswith("event "))
    between = lines[first_event:last_event]
    assert any(line.startswith("transit watch-a ned=(") for line in between)
    assert lines[-1] == "mission watch-a ended: exit 0"

    assert got["abort"][0] == 0, got["abort"]
    code, lines = got["b"]
    assert code == 4, lines
    b_states = [t.split(": ")[0] for t in transitions(lines, "watch-b")]
    assert b_states[0] == "preflight -> offboard"  # taken over in the air: no arm
    assert b_states[-1].endswith("-> aborted"), lines
    assert "abort" in transitions(lines, "watch-b")[-1]
    assert lines[-1] == "mission watch-b ended: exit 4"
