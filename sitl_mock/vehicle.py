"""The mock vehicle's runtime: the physics tick, the links, the camera, the truth log.

:class:`MockVehicle` puts the three layers of the mock together:

* the flight stack, :class:`sitl_mock.autopilot.Autopilot` (pure: modes,
  arming, control, failsafes);
* the MAVLink services, :class:`sitl_mock.services.MavlinkServices`
  (commands, parameters, streams, texts);
* this runtime: the event-loop physics tick (:mod:`sitl_mock.dynamics`) with
  catch-up after a late tick, the links, the camera server, the truth log and
  the public control API for tests and the command line.

Everything runs on one event loop (the vehicle's own), so no layer needs
locks. Other threads read the immutable snapshots it publishes (``truth``,
``snapshot()``); the control methods (:meth:`MockVehicle.set_faults`,
:meth:`~MockVehicle.cut_links`, ...) called from another thread run on the
vehicle's loop and return once applied.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import math
import threading
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TypeVar

from companion.core.camera_model import CameraModel
from companion.core.sitemap import load_world
from sitl_mock import telemetry as tm
from sitl_mock.autopilot import Autopilot, AutopilotConfig
from sitl_mock.camera_server import CameraServer, CameraServerConfig
from sitl_mock.drift import Placement, VisualDrift
from sitl_mock.dynamics import KinematicLimits, VehicleState, step
from sitl_mock.estimation import EstimateError, EstimationErrorModel, TruthLog, ZeroError
from sitl_mock.faults import FaultPlan, TimeWindow, close_windows
from sitl_mock.links import Channel, Link, LinkSpec
from sitl_mock.modes import Flavour, Mode
from sitl_mock.params import ParamStore
from sitl_mock.services import HandlerError, MavlinkServices

log = logging.getLogger(__name__)

T = TypeVar("T")

MAX_STEP_S = 0.05  # longest physics step: the kinematics stay smooth below it
MAX_CATCH_UP_S = 2.0  # a late tick makes up at most this much time
APPLY_TIMEOUT_S = 5.0  # how long a control call from another thread waits for the loop


@dataclass(frozen=True)
class VehicleConfig:
    """Static configuration of one mock vehicle.

    Attributes:
        flavour: PX4 or ArduPilot copter.
        links: MAVLink links to serve (at least one).
        home_lat_deg, home_lon_deg, home_alt_m: home (and origin of NED), AMSL metres.
        physics_rate_hz: simulation step rate.
        estimator_ready_s: seconds after start until the position estimate is
            valid; arming is refused before. None takes the flavour's realistic
            default (PX4 2 s, ArduCopter 35 s: a real one's EKF takes 30-40 s).
        param_overrides: parameter values that differ from the flavour's defaults.
        truth_log: CSV path for truth beside estimate; None writes none.
        truth_log_interval_s: vehicle seconds between truth-log rows.
        faults: initial fault plan.
        system_id, component_id: MAVLink identity.
        limits: airframe envelope; speeds are also capped by the flavour's params.
        battery_cells: LiPo cells in series.
        world: world folder the vehicle flies over; None flies over nothing (no
            camera, no view-dependent drift). With a world, home's latitude and
            longitude come from the world's origin and ``world_home_ne_m``.
        world_home_ne_m: home in world metres (north, east); None = world centre.
        camera: camera server settings; None serves no camera (needs ``world``).
        drift: True for the view-dependent drift of :mod:`sitl_mock.drift` (needs
            ``world``); False publishes the truth.
        drift_seed: seed of the drift's random walk.
    """

    flavour: Flavour = Flavour.PX4
    links: tuple[LinkSpec, ...] = ()
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    physics_rate_hz: float = 100.0
    estimator_ready_s: float | None = None
    param_overrides: Mapping[str, float] = field(default_factory=dict)
    truth_log: Path | None = None
    truth_log_interval_s: float = 0.1
    faults: FaultPlan = field(default_factory=FaultPlan)
    system_id: int = 1
    component_id: int = 1
    limits: KinematicLimits = field(default_factory=KinematicLimits)
    battery_cells: int = 4
    world: Path | None = None
    world_home_ne_m: tuple[float, float] | None = None
    camera: CameraServerConfig | None = None
    drift: bool = True
    drift_seed: int = 0

    def __post_init__(self) -> None:
        if not self.links:
            raise ValueError("VehicleConfig.links: at least one link is needed")
        if not -90.0 <= self.home_lat_deg <= 90.0:
            raise ValueError(f"VehicleConfig.home_lat_deg: {self.home_lat_deg} is not a latitude")
        if not -180.0 <= self.home_lon_deg <= 180.0:
            raise ValueError(f"VehicleConfig.home_lon_deg: {self.home_lon_deg} is not a longitude")
        if not 50.0 <= self.physics_rate_hz <= 1000.0:
            raise ValueError(
                f"VehicleConfig.physics_rate_hz: must be 50..1000, got {self.physics_rate_hz}"
            )
        ready = self.estimator_ready_s
        if ready is not None and not (math.isfinite(ready) and ready >= 0):
            raise ValueError(f"VehicleConfig.estimator_ready_s: must be >= 0, got {ready}")
        if not self.truth_log_interval_s > 0:
            raise ValueError(
                f"VehicleConfig.truth_log_interval_s: must be > 0, got {self.truth_log_interval_s}"
            )
        if not 1 <= self.system_id <= 255 or not 1 <= self.component_id <= 255:
            raise ValueError("VehicleConfig.system_id/component_id: must be 1..255")
        if not 1 <= self.battery_cells <= 10:
            raise ValueError(f"VehicleConfig.battery_cells: 1..10, got {self.battery_cells}")
        if self.world is None and (self.camera is not None or self.world_home_ne_m is not None):
            raise ValueError("VehicleConfig.camera/world_home_ne_m: need a world")


class MockVehicle:
    """A simulated multicopter autopilot serving MAVLink 2 on its links.

    Use :meth:`run` with an awaitable that completes when the vehicle should
    stop; it returns after every link is closed.

    Attributes:
        autopilot: the flight stack (read its state; requests go over MAVLink).
        services: the MAVLink services.
        params: the parameter store the two share.
        truth: the true state, replaced whole at every physics step.
        error: the published estimate's error, replaced whole at every step.
        ready: set once every link (and the camera) is bound.
    """

    def __init__(
        self, config: VehicleConfig, error_model: EstimationErrorModel | None = None
    ) -> None:
        self.placement: Placement | None = None
        if config.world is not None:
            world = load_world(config.world)
            home = config.world_home_ne_m
            self.placement = Placement.centre(world) if home is None else Placement(world, *home)
            lat, lon = self.placement.home_geodetic()
            config = replace(
                config, home_lat_deg=lat, home_lon_deg=lon, home_alt_m=world.origin_alt_m
            )
        self.config = config
        self.flavour = config.flavour
        self.params = ParamStore(config.flavour, config.param_overrides, links=len(config.links))
        self.autopilot = Autopilot(
            AutopilotConfig(
                flavour=config.flavour,
                estimator_ready_s=config.estimator_ready_s,
                home_alt_m=config.home_alt_m,
                battery_cells=config.battery_cells,
                limits=config.limits,
            ),
            self.params,
        )
        self._faults = config.faults
        if error_model is None and self.placement is not None and config.drift:
            error_model = VisualDrift(
                self.placement,
                config.camera.camera if config.camera else CameraModel(),
                seed=config.drift_seed,
                drag_per_s=config.limits.drag_per_s,
            )
        self._error_model: EstimationErrorModel = error_model or ZeroError()
        self.camera_server: CameraServer | None = None
        if config.camera is not None and self.placement is not None:
            self.camera_server = CameraServer(
                config.camera,
                self.placement,
                lambda: (self.truth, self.now_s()),
                config.limits.drag_per_s,
            )
        self.services = MavlinkServices(
            self.autopilot,
            self.params,
            links=len(config.links),
            system_id=config.system_id,
            component_id=config.component_id,
            snapshot=self.snapshot,
            truth=lambda: self.truth,
            faults=self.faults,
        )
        self._links = [
            Link(spec, self, config.system_id, config.component_id, config.faults.seed + i, i)
            for i, spec in enumerate(config.links)
        ]
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread: int | None = None
        self._running = False
        self._t0 = 0.0
        self.truth = VehicleState()
        self.error = EstimateError()
        self.ready = asyncio.Event()

    # ------------------------------------------------------------ read-only
    @property
    def mode(self) -> Mode:
        """The flight mode now."""
        return self.autopilot.mode

    @property
    def armed(self) -> bool:
        return self.autopilot.armed

    @property
    def estimator_ready_s(self) -> float:
        """Seconds from start until the position estimate is valid (flavour default filled in)."""
        return self.autopilot.config.ready_s

    @property
    def statustexts(self) -> list[str]:
        """STATUSTEXT messages sent so far (newest last, at most 200)."""
        return self.services.statustexts

    @property
    def handler_errors(self) -> list[HandlerError]:
        """Every message handler that raised so far (the links stayed up)."""
        return list(self.services.handler_errors)

    @property
    def error_model(self) -> EstimationErrorModel:
        """The estimation-error model in force."""
        return self._error_model

    @property
    def bound_ports(self) -> list[int | None]:
        """Ports the links bound (None for links that bind none, e.g. udpout)."""
        return [link.bound_port for link in self._links]

    def snapshot(self) -> tm.Snapshot:
        """An immutable view of the vehicle for telemetry and for tests."""
        ap = self.autopilot
        truth = self.truth
        return tm.Snapshot(
            flavour=self.flavour,
            time_s=ap.time_s,
            truth=truth,
            error=self.error,
            mode=ap.mode,
            armed=ap.armed,
            estimate_ready=ap.estimate_ready,
            landed_state=ap.landed_state(truth),
            battery_voltage_v=ap.battery_voltage_v(),
            battery_current_a=ap.battery_current_a(),
            battery_consumed_mah=ap.battery_consumed_mah,
            battery_remaining_pct=round(100 * ap.battery_remaining_fraction()),
            cells=self.config.battery_cells,
            home_lat_deg=self.config.home_lat_deg,
            home_lon_deg=self.config.home_lon_deg,
            home_alt_m=self.config.home_alt_m,
            drag_per_s=self.config.limits.drag_per_s,
        )

    # ------------------------------------------------------------ sink API
    def faults(self) -> FaultPlan:
        """The fault plan in force."""
        return self._faults

    def now_s(self) -> float:
        """Vehicle time: seconds since :meth:`run` started."""
        if self._loop is None:
            return 0.0
        return self._loop.time() - self._t0

    def channel_opened(self, channel: Channel) -> None:
        self.services.channel_opened(channel)
        log.info("channel open: %s", channel.name)

    def channel_closed(self, channel: Channel) -> None:
        self.services.channel_closed(channel)
        log.info("channel closed: %s", channel.name)

    def on_message(self, channel: Channel, msg: Any) -> None:
        self.services.on_message(channel, msg)

    # ------------------------------------------------------------ control API
    def apply(self, fn: Callable[..., T], *args: Any) -> T:
        """Run ``fn(*args)`` on the vehicle's loop and return its result once it ran.

        From the vehicle's own loop, or while the vehicle is not running, it is
        called at once. From any other thread it is handed to the loop, and this
        call waits (at most :data:`APPLY_TIMEOUT_S`) until it has run there, so
        that a test never changes the vehicle under its physics tick.
        """
        loop = self._loop
        if not self._running or loop is None or threading.get_ident() == self._loop_thread:
            return fn(*args)
        future: concurrent.futures.Future[T] = concurrent.futures.Future()

        def run() -> None:
            if not future.set_running_or_notify_cancel():
                return
            try:
                future.set_result(fn(*args))
            except BaseException as exc:  # handed to the waiting thread
                future.set_exception(exc)

        try:
            loop.call_soon_threadsafe(run)
        except RuntimeError:  # the loop closed meanwhile: nothing runs on it any more
            return fn(*args)
        return future.result(timeout=APPLY_TIMEOUT_S)

    def set_faults(self, plan: FaultPlan) -> None:
        """Replace the fault plan (applied on the vehicle's loop)."""

        def swap() -> None:
            self._faults = plan

        self.apply(swap)

    def set_error_model(self, model: EstimationErrorModel) -> None:
        """Replace the estimation-error model from the next tick on."""

        def swap() -> None:
            self._error_model = model

        self.apply(swap)

    def _change_faults(self, change: Callable[[FaultPlan, float], FaultPlan]) -> None:
        def apply_change() -> None:
            self._faults = change(self._faults, self.now_s())

        self.apply(apply_change)

    def stop_heartbeats(self, duration_s: float = math.inf) -> None:
        """Send no HEARTBEAT for ``duration_s`` seconds from now (everything else flows)."""
        self._change_faults(
            lambda plan, now: replace(
                plan, heartbeat_outages=(*plan.heartbeat_outages, TimeWindow(now, now + duration_s))
            )
        )

    def resume_heartbeats(self) -> None:
        """End every heartbeat outage now."""
        self._change_faults(
            lambda plan, now: replace(
                plan, heartbeat_outages=close_windows(plan.heartbeat_outages, now)
            )
        )

    def cut_links(self, duration_s: float = math.inf) -> None:
        """Let nothing pass either way on any link for ``duration_s`` seconds from now."""
        self._change_faults(
            lambda plan, now: replace(
                plan, link_cuts=(*plan.link_cuts, TimeWindow(now, now + duration_s))
            )
        )

    def restore_links(self) -> None:
        """End every link cut now."""
        self._change_faults(
            lambda plan, now: replace(plan, link_cuts=close_windows(plan.link_cuts, now))
        )

    # ------------------------------------------------------------------- run
    async def run(self, shutdown: Awaitable[object]) -> None:
        """Serve the links and fly until ``shutdown`` completes."""
        self._loop = asyncio.get_running_loop()
        self._loop_thread = threading.get_ident()
        self._t0 = self._loop.time()
        truth_log = (
            TruthLog(self.config.truth_log, self.config.truth_log_interval_s)
            if (self.config.truth_log)
            else None
        )
        self._running = True
        try:
            with truth_log or contextlib.nullcontext():
                async with asyncio.TaskGroup() as tg:
                    link_tasks = [
                        tg.create_task(link.run(), name=f"link-{link.spec}") for link in self._links
                    ]
                    physics = tg.create_task(self._physics(truth_log), name="physics")
                    stop_camera = asyncio.get_running_loop().create_future()
                    if self.camera_server is not None:
                        tg.create_task(self.camera_server.run(stop_camera), name="camera")
                    # A link that fails to bind fails its task, and the group cancels us here.
                    async with asyncio.timeout(10.0):
                        for link in self._links:
                            await link.bound.wait()
                        if self.camera_server is not None:
                            await self.camera_server.bound.wait()
                    self.ready.set()
                    try:
                        await shutdown
                    finally:
                        stop_camera.set_result(None)
                        physics.cancel()
                        for task in link_tasks:
                            task.cancel()
        finally:
            self._running = False

    async def _physics(self, truth_log: TruthLog | None) -> None:
        assert self._loop is not None
        ap = self.autopilot
        dt = 1.0 / self.config.physics_rate_hz
        next_tick = self._loop.time()
        while True:
            next_tick += dt
            delay = next_tick - self._loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            elif delay < -0.25:
                next_tick = self._loop.time()  # far behind: tick on from now
            now = self.now_s()
            elapsed = now - ap.time_s
            if elapsed > MAX_CATCH_UP_S:
                # A pause this long is a debugger or a suspended process: the time
                # is dropped (the vehicle stood still through it), but the clock
                # jumps so that vehicle time stays the wall clock's.
                ap.pause(elapsed - dt)
                elapsed = dt
            # A late tick (a busy or paused host) is made up in steps of at most
            # MAX_STEP_S, so that vehicle time keeps pace with the wall clock that
            # the autopilot's clients and timeouts run on.
            steps = max(1, math.ceil(elapsed / MAX_STEP_S))
            step_dt = max(elapsed / steps, 1e-4)
            for _ in range(steps):
                command = ap.tick(self.truth, step_dt)
                self.truth = step(self.truth, command, step_dt, ap.limits())
                self.error = self._error_model.step(self.truth, step_dt)
            if truth_log is not None:
                truth_log.record(now, self.truth, self.error, ap.mode.name, ap.armed)
            self.services.flush_texts()
            self.services.send_telemetry()
