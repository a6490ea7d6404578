"""A real ArduCopter SITL for the tests: find it, start it, and tap its link.

``../shared/sitl/arducopter`` (beside the repository; see its README) is started
from a scratch folder with its default parameters, as a new user would:
``-S -w --model + --speedup 1 --defaults copter.parm -I N``, a free instance N
per run (its TCP ports 5760/5762/5763 + 10*N: SERIAL0, SERIAL1, SERIAL2). It
boots only once a client connects to SERIAL0; SERIAL1 and SERIAL2 open then.

:class:`MavlinkTap` sits on SERIAL0 between the companion and the autopilot
(the companion connects ``tcpout://127.0.0.1:<tap.port>``) and notes every
message both ways with its local receive time: what the companion asked for,
its setpoint stream as it reached the autopilot, and the autopilot's own
HEARTBEAT, LOCAL_POSITION_NED, STATUSTEXT... The tap opens SERIAL0 itself at
once (the autopilot's 30-40 s of EKF settling overlap the companion's start)
and keeps it after the companion leaves, so the autopilot's messages are still
noted after the companion's process has ended (its stream rates stay set on
the link). The tap is a thread with blocking sockets; its stamps are the
moments its reads returned, so a test's process should do little else.
"""

from __future__ import annotations

import asyncio
import contextlib
import fcntl
import os
import select
import signal
import socket
import threading
import time
from collections.abc import AsyncIterator, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from simtools.processes import stop_process

ROOT = Path(__file__).resolve().parent.parent
SITL_DIR = ROOT.parent / "shared" / "sitl"
BINARY = SITL_DIR / "arducopter"
DEFAULTS = SITL_DIR / "copter.parm"
GUIDED = 4  # ArduCopter's custom_mode for GUIDED
LAND = 9
_INSTANCES = range(11, 90)  # -I 0..10 are left to people running it by hand


@dataclass(frozen=True)
class SitlPorts:
    """The TCP ports of instance ``instance``: SERIAL0 (the companion's), SERIAL1, SERIAL2."""

    instance: int

    @property
    def serial0(self) -> int:
        return 5760 + 10 * self.instance

    @property
    def serial1(self) -> int:
        return 5762 + 10 * self.instance

    @property
    def serial2(self) -> int:
        return 5763 + 10 * self.instance


