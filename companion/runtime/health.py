"""The process's health line: how many asyncio tasks and Python threads it holds, and
how many of those threads are the loop's default executor's (``asyncio.to_thread``:
a pool that grows on demand up to its cap, ``min(32, CPUs + 4)``, and is no leak).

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

DEFAULT_EXECUTOR_PREFIX = "asyncio_"
"""How the default executor's threads are named (``ThreadPoolExecutor(thread_name_prefix=
"asyncio")`` in :meth:`asyncio.BaseEventLoop.run_in_executor`)."""

_LINE = re.compile(r"health: asyncio_tasks=(\d+) python_threads=(\d+) pool_threads=(\d+)")


def health_line() -> str:
    """``health: asyncio_tasks=N python_threads=M pool_threads=K`` for the running loop
    and this process (K of the M threads are the default executor's)."""
    tasks = len(asyncio.all_tasks())
    threads = threading.enumerate()
    pool = sum(t.name.startswith(DEFAULT_EXECUTOR_PREFIX) for t in threads)
    return f"health: asyncio_tasks={tasks} python_threads={len(threads)} pool_threads={pool}"


def parse_health_line(text: str) -> tuple[int, int, int] | None:
    """(asyncio tasks, Python threads, default-executor threads) from a log line holding
    a health line; None: none."""
    match = _LINE.search(text)
    return None if match is None else (int(match[1]), int(match[2]), int(match[3]))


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


__all__ = [
    "DEFAULT_EXECUTOR_PREFIX",
    "HEALTH_LOG_PERIOD_S",
    "health_line",
    "health_log_task",
    "parse_health_line",
]
