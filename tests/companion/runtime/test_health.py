"""The health line: the process's asyncio tasks and threads, logged at INFO."""

from __future__ import annotations

import asyncio
import logging
import threading

import pytest

from companion.runtime.health import health_line, health_log_task, parse_health_line


async def test_the_line_counts_the_loops_tasks_the_threads_and_the_pools() -> None:
    tasks0, threads0, pool0 = parse_health_line(health_line()) or (-1, -1, -1)
    assert tasks0 == len(asyncio.all_tasks()) and threads0 == threading.active_count()
    stop = asyncio.Event()
    waiting = [asyncio.create_task(stop.wait(), name=f"w{k}") for k in range(3)]
    await asyncio.sleep(0)
    assert parse_health_line(health_line()) == (tasks0 + 3, threads0, pool0)
    stop.set()
    await asyncio.gather(*waiting)
    # Two jobs at once in the default executor: two more of its threads, which stay.
    both = threading.Barrier(2)
    await asyncio.gather(asyncio.to_thread(both.wait), asyncio.to_thread(both.wait))
    grown = max(2, pool0)
    assert parse_health_line(health_line()) == (tasks0, threads0 + grown - pool0, grown)
    assert parse_health_line("2026-12-21 INFO companion.runtime.health: no line") is None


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
