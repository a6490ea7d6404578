"""The process's health line: how many asyncio tasks and Python threads it holds, how
many of those threads are the loop's default executor's (``asyncio.to_thread``: a
pool that grows on demand up to its cap, ``min(32, CPUs + 4)``, and is no leak), and
all its threads, native ones included (``/proc/self/status``, where there is one),
counted in the same instant as the pool, so that a reader can take one from the other.

Logged every :data:`HEALTH_LOG_PERIOD_S` at INFO (``companion -v``) by
:func:`health_log_task` in the root TaskGroup, so that a long run can be read for
leaks from its log alone (``companion soak service`` does; the resident memory and
open file descriptors are in ``/proc/<pid>/`` for anyone to read, the task count and
the pool's share of the threads are not).
"""

from __future__ import annotations

import asyncio
import logging
import re
import threading
from pathlib import Path
from typing import NamedTuple

log = logging.getLogger(__name__)

HEALTH_LOG_PERIOD_S = 10.0
"""Seconds between two health lines."""

DEFAULT_EXECUTOR_PREFIX = "asyncio_"
"""How the default executor's threads are named (``ThreadPoolExecutor(thread_name_prefix=
"asyncio")`` in :meth:`asyncio.BaseEventLoop.run_in_executor`)."""

_LINE = re.compile(
    r"health: asyncio_tasks=(\d+) python_threads=(\d+) pool_threads=(\d+)"
    r"(?: native_threads=(\d+))?"
)
_STATUS = Path("/proc/self/status")


class Health(NamedTuple):
    """One health line: the loop's asyncio tasks, the Python threads, how many of those
    are the default executor's, and all the process's threads (native ones included;
    None: not known, no ``/proc``)."""

    tasks: int
    python_threads: int
    pool_threads: int
    native_threads: int | None


def threads_in_status(status: str) -> int | None:
    """The ``Threads:`` count of a ``/proc/<pid>/status`` text (native threads
    included); None: the text has none."""
    match = re.search(r"^Threads:\s+(\d+)", status, re.MULTILINE)
    return None if match is None else int(match[1])


def _native_threads() -> int | None:
    # Read on the event loop, in the instant the pool is counted (a thread's hop would
    # let the pool grow in between); /proc is in memory and the line comes every 10 s.
    try:
        return threads_in_status(_STATUS.read_text())
    except OSError:
        return None


def health_line() -> str:
    """``health: asyncio_tasks=N python_threads=M pool_threads=K native_threads=T`` for
    the running loop and this process (K of the M Python threads are the default
    executor's; T counts native threads too, and is left out where it is not known)."""
    tasks = len(asyncio.all_tasks())
    threads = threading.enumerate()
    native = _native_threads()
    pool = sum(t.name.startswith(DEFAULT_EXECUTOR_PREFIX) for t in threads)
    line = f"health: asyncio_tasks={tasks} python_threads={len(threads)} pool_threads={pool}"
    return line if native is None else f"{line} native_threads={native}"


def parse_health_line(text: str) -> Health | None:
    """The :class:`Health` in a log line holding a health line; None: none."""
    match = _LINE.search(text)
    if match is None:
        return None
    native = None if match[4] is None else int(match[4])
    return Health(int(match[1]), int(match[2]), int(match[3]), native)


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
    "Health",
    "health_line",
    "health_log_task",
    "parse_health_line",
    "threads_in_status",
]
