"""``mission upload|pause|status|watch`` (companion/mqtt/operator.py, watch.py) as
subprocesses against a real mosquitto and the companion's bridge (mission control
with a stand-in flight)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import sys
import time
from pathlib import Path

import pytest

from companion.mqtt.control import MissionControl
from companion.mqtt.service import telemetry_task
from companion.runtime.telemetry import VehicleTelemetry
from simtools.broker import Mosquitto
from tests.companion.mqtt.test_bridge import VEHICLE, StandInFlight, bridge_on, mission_yaml

pytestmark = [pytest.mark.integration]


async def mission_cli(*args: str, timeout_s: float = 30.0) -> tuple[int, str, str]:
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "companion.mqtt.operator_cli",  # the `mission` console command
        *args,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    async with asyncio.timeout(timeout_s):
        out, err = await proc.communicate()
    assert proc.returncode is not None
    return proc.returncode, out.decode(), err.decode()


def last_json(stdout: str) -> dict[str, object]:
    data: dict[str, object] = json.loads(stdout.strip().splitlines()[-1])
    return data


async def test_upload_exit_codes_against_a_real_broker_and_the_bridge(tmp_path: Path) -> None:
    good = tmp_path / "good.yaml"
    good.write_bytes(mission_yaml())
    other = tmp_path / "other.yaml"
    other.write_bytes(mission_yaml("south", "[-20, 5]"))
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\ngoal: [10, 10]\naltitude_m: -5\n")
    async with Mosquitto(tmp_path / "broker") as broker:
        conn = ("--broker", broker.url, "--vehicle", VEHICLE, "--timeout-s", "5")
        control = MissionControl()
        async with bridge_on(broker.port, control):
            rc, out, err = await mission_cli("upload", str(good), *conn)
            assert rc == 0, err
            ack = last_json(out)
            assert ack["accepted"] is True and ack["mission_id"] == "north-field"
            assert control.loaded is not None and control.loaded.digest == ack["digest"]
            # Invalid here: refused before anything is sent (exit 2), nothing changes.
            rc, out, err = await mission_cli("upload", str(bad), *conn)
            assert rc == 2 and "altitude_m" in err and out == ""
            assert control.loaded.digest == ack["digest"]
            # The same again, then started: both acked.
            rc, out, err = await mission_cli("upload", str(good), "--start", *conn)
            assert rc == 0, err
            dup, started = (json.loads(line) for line in out.strip().splitlines())
            assert dup["duplicate"] is True
            assert started["command"] == "start" and started["accepted"] is True
            start = await asyncio.wait_for(control.next_start(), 1.0)
            flight = StandInFlight(start.loaded.mission)
            control.flying_now(start, flight)
            # Refused by the vehicle (a mission flies, no --replace): exit 1.
            rc, out, err = await mission_cli("upload", str(other), *conn)
            assert rc == 1
            refused = last_json(out)
            assert refused["accepted"] is False
            assert [e["path"] for e in refused["errors"]] == ["replace"]  # type: ignore[attr-defined]
            # With --replace: accepted, and the flight was told.
            rc, out, err = await mission_cli("upload", str(other), "--replace", *conn)
            assert rc == 0, err
            assert last_json(out)["replaced"] is True and flight.commands == ["replace"]
            # Commands and the retained status.
            rc, out, _ = await mission_cli("pause", *conn)
            assert rc == 0 and last_json(out)["accepted"] is True and flight.paused
            rc, out, _ = await mission_cli("resume", "--mission-id", "nope", *conn)
            assert rc == 1 and "nope" in str(last_json(out)["reason"])
            rc, out, _ = await mission_cli("status", *conn)
            assert rc == 0 and last_json(out)["state"] in ("flying", "paused")
        # Nobody serves this vehicle: no answer, exit 3 after the timeout.
        t0 = time.monotonic()
        rc, out, err = await mission_cli(
            "upload", str(good), "--broker", broker.url, "--vehicle", "nobody", "--timeout-s", "2"
        )
        assert rc == 3 and "no answer" in err, (rc, out, err)
        assert 2.0 <= time.monotonic() - t0 < 15.0
    # No broker at all: exit 3 as well.
    rc, _, err = await mission_cli("upload", str(good), *conn)
    assert rc == 3, err


async def test_watch_prints_one_line_per_telemetry_message(tmp_path: Path) -> None:
    async with Mosquitto(tmp_path / "broker") as broker:
        control = MissionControl()
        async with bridge_on(broker.port, control) as bridge:
            task = asyncio.create_task(
                telemetry_task(bridge, VehicleTelemetry(None), control), name="telemetry"
            )
            try:
                rc, out, err = await mission_cli(
                    "watch", "--broker", broker.url, "--vehicle", VEHICLE, "--count", "3"
                )
            finally:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
    assert rc == 0, err
    lines = out.strip().splitlines()
    assert len(lines) == 3
    assert all(line.startswith("idle - ned=(-, -)") and "link=up" in line for line in lines)


async def test_upload_replace_reads_the_file_with_the_strict_reader(tmp_path: Path) -> None:
    """--replace sets the key in the strictly read document: a duplicate key or an
    alias is refused on the operator's machine (exit 2, nothing sent), and a name
    that loose YAML would read as a date goes out as the string it is."""
    duplicate = tmp_path / "duplicate.yaml"
    duplicate.write_bytes(mission_yaml() + b"altitude_m: 30\n")
    bomb = tmp_path / "bomb.yaml"
    bomb.write_bytes(b"a: &a [x, x, x]\nb: &b [*a, *a, *a]\nc: [*b, *b, *b]\n" + mission_yaml())
    dated = tmp_path / "dated.yaml"
    dated.write_bytes(mission_yaml(name="2024-01-01"))
    async with Mosquitto(tmp_path / "broker") as broker:
        conn = ("--broker", broker.url, "--vehicle", VEHICLE, "--timeout-s", "5")
        control = MissionControl()
        async with bridge_on(broker.port, control):
            rc, out, err = await mission_cli("upload", str(duplicate), "--replace", *conn)
            assert rc == 2 and "duplicate key" in err and out == "", (rc, out, err)
            rc, out, err = await mission_cli("upload", str(bomb), "--replace", *conn)
            assert rc == 2 and out == "", (rc, out, err)
            assert control.loaded is None
            rc, out, err = await mission_cli("upload", str(dated), "--replace", *conn)
            assert rc == 0, err
            assert last_json(out)["accepted"] is True
            assert control.loaded is not None
            assert control.loaded.mission.name == "2024-01-01"
            assert control.loaded.mission.replace is True
