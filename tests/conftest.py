"""Shared test helpers."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable
from typing import TypeVar

import pytest

T = TypeVar("T")


async def wait_for_value(
    probe: Callable[[], Awaitable[T]], ok: Callable[[T], bool], timeout_s: float, what: str
) -> T:
    """Poll ``probe`` until ``ok`` holds; fail the test with ``what`` on the deadline."""
    last: T | None = None
    try:
        async with asyncio.timeout(timeout_s):
            while True:
                last = await probe()
                if ok(last):
                    return last
                await asyncio.sleep(0.05)
    except TimeoutError as exc:
        message = f"timed out after {timeout_s} s waiting for {what}; last={last!r}"
        raise AssertionError(message) from exc


def wait_sync(ok: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Blocking version of :func:`wait_for_value` for thread-side checks."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if ok():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


# Flights that run the whole pipeline (segmentation in the loop, real-time setpoint
# deadlines of 100 ms) are marked `serial` (the lockstep and offline simulations, which
# hold no deadline, run on the workers: CI stays under 30 min on two cores):
# scripts/test.sh runs everything else on two pytest-xdist workers first, then
# these alone, one at a time, so that nothing else competes for this 2-core
# machine while a flight holds its deadlines (on two workers a broker-outage
# flight saw a 177 ms setpoint gap that it never shows alone: 54-62 ms). Flights that
# check exit codes and outcomes only (tests/companion/test_cli_exit*.py) run on the
# workers, as the site-map flights do. The soak stays here: it counts threads, and a
# loaded machine starts its lazily made ones later.
_SERIAL_MODULES = (
    "tests/simtools/test_demo.py",
    "tests/companion/runtime/test_flights.py",
    "tests/companion/runtime/test_link_fuzz_flight.py",
    "tests/companion/mqtt/test_service_flight.py",
    "tests/simtools/test_relays.py",
    "tests/simtools/test_arducopter_flights.py",
    "tests/simtools/test_fault_matrix.py",
    "tests/simtools/test_soak.py",
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    root = config.rootpath
    for item in items:
        if any(item.path == root / m for m in _SERIAL_MODULES):
            item.add_marker(pytest.mark.serial)
