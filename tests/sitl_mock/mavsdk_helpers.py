"""Driving the mock with the real MAVSDK 4.x asyncio client (``mavsdk.asyncio``)."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from typing import Any

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, System

from companion.link import STREAMS


@contextlib.asynccontextmanager
async def connected(url: str) -> AsyncIterator[System]:
    """MAVSDK as a ground station on ``url``, with the autopilot discovered."""
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(url)
        system = await sdk.first_autopilot(timeout_s=10.0)
        assert system is not None, f"no autopilot discovered on {url}"
        yield system


async def ask_for_telemetry(telemetry: Any) -> list[str]:
    """Ask for the streams the companion asks for (``companion.link.STREAMS``).

    A real ArduCopter streams none of them until asked; MAVSDK itself asks
    only for EXTENDED_SYS_STATE and HOME_POSITION. Returns the names of the
    streams whose rate the autopilot refused (PX4 has no EKF_STATUS_REPORT,
    which MAVSDK's set_rate_health also asks for).
    """
    refused = []
    for stream in STREAMS:
        try:
            async with asyncio.timeout(3.0):
                await getattr(telemetry, stream.set_rate)(stream.rate_hz)
        except Exception:  # MAVSDK's TelemetryError: the autopilot's answer
            refused.append(stream.name)
    return refused


def heading_error_deg(actual: float, expected: float) -> float:
    """Shortest angle between two headings, degrees."""
    return abs((actual - expected + 180.0) % 360.0 - 180.0)
