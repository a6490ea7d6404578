"""systemd notifications of ``companion run`` as a service, idle and with its broker
down: READY=1 without waiting for the broker, WATCHDOG=1 throughout, STOPPING=1
only at the shutdown. (A mission that ends without STOPPING=1:
test_service_flight.py.) The helper processes never get ``$NOTIFY_SOCKET``."""

from __future__ import annotations

import asyncio
import itertools
import socket
import time
from pathlib import Path

import pytest

from companion.runtime.config import MqttConfig
from simtools.broker import child_environment
from simtools.demo import FlightHandles, run_service
from tests.companion.mqtt.fake_systemd import fake_systemd
from tests.companion.runtime.test_flights import fast_config

WATCHDOG_USEC = 600_000  # a ping every 0.3 s


def closed_port() -> int:
    """A TCP port nothing listens on (bound, read, released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_helper_processes_get_no_notify_variables(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("NOTIFY_SOCKET", "/run/systemd/notify")
    monkeypatch.setenv("WATCHDOG_USEC", "10000000")
    monkeypatch.setenv("WATCHDOG_PID", "1")
    env = child_environment()
    assert not {"NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"} & env.keys()
    assert env["PATH"]


@pytest.mark.integration
@pytest.mark.slow
async def test_an_idle_service_with_its_broker_down_is_ready_and_pings(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    marks: dict[str, float] = {}
    mqtt = MqttConfig(broker_url=f"mqtt://127.0.0.1:{closed_port()}", vehicle_id="uav-notify")
    with fake_systemd(tmp_path, monkeypatch, WATCHDOG_USEC) as systemd:

        async def operator(_handles: FlightHandles) -> None:
            deadline = time.monotonic() + 90.0
            while "READY=1" not in systemd.messages():
                assert time.monotonic() < deadline, systemd.got
                await asyncio.sleep(0.05)
            await asyncio.sleep(2.0)  # idle, the broker still away
            marks["shutdown_s"] = time.monotonic()

        result = await run_service("px4", tmp_path / "flight", mqtt, operator, fast_config())
    assert result.run.mission_state == "idle"
    messages = systemd.messages()
    assert messages.count("READY=1") == 1, messages
    assert messages.count("STOPPING=1") == 1, messages
    (ready_s,) = systemd.times("READY=1")
    (stopping_s,) = systemd.times("STOPPING=1")
    assert stopping_s >= marks["shutdown_s"]  # not before the shutdown
    pings = [t for t in systemd.times("WATCHDOG=1") if ready_s <= t <= stopping_s]
    assert len(pings) >= 5, systemd.got
    gap_s = max(b - a for a, b in itertools.pairwise(pings))
    print(f"\nidle service, broker down: {len(pings)} pings, largest gap {gap_s:.3f} s")
    assert gap_s < WATCHDOG_USEC / 1e6  # never a gap the watchdog would kill for