def _port_free(port: int, kind: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
        return True


@contextlib.contextmanager
def claimed_instance() -> Iterator[int]:
    """A SITL instance whose ports are free, held (a lock file in /tmp) until the end
    of the ``with``: two test processes never pick the same one."""
    for n in _INSTANCES:
        lock_path = Path(f"/tmp/arducopter-sitl-{n}.lock")
        fd = os.open(lock_path, os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        tcp = (5760 + 10 * n + k for k in range(4))
        # The built-in physics needs no simulator ports, but SITL binds its RC input
        # (5501 + 10*N) and IRLock (9005 + 10*N) UDP ports all the same.
        udp = (5501 + 10 * n, 9005 + 10 * n)
        if all(_port_free(p, socket.SOCK_STREAM) for p in tcp) and all(
            _port_free(p, socket.SOCK_DGRAM) for p in udp
        ):
            try:
                yield n
            finally:
                os.close(fd)
            return
        os.close(fd)
    raise RuntimeError(f"no free ArduCopter SITL instance in {_INSTANCES}")


@dataclass
class Sitl:
    """A running SITL: its process, ports, folder and log (its stdout and stderr)."""

    process: asyncio.subprocess.Process
    ports: SitlPorts
    workdir: Path
    log_path: Path

    def log_tail(self, chars: int = 3000) -> str:
        return self.log_path.read_text(errors="replace")[-chars:]


@contextlib.asynccontextmanager
async def arducopter(workdir: Path, speedup: float = 1.0) -> AsyncIterator[Sitl]:
    """ArduCopter SITL with its default parameters, run in ``workdir`` (its eeprom,
    logs and terrain go there); stopped with SIGTERM (then SIGKILL) on exit.

    Yields once SERIAL0 listens (the autopilot then waits for its first client).
    Raises FileNotFoundError where ``../shared/sitl/arducopter`` is absent.
    """
    if not BINARY.exists():
        raise FileNotFoundError(f"{BINARY} is absent (see ../shared/sitl/README.md)")
    await asyncio.to_thread(workdir.mkdir, parents=True, exist_ok=True)
    log_path = workdir / "arducopter.log"
    with claimed_instance() as n, log_path.open("wb") as out:
        proc = await asyncio.create_subprocess_exec(
            str(BINARY),
            "-S",
            "-w",
            "--model",
            "+",
            "--speedup",
            f"{speedup:g}",
            "--defaults",
            str(DEFAULTS),
            f"-I{n}",
            cwd=workdir,
            stdin=asyncio.subprocess.DEVNULL,
            stdout=out,
            stderr=asyncio.subprocess.STDOUT,
        )
        sitl = Sitl(proc, SitlPorts(n), workdir, log_path)
        try:
            deadline = time.monotonic() + 20.0
            while "Waiting for connection" not in sitl.log_tail(100_000):
                if proc.returncode is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"ArduCopter SITL did not start: {sitl.log_tail()}")
                await asyncio.sleep(0.1)
            yield sitl
        finally:
            await stop_process(proc, signal.SIGTERM, 5.0)


@dataclass(frozen=True)
class Tapped:
    """One message through the tap: local monotonic receive time, its direction
    (``to_vehicle`` True: from the companion) and the pymavlink message."""

    time_s: float
    to_vehicle: bool
    msg: Any

    @property
    def kind(self) -> str:
        return str(self.msg.get_type())


class MavlinkTap:
    """companion (tcpout to :attr:`port`) <-> tap <-> the autopilot's TCP ``upstream_port``."""

    def __init__(self, upstream_port: int) -> None:
        self.upstream_port = upstream_port
        self.port = 0
        self.messages: list[Tapped] = []
        self.clients = 0
        self._listener: socket.socket | None = None
        self._upstream: socket.socket | None = None
        self._client: socket.socket | None = None
        self._parsers = {True: _parser(), False: _parser()}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mavlink-tap", daemon=True)

    def start(self, connect_timeout_s: float = 10.0) -> MavlinkTap:
        deadline = time.monotonic() + connect_timeout_s
        while True:
            try:
                self._upstream = socket.create_connection(("127.0.0.1", self.upstream_port), 1.0)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        self._upstream.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.bind(("127.0.0.1", 0))
        listener.listen(1)
        self._listener = listener
        self.port = int(listener.getsockname()[1])
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        for s in (self._client, self._listener, self._upstream):
            if s is not None:
                s.close()

    def __enter__(self) -> MavlinkTap:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _run(self) -> None:
        assert self._listener is not None and self._upstream is not None
        upstream, listener = self._upstream, self._listener
        while not self._stop.is_set():
            watched = [upstream, listener] + ([self._client] if self._client else [])
            readable, _, _ = select.select(watched, [], [], 0.2)
            for sock in readable:
                if sock is listener:
                    client, _ = listener.accept()
                    client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    if self._client is not None:
                        self._client.close()
                    self._client = client
                    self.clients += 1
                    continue
                try:
                    data = sock.recv(65536)
                except OSError:
                    data = b""
                now = time.monotonic()
                to_vehicle = sock is not upstream
                if not data:
                    if to_vehicle:  # the companion left; the autopilot's side stays
                        sock.close()
                        self._client = None
                        continue
                    return  # the autopilot is gone
                self._note(data, now, to_vehicle)
                dest = upstream if to_vehicle else self._client
                if dest is not None:
                    with contextlib.suppress(OSError):
                        dest.sendall(data)

    def _note(self, data: bytes, now: float, to_vehicle: bool) -> None:
        parser = self._parsers[to_vehicle]
        with contextlib.suppress(Exception):  # a garbled byte is the receiver's problem
            for msg in parser.parse_buffer(data) or ():
                self.messages.append(Tapped(now, to_vehicle, msg))

    # What a test reads (the list only grows; a copy is taken first).

    def sent(self, kind: str) -> list[Tapped]:
        """Messages of ``kind`` from the companion to the autopilot."""
        return [m for m in list(self.messages) if m.to_vehicle and m.kind == kind]

    def received(self, kind: str) -> list[Tapped]:
        """Messages of ``kind`` from the autopilot (system 1, component 1)."""
        return [
            m
            for m in list(self.messages)
            if not m.to_vehicle
            and m.kind == kind
            and m.msg.get_srcSystem() == 1
            and m.msg.get_srcComponent() == 1
        ]

    def texts(self) -> list[str]:
        return [str(m.msg.text) for m in self.received("STATUSTEXT")]

    def armed(self) -> bool | None:
        """The autopilot's last HEARTBEAT says armed; None before any."""
        beats = self.received("HEARTBEAT")
        if not beats:
            return None
        return bool(beats[-1].msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def _parser() -> Any:
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    return parser


__all__ = [
    "BINARY",
    "DEFAULTS",
    "GUIDED",
    "LAND",
    "MavlinkTap",
    "Sitl",
    "SitlPorts",
    "Tapped",
    "arducopter",
    "claimed_instance",
]
