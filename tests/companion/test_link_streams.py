"""The link asks for the telemetry it needs, and names a stream that never comes.

A real ArduCopter streams nothing but HEARTBEAT, STATUSTEXT, PARAM_VALUE and
TIMESYNC until a client asks; the ArduPilot-flavoured mock does the same, so
these tests fail if the companion stops asking.
"""

from __future__ import annotations

import asyncio
import re
import subprocess
import sys
from dataclasses import replace
from typing import Any

import pytest

from companion import LinkError
from companion.link import STREAMS, LinkConfig, VehicleLink
from sitl_mock import FaultPlan, LinkSpec, VehicleConfig, mock_vehicle

pytestmark = [pytest.mark.integration]

_NUMBER = r"-?\d+(\.\d+)?(e-?\d+)?"


def _fast_config(**overrides: Any) -> VehicleConfig:
    # Readiness shortened so that the test does not wait out a real EKF's 30-40 s.
    base = VehicleConfig(links=(LinkSpec("tcpin", "127.0.0.1", 0),), estimator_ready_s=1.0)
    return replace(base, **overrides)


@pytest.mark.slow
async def test_link_check_shows_position_attitude_and_battery_of_a_silent_ardupilot() -> None:
    async with mock_vehicle("ardupilot", tcp_links=0, config=_fast_config()) as mock:
        url = mock.endpoints[0].mavsdk_url
        done = await asyncio.to_thread(
            subprocess.run,
            [sys.executable, "-m", "companion", "link-check", "--url", url, "--timeout-s", "15"],
            capture_output=True,
            text=True,
            timeout=90,
        )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    # One line for the user and nothing of MAVSDK's own log on stdout.
    assert len(lines) == 1, done.stdout
    line = lines[0]
    assert "ardupilot" in line.lower(), line
    assert re.search(rf"ned=\({_NUMBER}, {_NUMBER}, {_NUMBER}\)", line), line
    assert re.search(rf"yaw_deg={_NUMBER}", line), line
    assert re.search(rf"battery_pct={_NUMBER}", line), line
    assert "health_ok=True" in line, line
    # MAVSDK's native log (e.g. "[12:00:00|Debug] ...") goes through Python
    # logging at WARNING: no debug or info line reaches the terminal.
    assert not re.search(r"\|\s*(Debug|Info)\s*\]", done.stdout + done.stderr), done.stderr
    assert not re.search(r"(DEBUG|INFO) mavsdk:", done.stdout + done.stderr), done.stderr


@pytest.mark.slow
async def test_mavsdk_log_lines_appear_with_vv() -> None:
    async with mock_vehicle("px4", tcp_links=0, config=_fast_config()) as mock:
        url = mock.endpoints[0].mavsdk_url
        done = await asyncio.to_thread(
            subprocess.run,
            [sys.executable, "-m", "companion", "-vv", "link-check", "--url", url],
            capture_output=True,
            text=True,
            timeout=90,
        )
    assert done.returncode == 0, done.stderr
    # Through Python logging, at the level asked for, on stderr, not stdout.
    assert re.search(r"DEBUG mavsdk: ", done.stderr), done.stderr[-2000:]
    assert "mavsdk:" not in done.stdout


_SILENCE = {
    "SYS_STATUS": (1,),
    "LOCAL_POSITION_NED": (32,),
    "GLOBAL_POSITION_INT": (33,),
    "ATTITUDE": (30,),
    "GPS_RAW_INT": (24,),
    "EXTENDED_SYS_STATE": (245,),
}


@pytest.mark.slow
@pytest.mark.parametrize("message", sorted(_SILENCE))
async def test_a_stream_that_never_arrives_is_named(message: str) -> None:
    silenced = _fast_config(faults=FaultPlan(silenced_messages=_SILENCE[message]))
    # ArduPilot streams nothing until asked; the link asks, and all but the silenced
    # one arrive.
    async with mock_vehicle("ardupilot", tcp_links=0, config=silenced) as mock:
        url = mock.endpoints[0].mavsdk_url
        with pytest.raises(LinkError) as info:
            async with VehicleLink(LinkConfig(url, stream_timeout_s=3.0)):
                pass
    reason = info.value.reason
    # Exactly the streams that depend on the silenced message alone are named
    # (battery also comes in BATTERY_STATUS, so silencing SYS_STATUS names health only).
    expected = [s.name for s in STREAMS if s.messages == (message,)]
    named = [s.name for s in STREAMS if f"{s.name} (" in reason]
    assert expected and named == expected, reason


def test_stream_timeout_is_validated() -> None:
    from companion import ConfigError

    with pytest.raises(ConfigError) as info:
        LinkConfig("udpin://0.0.0.0:14540", stream_timeout_s=0.0)
    assert info.value.field == "link.stream_timeout_s"


class _FakeTelemetry:
    def __init__(self) -> None:
        self.asked: list[str] = []

    def __getattr__(self, name: str) -> Any:
        if not name.startswith("set_rate_"):
            raise AttributeError(name)

        async def set_rate(rate_hz: float) -> None:
            self.asked.append(name)

        return set_rate


class _FlakySystem:
    """Connected, lost for two polls, then back."""

    def __init__(self) -> None:
        self.states = [True, False, False, True, True]

    async def is_connected(self) -> bool:
        return self.states.pop(0) if len(self.states) > 1 else self.states[0]


async def test_streams_are_asked_for_again_after_a_reconnect() -> None:
    link = VehicleLink(LinkConfig("udpin://127.0.0.1:14540"))
    telemetry = _FakeTelemetry()
    link.telemetry, link.system = telemetry, _FlakySystem()
    task = asyncio.create_task(link.keep_streams(poll_s=0.01))
    await asyncio.sleep(0.2)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    # Asked once, when the link came back, for every stream that has a rate to set.
    expected = [s.set_rate for s in STREAMS]
    assert telemetry.asked == expected
