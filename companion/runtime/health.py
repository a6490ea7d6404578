"""The process's health line: how many asyncio tasks and Python threads it holds.

Logged every :data:`HEALTH_LOG_PERIOD_S` at INFO (``companion -v``) by
:func:`health_log_task` in the root TaskGroup, so that a long run can be read for
leaks from its log alone (``companion soak service`` does; the resident memory,
native threads and open file descriptors are in ``/proc/<pid>/`` for anyone to read,
the task count is not).
"""

from __future__ import annotations

import asyncio
import logging
import re
import threading

log = logging.getLogger(__name__)

HEALTH_LOG_PERIOD_S = 10.0
"""Seconds between two health lines."""

_LINE = re.compile(r"health: asyncio_tasks=(\d+) python_threads=(\d+)")


def health_line() -> str:
    """``health: asyncio_tasks=N python_threads=M`` for the running loop and process."""
    tasks, threads = len(asyncio.all_tasks()), threading.active_count()
    return f"health: asyncio_tasks={tasks} python_threads={threads}"


def parse_health_line(text: str) -> tuple[int, int] | None:
    """(asyncio tasks, Python threads) from a log line holding a health line; None: none."""
    match = _LINE.search(text)
    return None if match is None else (int(match[1]), int(match[2]))


async def health_log_task(period_s: float = HEALTH_LOG_PERIOD_S) -> None:
    """Log :func:`health_line` every ``period_s`` seconds until cancelled; returns at
    once when INFO is not logged (the default level: nothing to write)."""
    if period_s <= 0:
        raise ValueError(f"health log period must be > 0 s, got {period_s!r}")
    if not log.isEnabledFor(logging.INFO):
        return
    while True:
        log.info("%s", health_line())
        await asyncio.sleep(period_s)


__all__ = ["HEALTH_LOG_PERIOD_S", "health_line", "health_log_task", "parse_health_line"]
