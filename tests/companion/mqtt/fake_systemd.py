"""A fake service manager for in-process service tests: a datagram socket bound in
a temporary folder, its path in this process's ``$NOTIFY_SOCKET`` (the companion
runs in the test process), and a thread that stamps every message it receives."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.companion.runtime.test_notify import bind, drain


class FakeSystemd:
    """Messages received so far, each ``(local monotonic seconds, text)``."""

    def __init__(self) -> None:
        self.got: list[tuple[float, str]] = []

    def messages(self) -> list[str]:
        return [m for _, m in self.got]

    def times(self, message: str) -> list[float]:
        """When ``message`` arrived (local monotonic seconds)."""
        return [t for t, m in self.got if m == message]


@contextlib.contextmanager
def fake_systemd(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, watchdog_usec: int
) -> Iterator[FakeSystemd]:
    """``$NOTIFY_SOCKET`` / ``$WATCHDOG_USEC`` set for this process while inside."""
    sock, address = bind(tmp_path, "path")
    sock.settimeout(0.05)
    fake = FakeSystemd()
    stop = threading.Event()

    def listen() -> None:
        while not stop.is_set():
            with contextlib.suppress(TimeoutError):
                data = sock.recv(4096)  # stamped after it arrived, not before the wait
                fake.got.append((time.monotonic(), data.decode()))

    monkeypatch.setenv("NOTIFY_SOCKET", address)
    monkeypatch.setenv("WATCHDOG_USEC", str(watchdog_usec))
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    listener = threading.Thread(target=listen, name="fake-systemd")
    listener.start()
    try:
        yield fake
    finally:
        stop.set()
        listener.join()
        fake.got += [(time.monotonic(), m) for m in drain(sock)]
        sock.close()
        monkeypatch.delenv("NOTIFY_SOCKET")
        monkeypatch.delenv("WATCHDOG_USEC")
