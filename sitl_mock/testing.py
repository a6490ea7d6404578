"""Run the mock vehicle inside tests: its own thread and event loop, its own ports.

The vehicle runs in a thread of its own with its own event loop, the way a
real autopilot is a separate computer: a test that blocks its own loop (a
pymavlink ``recv_match``) does not freeze the vehicle, and the vehicle's
100 Hz physics do not wait on the test.

Faults injected from the test (``mock.vehicle.stop_heartbeats()``,
``.cut_links(s)``, ``.set_faults(plan)``, :meth:`VehicleThread.call`) run on
the vehicle's own loop and return once applied. A message handler of the mock
that raised fails the test when the vehicle stops (:class:`HandlerCrashed`),
although the link stayed up while it flew.

Example::

    async with mock_vehicle("px4") as mock:
        mavsdk_url = mock.endpoints[0].mavsdk_url
        ...
        mock.vehicle.stop_heartbeats()
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import threading
from collections.abc import AsyncIterator, Callable, Iterator
from dataclasses import dataclass, replace
from types import TracebackType
from typing import Any, TypeVar

from sitl_mock.estimation import EstimationErrorModel
from sitl_mock.links import LinkSpec
from sitl_mock.modes import Flavour
from sitl_mock.services import HandlerError
from sitl_mock.vehicle import MockVehicle, VehicleConfig

T = TypeVar("T")

# Readiness of a mock started by mock_vehicle() whose config leaves it open:
# short, so that a test does not wait out a real ArduCopter EKF's 30-40 s.
QUICK_READY_S = 2.0


class HandlerCrashed(AssertionError):
    """A message handler of the mock raised while a test flew it.

    Attributes:
        errors: every crash, in order.
    """

    def __init__(self, errors: list[HandlerError]) -> None:
        self.errors = errors
        lines = [f"{e.message_type} on {e.channel} at {e.time_s:.2f} s: {e.error}" for e in errors]
        super().__init__(
            f"{len(errors)} message handler(s) of the mock raised:\n"
            + "\n".join(lines)
            + "\n\nfirst traceback:\n"
            + errors[0].traceback
        )


def raise_handler_errors(vehicle: MockVehicle) -> None:
    """Raise :class:`HandlerCrashed` if any of ``vehicle``'s message handlers raised."""
    errors = vehicle.handler_errors
    if errors:
        raise HandlerCrashed(errors)


@dataclass(frozen=True)
class ClientEndpoint:
    """How a client reaches one link of the mock.

    Attributes:
        vehicle_url: the link as the vehicle serves it.
        mavsdk_url: the URL to give ``Mavsdk.add_any_connection``.
        pymavlink_url: the device string for ``mavutil.mavlink_connection``.
    """

    vehicle_url: str
    mavsdk_url: str
    pymavlink_url: str


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing had bound a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class VehicleThread:
    """A :class:`MockVehicle` running in a background thread; a context manager.

    Leaving the context stops the vehicle and, unless the block raised, raises
    :class:`HandlerCrashed` if a message handler crashed meanwhile.
    """

    def __init__(
        self, config: VehicleConfig, error_model: EstimationErrorModel | None = None
    ) -> None:
        self.vehicle = MockVehicle(config, error_model)
        self._ready = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Future[None] | None = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._main, name="mock-vehicle", daemon=True)

    def _main(self) -> None:
        async def main() -> None:
            self._loop = asyncio.get_running_loop()
            self._stop = self._loop.create_future()
            run = asyncio.create_task(self.vehicle.run(self._stop), name="mock-vehicle-run")
            ready = asyncio.create_task(self.vehicle.ready.wait(), name="mock-vehicle-ready")
            await asyncio.wait([run, ready], return_when=asyncio.FIRST_COMPLETED)
            self._ready.set()
            ready.cancel()
            await run

        try:
            asyncio.run(main())
        except BaseException as exc:  # handed to the thread that stops us
            self._error = exc
        finally:
            self._ready.set()

    def start(self, timeout_s: float = 10.0) -> None:
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise TimeoutError(f"mock vehicle not ready after {timeout_s} s")
        if self._error is not None:
            raise RuntimeError("mock vehicle failed to start") from self._error

    def stop(self, timeout_s: float = 10.0) -> None:
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None and not loop.is_closed():

            def finish() -> None:
                if not stop.done():
                    stop.set_result(None)

            with contextlib.suppress(RuntimeError):  # the loop may have closed meanwhile
                loop.call_soon_threadsafe(finish)
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            raise TimeoutError(f"mock vehicle did not stop within {timeout_s} s")
        if self._error is not None:
            raise RuntimeError("mock vehicle stopped with an error") from self._error

    def call(self, fn: Callable[..., T], *args: Any) -> T:
        """Run ``fn(*args)`` on the vehicle's loop; return its result once it has run there."""
        if self._loop is None or not self._thread.is_alive():
            raise RuntimeError("mock vehicle not running")
        return self.vehicle.apply(fn, *args)

    def __enter__(self) -> VehicleThread:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
        if exc_type is None:
            raise_handler_errors(self.vehicle)


