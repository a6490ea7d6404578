"""The systemd notify protocol: messages, the watchdog interval, and a real process
whose event loop pings the watchdog until it is blocked.

The service manager's side is played by a Unix datagram socket the test binds,
passed to the child as ``$NOTIFY_SOCKET`` (a path, and the abstract-namespace
``@name`` form); ``$WATCHDOG_USEC`` sets the watchdog the child must honour.
"""

from __future__ import annotations

import asyncio
import itertools
import os
import socket
import subprocess
import sys
import tempfile
import textwrap
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from companion.runtime.notify import Notifier, watchdog_task

WATCHDOG_USEC = 400_000  # pings every 0.2 s (half of it)
BLOCK_S = 1.5  # how long the child blocks its loop: more than 3 watchdog timeouts


def bind(tmp_path: Path, form: str) -> tuple[socket.socket, str]:
    """A datagram socket standing in for systemd, and its $NOTIFY_SOCKET spelling."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    if form == "abstract":
        name = f"companion-test-{uuid.uuid4().hex}"
        sock.bind(b"\0" + name.encode())
        return sock, "@" + name
    path = tmp_path / "notify"
    if len(str(path)) > 100:  # sun_path holds 108 bytes; a deep tmp_path may not fit
        path = Path(tempfile.mkdtemp(prefix="sdn-")) / "notify"
    sock.bind(str(path))
    return sock, str(path)


@pytest.fixture(params=["path", "abstract"])
def listener(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    sock, address = bind(tmp_path, request.param)
    sock.settimeout(0.05)
    try:
        yield sock, address
    finally:
        sock.close()


def drain(sock: socket.socket) -> list[str]:
    out: list[str] = []
    while True:
        try:
            out.append(sock.recv(4096).decode())
        except TimeoutError:
            return out


# ------------------------------------------------------------------ in process


def test_no_notify_socket_is_a_no_op() -> None:
    n = Notifier.from_environment({})
    assert not n.enabled
    assert n.watchdog_interval_s() is None
    assert not n.ready() and not n.watchdog() and not n.stopping() and not n.status("x")


def test_watchdog_interval_is_half_of_watchdog_usec() -> None:
    env = {"NOTIFY_SOCKET": "/run/x", "WATCHDOG_USEC": "10000000"}
    assert Notifier.from_environment(env).watchdog_interval_s() == pytest.approx(5.0)
    env_ours = {**env, "WATCHDOG_PID": str(os.getpid())}
    assert Notifier.from_environment(env_ours).watchdog_interval_s() == pytest.approx(5.0)


@pytest.mark.parametrize(
    "extra",
    [
        {"WATCHDOG_PID": "1"},  # another process's watchdog (a child inherited it)
        {"WATCHDOG_USEC": "0"},
        {"WATCHDOG_USEC": "ten"},
        {"WATCHDOG_USEC": ""},
    ],
)
def test_watchdog_off(extra: dict[str, str]) -> None:
    env = {"NOTIFY_SOCKET": "/run/x", "WATCHDOG_USEC": "10000000", **extra}
    assert Notifier.from_environment(env).watchdog_interval_s() is None


def test_unsupported_address_is_not_used() -> None:
    assert not Notifier.from_environment({"NOTIFY_SOCKET": "vsock:2:1234"}).enabled


def test_messages_reach_the_socket(listener: tuple[socket.socket, str]) -> None:
    sock, address = listener
    n = Notifier.from_environment({"NOTIFY_SOCKET": address})
    assert n.ready() and n.status("mission transit:\nstarted") and n.stopping()
    assert drain(sock) == ["READY=1", "STATUS=mission transit: started", "STOPPING=1"]
    n.close()


def test_a_vanished_manager_never_raises(tmp_path: Path) -> None:
    n = Notifier.from_environment({"NOTIFY_SOCKET": str(tmp_path / "gone")})
    assert n.enabled and not n.watchdog() and not n.ready()


async def test_watchdog_task_returns_when_the_watchdog_is_off() -> None:
    # Without WATCHDOG_USEC it must return at once, not ping for ever.
    notifier = Notifier.from_environment({"NOTIFY_SOCKET": "/run/x"})
    assert await asyncio.wait_for(watchdog_task(notifier), timeout=1.0) is None


# ------------------------------------------------------------------ a real process

CHILD = textwrap.dedent(
    f"""
    import asyncio, time
    from companion.runtime.notify import Notifier, watchdog_task

    async def main() -> None:
        notifier = Notifier.from_environment()
        pings = asyncio.create_task(watchdog_task(notifier), name="systemd-watchdog")
        notifier.ready()
        await asyncio.sleep(1.2)  # the loop runs: about 6 pings at 0.2 s
        notifier.status("blocking")
        time.sleep({BLOCK_S})  # a synchronous call blocks the loop: no ping may go out
        notifier.status("unblocked")
        await asyncio.sleep(0.5)  # the loop runs again: pings resume
        pings.cancel()
        notifier.stopping()

    asyncio.run(main())
    """
)


def run_child(address: str, sock: socket.socket, **env: str) -> list[tuple[float, str]]:
    """Run CHILD with the fake manager's address; every datagram with its arrival time."""
    environ = {**os.environ, "NOTIFY_SOCKET": address, **env}
    if "WATCHDOG_PID" not in env:  # the test itself may run under a service manager
        environ.pop("WATCHDOG_PID", None)
    child = subprocess.Popen([sys.executable, "-c", CHILD], env=environ)
    got: list[tuple[float, str]] = []
    deadline = time.monotonic() + 30.0
    try:
        while time.monotonic() < deadline:
            try:
                got.append((time.monotonic(), sock.recv(4096).decode()))
            except TimeoutError:
                if child.poll() is not None:
                    break
        assert child.wait(timeout=10.0) == 0
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    got += [(time.monotonic(), m) for m in drain(sock)]
    return got


