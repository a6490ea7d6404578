"""Latest-wins slots: one value and a version, newest wins, readers never block writers.

Frames, pose estimates, map snapshots and planner commands cross threads through
these. A slot counts the values that were overwritten before anyone read them,
so a consumer that falls behind shows up as a number, not as a growing queue.
"""

from __future__ import annotations

import asyncio
import threading
from dataclasses import dataclass
from typing import Generic, TypeVar

T = TypeVar("T")


@dataclass(frozen=True)
class Versioned(Generic[T]):
    """A value and the slot version it was published as (1 for the first)."""

    version: int
    value: T


class LatestSlot(Generic[T]):
    """Holds the newest value; safe to publish from any thread.

    ``await slot.wait_newer(version)`` (event-loop side) returns once a value newer
    than ``version`` is there. Publishing from a worker thread wakes waiters
    through ``loop.call_soon_threadsafe``.
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self._lock = threading.Lock()
        self._current: Versioned[T] | None = None
        self._read_version = 0
        self.overwritten = 0
        self._waiters: list[tuple[asyncio.AbstractEventLoop, asyncio.Event]] = []

    def publish(self, value: T) -> int:
        """Store ``value`` as the newest; returns its version."""
        with self._lock:
            version = 1 if self._current is None else self._current.version + 1
            if self._current is not None and self._current.version > self._read_version:
                self.overwritten += 1  # nobody took the previous one
            self._current = Versioned(version, value)
            waiters = list(self._waiters)
        for loop, event in waiters:
            if loop.is_closed():
                continue
            loop.call_soon_threadsafe(event.set)
        return version

    def latest(self) -> Versioned[T] | None:
        """The newest value (None before the first), marked as read."""
        with self._lock:
            current = self._current
            if current is not None:
                self._read_version = max(self._read_version, current.version)
            return current

    def peek(self) -> Versioned[T] | None:
        """The newest value without marking it read (for watchdogs and telemetry)."""
        with self._lock:
            return self._current

    async def wait_newer(self, version: int) -> Versioned[T]:
        """The newest value once its version exceeds ``version``."""
        loop = asyncio.get_running_loop()
        event = asyncio.Event()
        entry = (loop, event)
        with self._lock:
            self._waiters.append(entry)
        try:
            while True:
                current = self.latest()
                if current is not None and current.version > version:
                    return current
                await event.wait()
                event.clear()
        finally:
            with self._lock:
                self._waiters.remove(entry)
