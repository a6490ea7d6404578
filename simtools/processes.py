"""Stopping the child processes the tools start (the mock, the SITL, the companion)."""

from __future__ import annotations

import asyncio
import signal


async def stop_process(
    proc: asyncio.subprocess.Process, sig: int = signal.SIGINT, timeout_s: float = 10.0
) -> int:
    """Send ``sig`` to a process still running, wait up to ``timeout_s`` for it to end,
    then kill it; return its exit code (negative: the signal that ended it)."""
    if proc.returncode is None:
        proc.send_signal(sig)
        try:
            async with asyncio.timeout(timeout_s):
                await proc.wait()
        except TimeoutError:
            proc.kill()
            await proc.wait()
    assert proc.returncode is not None
    return proc.returncode
