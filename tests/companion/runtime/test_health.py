"""The health line: the process's asyncio tasks and threads, logged at INFO."""

from __future__ import annotations

import asyncio
import logging
import threading

import pytest

from companion.runtime.health import health_line, health_log_task, parse_health_line


async def test_the_line_counts_the_loops_tasks_the_threads_and_the_pools() -> None:
    first = parse_health_line(health_line())
    assert first is not None
    tasks0, threads0, pool0, native0 = first
    assert tasks0 == len(asyncio.all_tasks()) and threads0 == threading.active_count()
    # Linux: every Python thread is a native one, and the interpreter may hold more.
    assert native0 is not None and native0 >= threads0
    stop = asyncio.Event()
    waiting = [asyncio.create_task(stop.wait(), name=f"w{k}") for k in range(3)]
    await asyncio.sleep(0)
    assert parse_health_line(health_line()) == (tasks0 + 3, threads0, pool0, native0)
    stop.set()
    await asyncio.gather(*waiting)
    # Two jobs at once in the default executor: two more of its threads, which stay.
    both = threading.Barrier(2)
    await asyncio.gather(asyncio.to_thread(both.wait), asyncio.to_thread(both.wait))
    grown = max(2, pool0)
    more = grown - pool0
    assert parse_health_line(health_line()) == (tasks0, threads0 + more, grown, native0 + more)
    assert parse_health_line("2026-12-21 INFO companion.runtime.health: no line") is None
    # A line from where /proc is not: the native count is not known.
    older = "health: asyncio_tasks=4 python_threads=2 pool_threads=1"
    assert parse_health_line(older) == (4, 2, 1, None)


async def test_the_task_logs_every_period_at_info_and_nothing_below(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.WARNING, logger="companion.runtime.health")
    await asyncio.wait_for(health_log_task(0.01), 1.0)  # returns at once: nothing to log
    caplog.set_level(logging.INFO, logger="companion.runtime.health")
    task = asyncio.create_task(health_log_task(0.05), name="health-log")
    await asyncio.sleep(0.22)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    lines = [parse_health_line(r.getMessage()) for r in caplog.records]
    assert 4 <= len(lines) <= 6 and all(line is not None for line in lines), lines
    with pytest.raises(ValueError, match="period"):
        await health_log_task(0.0)