def test_a_process_pings_from_its_loop_and_stops_when_the_loop_blocks(
    listener: tuple[socket.socket, str],
) -> None:
    sock, address = listener
    got = run_child(address, sock, WATCHDOG_USEC=str(WATCHDOG_USEC))
    messages = [m for _, m in got]
    assert messages[0] == "READY=1", messages
    assert messages[-1] == "STOPPING=1", messages
    blocked = messages.index("STATUS=blocking")
    unblocked = messages.index("STATUS=unblocked")
    before = [t for t, m in got[:blocked] if m == "WATCHDOG=1"]
    during = [m for m in messages[blocked:unblocked] if m == "WATCHDOG=1"]
    after = [m for m in messages[unblocked:] if m == "WATCHDOG=1"]
    expected_s = WATCHDOG_USEC / 1e6 / 2.0
    gaps = [b - a for a, b in itertools.pairwise(before)]
    print(f"watchdog pings before the block: {len(before)}, gaps s: {[round(g, 3) for g in gaps]}")
    assert len(before) >= 3, messages
    # Near the expected interval (a loaded CI machine may be late, never early by much).
    assert all(0.5 * expected_s <= g <= 2.0 * expected_s for g in gaps), gaps
    assert during == [], "a ping went out while the event loop was blocked"
    assert got[unblocked][0] - got[blocked][0] >= BLOCK_S * 0.9, "the block was not observed"
    assert after, "pings did not resume once the loop ran again"


def test_a_process_without_its_watchdog_sends_no_pings(
    listener: tuple[socket.socket, str],
) -> None:
    sock, address = listener
    # WATCHDOG_PID names another process: the child must not ping for it.
    got = run_child(address, sock, WATCHDOG_USEC=str(WATCHDOG_USEC), WATCHDOG_PID="1")
    messages = [m for _, m in got]
    assert "WATCHDOG=1" not in messages
    assert messages[0] == "READY=1" and messages[-1] == "STOPPING=1"


# The whole program under a fake manager (READY, WATCHDOG, STATUS, STOPPING while a
# mission flies) is checked in tests/simtools/test_demo.py, on the demo's one flight.
