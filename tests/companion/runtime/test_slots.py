"""LatestSlot: newest wins, versions, the overwritten count, waking across threads."""

from __future__ import annotations

import asyncio
import threading
import time

import pytest

from companion.runtime.slots import LatestSlot, Versioned


def test_empty_slot_has_nothing() -> None:
    slot: LatestSlot[int] = LatestSlot("empty")
    assert slot.latest() is None
    assert slot.peek() is None
    assert slot.overwritten == 0


def test_newest_wins_and_versions_increase_from_one() -> None:
    slot: LatestSlot[str] = LatestSlot("s")
    versions = [slot.publish(v) for v in ("a", "b", "c")]
    assert versions == [1, 2, 3]
    assert slot.latest() == Versioned(3, "c")
    assert slot.publish("d") == 4
    assert slot.latest() == Versioned(4, "d")


def test_overwritten_counts_only_values_nobody_read() -> None:
    slot: LatestSlot[int] = LatestSlot("s")
    slot.publish(1)
    assert slot.overwritten == 0  # nothing was there before
    slot.publish(2)  # 1 was never read
    slot.publish(3)  # 2 was never read
    assert slot.overwritten == 2
    assert slot.latest() == Versioned(3, 3)
    slot.publish(4)  # 3 was read: not counted
    assert slot.overwritten == 2
    slot.publish(5)  # 4 was not
    assert slot.overwritten == 3


def test_reading_twice_does_not_change_the_count() -> None:
    slot: LatestSlot[int] = LatestSlot("s")
    slot.publish(1)
    slot.latest()
    slot.latest()
    slot.publish(2)
    assert slot.overwritten == 0


def test_peek_does_not_mark_read() -> None:
    slot: LatestSlot[int] = LatestSlot("s")
    slot.publish(10)
    assert slot.peek() == Versioned(1, 10)
    assert slot.peek() == Versioned(1, 10)
    slot.publish(11)  # 10 was only peeked at: it counts as never read
    assert slot.overwritten == 1
    assert slot.peek() == Versioned(2, 11)


async def test_wait_newer_returns_at_once_when_a_newer_value_is_there() -> None:
    slot: LatestSlot[int] = LatestSlot("s")
    slot.publish(7)
    slot.publish(8)
    got = await asyncio.wait_for(slot.wait_newer(0), 1.0)
    assert got == Versioned(2, 8)
    # it marked the value read
    slot.publish(9)
    assert slot.overwritten == 1  # only 7


async def test_wait_newer_blocks_while_the_version_is_not_newer() -> None:
    slot: LatestSlot[int] = LatestSlot("s")
    slot.publish(1)
    with pytest.raises(TimeoutError):
        await asyncio.wait_for(slot.wait_newer(1), 0.05)
    # the timed-out waiter was removed: publishing still works and wakes nobody stale
    assert slot.publish(2) == 2
    assert slot._waiters == []


async def test_wait_newer_wakes_when_a_worker_thread_publishes() -> None:
    slot: LatestSlot[str] = LatestSlot("s")
    started = threading.Event()

    def worker() -> None:
        started.set()
        time.sleep(0.05)  # let the loop park in wait_newer first
        slot.publish("from worker")

    waiter = asyncio.ensure_future(slot.wait_newer(0))
    await asyncio.sleep(0)  # the waiter registers before the thread starts
    thread = threading.Thread(target=worker, name="publisher")
    thread.start()
    try:
        got = await asyncio.wait_for(waiter, 2.0)
    finally:
        thread.join(2.0)
    assert started.is_set()
    assert got == Versioned(1, "from worker")
    assert threading.current_thread() is threading.main_thread()


async def test_many_publishes_from_a_thread_while_the_loop_waits() -> None:
    slot: LatestSlot[int] = LatestSlot("s")
    n = 2000
    done = threading.Event()

    def worker() -> None:
        for i in range(1, n + 1):
            slot.publish(i)
            if i % 50 == 0:
                time.sleep(0.001)  # give the loop a chance to read some of them
        done.set()

    thread = threading.Thread(target=worker, name="publisher")
    seen: list[Versioned[int]] = []
    version = 0
    thread.start()
    try:
        async with asyncio.timeout(10.0):
            while version < n:
                item = await slot.wait_newer(version)
                assert item.version > version  # never an old or the same value
                seen.append(item)
                version = item.version
    finally:
        thread.join(5.0)
    assert done.is_set()
    # Every value read is the one published as that version (value i is version i).
    assert all(item.value == item.version for item in seen)
    assert [s.version for s in seen] == sorted({s.version for s in seen})
    assert seen[-1] == Versioned(n, n)
    # Each publish either was read or was overwritten unread, never both, never lost.
    assert slot.overwritten + len(seen) == n
    assert slot._waiters == []


async def test_two_waiters_both_wake() -> None:
    slot: LatestSlot[int] = LatestSlot("s")
    a = asyncio.ensure_future(slot.wait_newer(0))
    b = asyncio.ensure_future(slot.wait_newer(0))
    await asyncio.sleep(0)
    threading.Thread(target=slot.publish, args=(5,)).start()
    got = await asyncio.wait_for(asyncio.gather(a, b), 2.0)
    assert got == [Versioned(1, 5), Versioned(1, 5)]
