"""The systemd notify protocol (``sd_notify(3)``) without an extra package.

Under ``Type=notify`` systemd passes ``$NOTIFY_SOCKET``: a Unix datagram socket,
a filesystem path (``/run/systemd/notify``) or, with a leading ``@``, a name in
the abstract namespace. Each message is one datagram of newline-separated
``KEY=VALUE`` assignments:

- ``READY=1``: start-up finished (the link is up; in service mode the broker task is
  started, not necessarily connected);
  systemd holds ``systemctl start`` and ordered units until then, and the
  watchdog is armed from here on;
- ``WATCHDOG=1``: alive; with ``WatchdogSec=`` systemd kills and (with
  ``Restart=on-failure``) restarts the service when none arrives in time;
- ``STOPPING=1``: shutting down on purpose (not a hang);
- ``STATUS=...``: one line shown by ``systemctl status``.

Outside systemd (no ``$NOTIFY_SOCKET``) every call is a no-op, so the same code
path runs from a terminal, in tests and under the service manager.

:func:`watchdog_task` pings from the event loop itself: a loop blocked by a
synchronous call stops the pings, and systemd restarts the process. A thread
that pinged would keep a hung loop alive.
"""

from __future__ import annotations

import asyncio
import logging
import os
import socket
from collections.abc import Mapping

log = logging.getLogger(__name__)


def _socket_address(raw: str) -> str | bytes | None:
    """The ``sendto`` address for ``$NOTIFY_SOCKET``; None for a form not supported.

    ``@name`` is the abstract namespace: the name with a leading NUL byte (the
    kernel's spelling). Other forms (``vsock:``, since systemd 253) are not used
    on the companion board and are refused rather than guessed at.
    """
    if raw.startswith("@"):
        return b"\0" + raw[1:].encode()
    if raw.startswith("/"):
        return raw
    return None


class Notifier:
    """Sends notify messages to the service manager, or nothing outside one.

    Attributes:
        address: the socket address (a path, or bytes starting with NUL for the
            abstract namespace); None: not under systemd, every call a no-op.
        watchdog_usec: the service's ``WatchdogSec=`` in microseconds, when the
            watchdog is enabled for this process; else None.
    """

    def __init__(self, address: str | bytes | None, watchdog_usec: int | None = None) -> None:
        self.address = address
        self.watchdog_usec = watchdog_usec
        self._sock: socket.socket | None = None
        self._warned = False

    @classmethod
    def from_environment(cls, environ: Mapping[str, str] | None = None) -> Notifier:
        """Read ``$NOTIFY_SOCKET``, ``$WATCHDOG_USEC`` and ``$WATCHDOG_PID``.

        The watchdog counts only when ``$WATCHDOG_PID`` is unset or names this
        process (``sd_watchdog_enabled(3)``): a child that inherited the variables
        must not ping on its parent's behalf.
        """
        env = os.environ if environ is None else environ
        raw = env.get("NOTIFY_SOCKET", "")
        address = _socket_address(raw) if raw else None
        if raw and address is None:
            log.warning("NOTIFY_SOCKET=%r: unsupported address, not notifying", raw)
        watchdog_usec: int | None = None
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        try:
            pid_ok = not pid or int(pid) == os.getpid()
            value = int(usec) if usec else 0
        except ValueError:
            log.warning("WATCHDOG_USEC=%r / WATCHDOG_PID=%r: not integers, ignored", usec, pid)
            pid_ok, value = False, 0
        if pid_ok and value > 0:
            watchdog_usec = value
        return cls(address, watchdog_usec)

    @property
    def enabled(self) -> bool:
        """Whether messages go anywhere (the process runs under a service manager)."""
        return self.address is not None

    def watchdog_interval_s(self) -> float | None:
        """Seconds between two ``WATCHDOG=1``: half of ``WatchdogSec=``, as
        ``sd_watchdog_enabled(3)`` advises (one late ping is not yet a kill);
        None when the watchdog is off or there is nowhere to send."""
        if self.watchdog_usec is None or self.address is None:
            return None
        return self.watchdog_usec / 1e6 / 2.0

    def notify(self, message: str) -> bool:
        """Send one datagram of ``KEY=VALUE`` lines; True when it was sent.

        Never raises and never blocks: the notify socket is a side channel, and a
        full queue or a service manager that went away must not stop a flight
        (a missed ``WATCHDOG=1`` is then systemd's to judge).
        """
        if self.address is None:
            return False
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)
            self._sock.sendto(message.encode(), self.address)
        except OSError as exc:
            if not self._warned:  # once: a dead socket would flood the log at 2 Hz
                log.warning("sd_notify %r failed: %r", message.split("\n", 1)[0], exc)
                self._warned = True
            return False
        return True

    def ready(self) -> bool:
        """``READY=1``: start-up is complete."""
        return self.notify("READY=1")

    def stopping(self) -> bool:
        """``STOPPING=1``: shutting down on purpose."""
        return self.notify("STOPPING=1")

    def status(self, text: str) -> bool:
        """``STATUS=text`` (one line; newlines would start a new assignment)."""
        return self.notify("STATUS=" + " ".join(text.splitlines()))

    def watchdog(self) -> bool:
        """``WATCHDOG=1``: the process is alive."""
        return self.notify("WATCHDOG=1")

    def close(self) -> None:
        """Close the socket (a later message opens a new one)."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None


async def watchdog_task(notifier: Notifier, interval_s: float | None = None) -> None:
    """Send ``WATCHDOG=1`` every ``interval_s`` seconds from the event loop.

    ``interval_s`` defaults to :meth:`Notifier.watchdog_interval_s`; when the
    watchdog is off the task returns at once. It runs until cancelled. Being an
    ordinary coroutine on the loop is the point: if a synchronous call blocks
    the loop, no ping goes out and systemd's ``WatchdogSec=`` fires.
    """
    period = notifier.watchdog_interval_s() if interval_s is None else interval_s
    if period is None or not notifier.enabled:
        return
    if period <= 0:
        raise ValueError(f"watchdog interval must be > 0 s, got {period!r}")
    while True:
        notifier.watchdog()
        # A plain sleep, not a fixed schedule: drift is harmless at half the
        # timeout, and a loop that was blocked gets no burst of catch-up pings.
        await asyncio.sleep(period)


__all__ = ["Notifier", "watchdog_task"]