@dataclass(frozen=True)
class RunningMock:
    """What :func:`mock_vehicle` hands back."""

    thread: VehicleThread
    endpoints: tuple[ClientEndpoint, ...]

    @property
    def vehicle(self) -> MockVehicle:
        return self.thread.vehicle


def _plan_links(udp_links: int, tcp_links: int) -> list[LinkSpec]:
    specs = [LinkSpec("udpout", "127.0.0.1", free_udp_port()) for _ in range(udp_links)]
    specs.extend(LinkSpec("tcpin", "127.0.0.1", 0) for _ in range(tcp_links))
    return specs


def _endpoints(specs: list[LinkSpec], bound: list[int | None]) -> Iterator[ClientEndpoint]:
    for spec, port in zip(specs, bound, strict=True):
        if spec.scheme == "udpout":
            yield ClientEndpoint(
                str(spec), f"udpin://127.0.0.1:{spec.port}", f"udpin:127.0.0.1:{spec.port}"
            )
        else:
            yield ClientEndpoint(
                f"tcpin:127.0.0.1:{port}", f"tcpout://127.0.0.1:{port}", f"tcp:127.0.0.1:{port}"
            )


@contextlib.asynccontextmanager
async def mock_vehicle(
    flavour: Flavour | str = Flavour.PX4,
    *,
    udp_links: int = 1,
    tcp_links: int = 1,
    error_model: EstimationErrorModel | None = None,
    config: VehicleConfig | None = None,
    estimator_ready_s: float | None = QUICK_READY_S,
) -> AsyncIterator[RunningMock]:
    """Start a mock vehicle on free ports; stop it on exit.

    UDP links send to a free port (the client listens there, as with PX4 SITL);
    TCP links listen on a free port. ``config`` supplies everything else (its
    ``links`` and ``flavour`` are replaced). ``estimator_ready_s`` is the
    readiness where ``config`` leaves it None: :data:`QUICK_READY_S` by
    default, None for the flavour's realistic one (ArduCopter 35 s).

    Raises:
        HandlerCrashed: on leaving without an exception, if a message handler
            of the mock raised meanwhile.
    """
    specs = _plan_links(udp_links, tcp_links)
    base = config or VehicleConfig(links=tuple(specs))
    ready = base.estimator_ready_s if base.estimator_ready_s is not None else estimator_ready_s
    cfg = replace(base, flavour=Flavour(flavour), links=tuple(specs), estimator_ready_s=ready)
    thread = VehicleThread(cfg, error_model)
    await asyncio.to_thread(thread.start)
    try:
        yield RunningMock(thread, tuple(_endpoints(specs, thread.vehicle.bound_ports)))
    finally:
        await asyncio.to_thread(thread.stop)
    # Reached only when the block did not raise: its own failure comes first.
    raise_handler_errors(thread.vehicle)
