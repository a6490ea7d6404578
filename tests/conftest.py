"""Shared test helpers."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable
from typing import TypeVar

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
