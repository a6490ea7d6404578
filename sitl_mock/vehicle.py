"""The simulated autopilot: modes, commands, offboard rules, telemetry, parameters.

:class:`MockVehicle` owns the simulation and its links. Everything in it runs
on one event loop (the vehicle's own), so the autopilot logic needs no locks;
other threads read the immutable snapshots it publishes (``truth``,
``snapshot``) and swap the fault plan or the error model whole.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections import deque
from collections.abc import Awaitable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.core.camera_model import CameraModel
from companion.core.sitemap import load_world
from sitl_mock import telemetry as tm
from sitl_mock.camera_server import CameraServer, CameraServerConfig
from sitl_mock.drift import Placement, VisualDrift
from sitl_mock.dynamics import (
    KinematicLimits,
    MotionCommand,
    Vec3,
    VehicleState,
    _vec,
    step,
    velocity_toward,
    yawspeed_toward,
)
from sitl_mock.estimation import (
    EstimateError,
    EstimationErrorModel,
    TruthLog,
    ZeroError,
)
from sitl_mock.faults import FaultPlan, TimeWindow, close_windows
from sitl_mock.links import Channel, Link, LinkSpec
from sitl_mock.modes import Behaviour, Flavour, Mode, decode_do_set_mode, mode_by_custom, mode_for
from sitl_mock.params import ParamStore

log = logging.getLogger(__name__)

MAV_RESULT_ACCEPTED = int(mavlink.MAV_RESULT_ACCEPTED)
MAV_RESULT_TEMPORARILY_REJECTED = int(mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
MAV_RESULT_DENIED = int(mavlink.MAV_RESULT_DENIED)
MAV_RESULT_UNSUPPORTED = int(mavlink.MAV_RESULT_UNSUPPORTED)
MAV_RESULT_FAILED = int(mavlink.MAV_RESULT_FAILED)

MAX_STEP_S = 0.05  # longest physics step: the kinematics stay smooth below it
MAX_CATCH_UP_S = 2.0  # a late tick makes up at most this much time
FORCE_MAGIC = 21196  # param2 of ARM_DISARM that forces it, per the MAVLink spec

# SET_POSITION_TARGET_LOCAL_NED type_mask bits (MAVLink POSITION_TARGET_TYPEMASK).
_IGNORE_POS = 0b111
_IGNORE_VEL = 0b111 << 3
_IGNORE_YAW = 1 << 10
_IGNORE_YAW_RATE = 1 << 11

# What PX4's COM_OBL_RC_ACT values do when offboard setpoints stop.
_PX4_OFFBOARD_LOSS_ACTIONS = {
    0: Behaviour.POSITION,
    1: Behaviour.ALTITUDE,
    2: Behaviour.MANUAL,
    3: Behaviour.RETURN,
    4: Behaviour.LAND,
    5: Behaviour.HOLD,
}
_PX4_TERMINATE, _PX4_DISARM = 6, 7


@dataclass(frozen=True)
class VehicleConfig:
    """Static configuration of one mock vehicle.

    Attributes:
        flavour: PX4 or ArduPilot copter.
        links: MAVLink links to serve (at least one).
        home_lat_deg, home_lon_deg, home_alt_m: home (and origin of NED), AMSL metres.
        physics_rate_hz: simulation step rate.
        estimator_ready_s: seconds after start until the position estimate is
            valid; arming is refused before.
        offboard_stream_min_s: PX4 only: how long setpoints must have streamed
            at more than 2 Hz before OFFBOARD is accepted.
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
    estimator_ready_s: float = 2.0
    offboard_stream_min_s: float = 1.0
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
        if self.estimator_ready_s < 0 or self.offboard_stream_min_s < 0:
            raise ValueError("VehicleConfig: estimator_ready_s/offboard_stream_min_s must be >= 0")
        if not 1 <= self.system_id <= 255 or not 1 <= self.component_id <= 255:
            raise ValueError("VehicleConfig.system_id/component_id: must be 1..255")
        if not 1 <= self.battery_cells <= 10:
            raise ValueError(f"VehicleConfig.battery_cells: 1..10, got {self.battery_cells}")
        if self.world is None and (self.camera is not None or self.world_home_ne_m is not None):
            raise ValueError("VehicleConfig.camera/world_home_ne_m: need a world")


@dataclass(frozen=True)
class Setpoint:
    """One SET_POSITION_TARGET_LOCAL_NED, resolved to NED at the time it arrived.

    None fields were masked out by type_mask.
    """

    received_s: float
    position_ned_m: Vec3 | None
    velocity_ned_m_s: Vec3 | None
    yaw_rad: float | None
    yawspeed_rad_s: float | None


def _int(value: float, default: int = 0) -> int:
    """A command parameter as an int; NaN (MAVLink's "unused") gives ``default``."""
    return int(value) if math.isfinite(value) else default


def _rotate_yaw(body: Sequence[float], yaw_rad: float) -> Vec3:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    x, y, z = body
    return _vec((c * x - s * y, s * x + c * y, z))


def decode_setpoint(msg: Any, now_s: float, state: VehicleState) -> Setpoint | None:
    """Resolve a SET_POSITION_TARGET_LOCAL_NED as the MAVLink spec defines its frames.

    Returns None for frames the mock does not fly (it then ignores the message,
    as PX4 does for unsupported frames).
    """
    frame, mask = int(msg.coordinate_frame), int(msg.type_mask)
    pos = None if mask & _IGNORE_POS == _IGNORE_POS else (msg.x, msg.y, msg.z)
    vel = None if mask & _IGNORE_VEL == _IGNORE_VEL else (msg.vx, msg.vy, msg.vz)
    yaw = state.yaw_rad
    here = state.position_ned_m
    if frame == mavlink.MAV_FRAME_LOCAL_NED:
        p = _vec(pos) if pos else None
        v = _vec(vel) if vel else None
    elif frame == mavlink.MAV_FRAME_LOCAL_OFFSET_NED:
        p = here + _vec(pos) if pos else None
        v = _vec(vel) if vel else None
    elif frame == mavlink.MAV_FRAME_BODY_NED:
        # Deprecated frame: positions as LOCAL_NED, velocities in the body's heading frame.
        p = _vec(pos) if pos else None
        v = _rotate_yaw(vel, yaw) if vel else None
    elif frame in (mavlink.MAV_FRAME_BODY_OFFSET_NED, mavlink.MAV_FRAME_BODY_FRD):
        p = here + _rotate_yaw(pos, yaw) if pos else None
        v = _rotate_yaw(vel, yaw) if vel else None
    else:
        return None
    yaw_target = None if mask & _IGNORE_YAW else float(msg.yaw)
    rate_target = None if mask & _IGNORE_YAW_RATE else float(msg.yaw_rate)
    if frame in (mavlink.MAV_FRAME_BODY_OFFSET_NED, mavlink.MAV_FRAME_BODY_FRD) and (
        yaw_target is not None
    ):
        yaw_target = yaw + yaw_target
    values = [x for x in (p, v) if x is not None]
    if any(not np.all(np.isfinite(x)) for x in values):
        return None
    if yaw_target is not None and not math.isfinite(yaw_target):
        yaw_target = None
    if rate_target is not None and not math.isfinite(rate_target):
        rate_target = None
    return Setpoint(now_s, p, v, yaw_target, rate_target)


class MockVehicle:
    """A simulated multicopter autopilot serving MAVLink 2 on its links.

    Use :meth:`run` with an awaitable that completes when the vehicle should
    stop; it returns after every link is closed.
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
        self.params = ParamStore(config.flavour, config.param_overrides)
        self._faults = config.faults
        if error_model is None and self.placement is not None and config.drift:
            error_model = VisualDrift(
                self.placement,
                config.camera.camera if config.camera else CameraModel(),
                seed=config.drift_seed,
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
        self._channels: list[Channel] = []
        self._links = [
            Link(spec, self, config.system_id, config.component_id, config.faults.seed + i)
            for i, spec in enumerate(config.links)
        ]
        self._loop: asyncio.AbstractEventLoop | None = None
        self._t0 = 0.0
        self._t_s = 0.0
        self.truth = VehicleState()
        self.error = EstimateError()
        self.armed = False
        self.mode: Mode = mode_for(config.flavour, Behaviour.POSITION)
        self._mode_entered_s = 0.0
        self._estimate_ready = False
        self._setpoint: Setpoint | None = None
        self._setpoint_times: deque[float] = deque(maxlen=64)
        self._hold_point: Vec3 | None = None
        self._hold_yaw: float | None = None
        self._takeoff_alt_m: float | None = None
        self._return_phase = "climb"
        self._armed_at_s = 0.0
        self._flew_since_arming = False
        self._landed_since_s: float | None = None
        self._battery_consumed_mah = 0.0
        self._statustext_log: deque[str] = deque(maxlen=200)
        self._terminated = False
        self.ready = asyncio.Event()

    # ------------------------------------------------------------------ sink API
    def faults(self) -> FaultPlan:
        """The fault plan in force."""
        return self._faults

    def now_s(self) -> float:
        """Vehicle time: seconds since :meth:`run` started."""
        if self._loop is None:
            return 0.0
        return self._loop.time() - self._t0

    def channel_opened(self, channel: Channel) -> None:
        for msg_id, hz in tm.DEFAULT_RATES_HZ.items():
            channel.intervals_s[msg_id] = 1.0 / hz
            channel.next_due_s[msg_id] = 0.0
        self._channels.append(channel)
        log.info("channel open: %s", channel.name)

    def channel_closed(self, channel: Channel) -> None:
        with contextlib.suppress(ValueError):
            self._channels.remove(channel)
        log.info("channel closed: %s", channel.name)

    # ------------------------------------------------------------ control API
    def set_faults(self, plan: FaultPlan) -> None:
        """Replace the fault plan (thread-safe: one reference swap)."""
        self._faults = plan

    def set_error_model(self, model: EstimationErrorModel) -> None:
        """Replace the estimation-error model from the next tick on."""
        self._error_model = model

    def stop_heartbeats(self, duration_s: float = math.inf) -> None:
        now = self.now_s()
        windows = (*self._faults.heartbeat_outages, TimeWindow(now, now + duration_s))
        self.set_faults(replace(self._faults, heartbeat_outages=windows))

    def resume_heartbeats(self) -> None:
        windows = close_windows(self._faults.heartbeat_outages, self.now_s())
        self.set_faults(replace(self._faults, heartbeat_outages=windows))

    def cut_links(self, duration_s: float = math.inf) -> None:
        now = self.now_s()
        windows = (*self._faults.link_cuts, TimeWindow(now, now + duration_s))
        self.set_faults(replace(self._faults, link_cuts=windows))

    def restore_links(self) -> None:
        self.set_faults(
            replace(self._faults, link_cuts=close_windows(self._faults.link_cuts, self.now_s()))
        )

    @property
    def bound_ports(self) -> list[int | None]:
        """Ports the links bound (None for links that bind none, e.g. udpout)."""
        return [link.bound_port for link in self._links]

    @property
    def statustexts(self) -> list[str]:
        """STATUSTEXT messages sent so far (newest last, at most 200)."""
        return list(self._statustext_log)

    # ------------------------------------------------------------------- run
    async def run(self, shutdown: Awaitable[object]) -> None:
        """Serve the links and fly until ``shutdown`` completes."""
        self._loop = asyncio.get_running_loop()
        self._t0 = self._loop.time()
        truth_log = (
            TruthLog(self.config.truth_log, self.config.truth_log_interval_s)
            if (self.config.truth_log)
            else None
        )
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

    async def _physics(self, truth_log: TruthLog | None) -> None:
        assert self._loop is not None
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
            elapsed = now - self._t_s
            if elapsed > MAX_CATCH_UP_S:
                # A pause this long is a debugger or a suspended process: the time is dropped.
                self._t_s = now - dt
                elapsed = dt
            # A late tick (a busy or paused host) is made up in steps of at most
            # MAX_STEP_S, so that vehicle time keeps pace with the wall clock that
            # the autopilot's clients and timeouts run on.
            steps = max(1, math.ceil(elapsed / MAX_STEP_S))
            step_dt = max(elapsed / steps, 1e-4)
            for _ in range(steps):
                self._t_s += step_dt
                self._tick(step_dt)
                self.error = self._error_model.step(self.truth, step_dt)
            self._t_s = max(self._t_s, now)
            if truth_log is not None:
                truth_log.record(now, self.truth, self.error, self.mode.name, self.armed)
            self._send_telemetry()

    # --------------------------------------------------------------- physics
    def _tick(self, dt: float) -> None:
        if not self._estimate_ready and self._t_s >= self.config.estimator_ready_s:
            self._estimate_ready = True
            self._statustext(mavlink.MAV_SEVERITY_INFO, "EKF: position estimate ready")
        self._check_offboard_loss()
        command = self._control()
        was_on_ground = self.truth.on_ground
        self.truth = step(self.truth, command, dt, self._limits())
        if not self.truth.on_ground:
            self._flew_since_arming = True
        if self.truth.on_ground and not was_on_ground:
            self._landed_since_s = self._t_s
            if command.free_fall:
                self._statustext(mavlink.MAV_SEVERITY_CRITICAL, "Vehicle hit the ground")
        elif not self.truth.on_ground:
            self._landed_since_s = None
        self._battery(dt)
        self._auto_disarm()

    def _limits(self) -> KinematicLimits:
        p = self.params
        if self.flavour is Flavour.PX4:
            return replace(
                self.config.limits,
                max_speed_xy_m_s=p.get("MPC_XY_VEL_MAX"),
                max_up_m_s=p.get("MPC_Z_VEL_MAX_UP"),
                max_down_m_s=p.get("MPC_Z_VEL_MAX_DN"),
                accel_xy_m_s2=p.get("MPC_ACC_HOR"),
                accel_up_m_s2=p.get("MPC_ACC_UP_MAX"),
                accel_down_m_s2=p.get("MPC_ACC_DOWN_MAX"),
                jerk_m_s3=p.get("MPC_JERK_MAX"),
                yawspeed_max_rad_s=math.radians(p.get("MPC_YAWRAUTO_MAX")),
            )
        return replace(
            self.config.limits,
            max_speed_xy_m_s=max(p.get("WPNAV_SPEED") / 100.0, 0.2),
            max_up_m_s=max(p.get("WPNAV_SPEED_UP") / 100.0, 0.1),
            max_down_m_s=max(p.get("WPNAV_SPEED_DN") / 100.0, 0.1),
            accel_xy_m_s2=max(p.get("WPNAV_ACCEL") / 100.0, 0.5),
        )

    def _battery(self, dt: float) -> None:
        current = self._current_a()
        self._battery_consumed_mah += current * dt / 3.6

    def _current_a(self) -> float:
        if not self.armed:
            return 0.4
        return (
            4.0
            if self.truth.on_ground
            else 16.0 + 1.5 * float(np.linalg.norm(self.truth.velocity_ned_m_s))
        )

    def _capacity_mah(self) -> float:
        name = "BAT1_CAPACITY" if self.flavour is Flavour.PX4 else "BATT_CAPACITY"
        return max(self.params.get(name), 1.0)

    def _remaining_fraction(self) -> float:
        return max(0.0, 1.0 - self._battery_consumed_mah / self._capacity_mah())

    def _battery_voltage_v(self) -> float:
        # A LiPo's resting curve, roughly linear between 4.2 and 3.5 V a cell,
        # with sag under load from an internal resistance of about 15 mOhm a cell.
        per_cell = 3.5 + 0.7 * self._remaining_fraction() - 0.015 * self._current_a() / 4.0
        return per_cell * self.config.battery_cells

    def _auto_disarm(self) -> None:
        if not (self.armed and self.truth.on_ground and self._landed_since_s is not None):
            if self.armed and self.truth.on_ground and not self._flew_since_arming:
                limit = (
                    self.params.get("COM_DISARM_PRFLT")
                    if self.flavour is Flavour.PX4
                    else self.params.get("DISARM_DELAY")
                )
                if limit > 0 and self._t_s - self._armed_at_s > limit:
                    self._disarm("Disarmed: no takeoff after arming")
            return
        if not self._flew_since_arming:
            return
        if self.flavour is Flavour.PX4:
            limit = self.params.get("COM_DISARM_LAND")
        else:
            limit = (
                1.0 if self.mode.behaviour is Behaviour.LAND else self.params.get("DISARM_DELAY")
            )
        if limit > 0 and self._t_s - self._landed_since_s > limit:
            self._disarm("Landing detected, disarmed")

    def _disarm(self, reason: str) -> None:
        self.armed = False
        self._setpoint = None
        self._statustext(mavlink.MAV_SEVERITY_INFO, reason)
        if self.mode.behaviour in (Behaviour.LAND, Behaviour.RETURN, Behaviour.TAKEOFF):
            self._set_mode(mode_for(self.flavour, Behaviour.HOLD))

    def _landed_state(self) -> int:
        if self.truth.on_ground:
            return int(mavlink.MAV_LANDED_STATE_ON_GROUND)
        behaviour = self.mode.behaviour
        if behaviour is Behaviour.TAKEOFF or (
            self._takeoff_alt_m is not None and behaviour is Behaviour.OFFBOARD
        ):
            return int(mavlink.MAV_LANDED_STATE_TAKEOFF)
        if behaviour is Behaviour.LAND or (
            behaviour is Behaviour.RETURN and self._return_phase == "land"
        ):
            return int(mavlink.MAV_LANDED_STATE_LANDING)
        return int(mavlink.MAV_LANDED_STATE_IN_AIR)

    # ------------------------------------------------------------ controller
    def _hold(self) -> MotionCommand:
        s = self.truth
        if s.on_ground:
            return MotionCommand()
        if self._hold_point is None:
            if float(np.linalg.norm(s.velocity_ned_m_s)) > 0.3:
                return MotionCommand(_vec((0.0, 0.0, 0.0)))
            self._hold_point = s.position_ned_m
        limits = self._limits()
        return MotionCommand(velocity_toward(s.position_ned_m, self._hold_point, limits))

    def _control(self) -> MotionCommand:
        s = self.truth
        if not self.armed:
            return MotionCommand(free_fall=not s.on_ground)
        behaviour = self.mode.behaviour
        if behaviour in (Behaviour.POSITION, Behaviour.HOLD, Behaviour.BRAKE):
            return self._hold()
        if behaviour in (Behaviour.MANUAL, Behaviour.ALTITUDE):
            if s.on_ground:
                return MotionCommand()
            if self._hold_point is None:
                self._hold_point = s.position_ned_m
            v = _vec((0.0, 0.0, 1.0 * (self._hold_point[2] - s.position_ned_m[2])))
            return MotionCommand(v)
        if behaviour is Behaviour.TAKEOFF:
            return self._takeoff_control(then_hold=True)
        if behaviour is Behaviour.LAND:
            return self._land_control()
        if behaviour is Behaviour.RETURN:
            return self._return_control()
        return self._offboard_control()

    def _takeoff_control(self, then_hold: bool) -> MotionCommand:
        s = self.truth
        target_alt = self._takeoff_alt_m if self._takeoff_alt_m is not None else 2.5
        if self.flavour is Flavour.PX4:
            speed = self.params.get("MPC_TKO_SPEED")
        else:
            speed = self.params.get("PILOT_SPEED_UP") / 100.0
        error = target_alt - s.altitude_m
        if abs(error) < 0.15 and abs(float(s.velocity_ned_m_s[2])) < 0.3:
            self._takeoff_alt_m = None
            self._hold_point = s.position_ned_m
            self._statustext(mavlink.MAV_SEVERITY_INFO, "Takeoff complete")
            if then_hold:
                self._set_mode(mode_for(self.flavour, Behaviour.HOLD), keep_hold=True)
            return self._hold()
        if self._hold_point is None:
            self._hold_point = s.position_ned_m
        vz = -min(speed, max(-speed, 1.2 * error))
        xy = velocity_toward(s.position_ned_m, self._hold_point, self._limits())
        return MotionCommand(_vec((xy[0], xy[1], vz)))

    def _land_speed_m_s(self) -> float:
        if self.flavour is Flavour.PX4:
            return self.params.get("MPC_LAND_SPEED")
        return self.params.get("LAND_SPEED") / 100.0

    def _land_control(self) -> MotionCommand:
        s = self.truth
        if s.on_ground:
            return MotionCommand(_vec((0.0, 0.0, 0.5)))
        if self._hold_point is None:
            if float(np.linalg.norm(s.velocity_ned_m_s[:2])) > 0.5:
                return MotionCommand(_vec((0.0, 0.0, 0.0)))
            self._hold_point = s.position_ned_m
        xy = velocity_toward(s.position_ned_m, self._hold_point, self._limits())
        return MotionCommand(_vec((xy[0], xy[1], self._land_speed_m_s())))

    def _return_control(self) -> MotionCommand:
        s = self.truth
        limits = self._limits()
        if self.flavour is Flavour.PX4:
            rtl_alt = self.params.get("RTL_RETURN_ALT")
            cruise = self.params.get("MPC_XY_CRUISE")
        else:
            rtl_alt = self.params.get("RTL_ALT") / 100.0
            rtl_speed = self.params.get("RTL_SPEED") / 100.0
            cruise = rtl_speed if rtl_speed > 0 else self.params.get("WPNAV_SPEED") / 100.0
        home_xy = math.hypot(float(s.position_ned_m[0]), float(s.position_ned_m[1]))
        if self._return_phase == "climb":
            if s.altitude_m >= rtl_alt - 0.3 or home_xy < 2.0:
                self._return_phase = "fly"
            else:
                return MotionCommand(_vec((0.0, 0.0, -limits.max_up_m_s)))
        if self._return_phase == "fly":
            alt = max(s.altitude_m, rtl_alt) if home_xy >= 2.0 else s.altitude_m
            target = _vec((0.0, 0.0, -alt))
            if home_xy < 0.5 and float(np.linalg.norm(s.velocity_ned_m_s)) < 0.5:
                self._return_phase = "land"
                self._hold_point = _vec((0.0, 0.0, 0.0))
            else:
                v = velocity_toward(s.position_ned_m, target, limits, cruise_m_s=cruise)
                return MotionCommand(v)
        xy = velocity_toward(s.position_ned_m, _vec((0.0, 0.0, s.position_ned_m[2])), limits)
        return MotionCommand(_vec((xy[0], xy[1], self._land_speed_m_s())))

    def _offboard_control(self) -> MotionCommand:
        s = self.truth
        limits = self._limits()
        sp = self._setpoint
        velocity_only = sp is not None and sp.position_ned_m is None
        if self.flavour is Flavour.ARDUPILOT and sp is not None and velocity_only:  # noqa: SIM102
            if self._t_s - sp.received_s > self.params.get("GUID_TIMEOUT"):
                # ArduPilot stops when velocity commands stop and holds where it stopped.
                self._setpoint = None
                self._hold_point = None
                sp = None
        if sp is None:
            if self._takeoff_alt_m is not None:
                return self._takeoff_control(then_hold=False)
            return self._hold()
        self._takeoff_alt_m = None
        velocity = np.zeros(3)
        if sp.position_ned_m is not None:
            velocity = np.array(velocity_toward(s.position_ned_m, sp.position_ned_m, limits))
        if sp.velocity_ned_m_s is not None:
            velocity = velocity + sp.velocity_ned_m_s
        if s.on_ground and velocity[2] >= 0.0:
            velocity = np.zeros(3)
        if sp.yaw_rad is not None:
            yawspeed = yawspeed_toward(s.yaw_rad, sp.yaw_rad)
        elif sp.yawspeed_rad_s is not None:
            yawspeed = sp.yawspeed_rad_s
        else:
            if self._hold_yaw is None:
                self._hold_yaw = s.yaw_rad
            yawspeed = yawspeed_toward(s.yaw_rad, self._hold_yaw)
        return MotionCommand(_vec(velocity), yawspeed)

    def _check_offboard_loss(self) -> None:
        if self.flavour is not Flavour.PX4 or self.mode.behaviour is not Behaviour.OFFBOARD:
            return
        last = self._setpoint_times[-1] if self._setpoint_times else self._mode_entered_s
        if self._t_s - last <= self.params.get("COM_OF_LOSS_T"):
            return
        action = int(self.params.get("COM_OBL_RC_ACT"))
        self._statustext(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe: offboard signal lost")
        self._setpoint = None
        if action in (_PX4_TERMINATE, _PX4_DISARM):
            self._terminated = action == _PX4_TERMINATE
            self.armed = False
            self._set_mode(mode_for(self.flavour, Behaviour.POSITION))
            self._statustext(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe: motors off")
            return
        behaviour = _PX4_OFFBOARD_LOSS_ACTIONS.get(action, Behaviour.POSITION)
        self._set_mode(mode_for(self.flavour, behaviour))

    # ---------------------------------------------------------------- modes
    def _set_mode(self, mode: Mode, keep_hold: bool = False) -> None:
        if mode != self.mode:
            log.info("mode %s -> %s", self.mode.name, mode.name)
        self.mode = mode
        self._mode_entered_s = self._t_s
        if not keep_hold:
            self._hold_point = None
        self._hold_yaw = None
        if mode.behaviour is Behaviour.RETURN:
            self._return_phase = "climb"
        if mode.behaviour is not Behaviour.OFFBOARD:
            self._setpoint = None

    def _offboard_stream_ok(self) -> bool:
        """PX4's rule: setpoints at more than 2 Hz for the last offboard_stream_min_s."""
        times = list(self._setpoint_times)
        if not times or self._t_s - times[-1] > 0.5:
            return False
        start = times[-1]
        for earlier in reversed(times[:-1]):
            if start - earlier > 0.5:
                break
            start = earlier
        return times[-1] - start >= self.config.offboard_stream_min_s - 1e-6

    def _request_mode(self, mode: Mode | None) -> int:
        if mode is None:
            return MAV_RESULT_DENIED
        if mode.behaviour is Behaviour.OFFBOARD:
            if not self._estimate_ready:
                return MAV_RESULT_TEMPORARILY_REJECTED
            if self.flavour is Flavour.PX4 and not self._offboard_stream_ok():
                self._statustext(
                    mavlink.MAV_SEVERITY_WARNING, "Switching to Offboard denied: no setpoints"
                )
                return MAV_RESULT_TEMPORARILY_REJECTED
        if mode.behaviour is Behaviour.TAKEOFF and not self.armed:
            self._takeoff_alt_m = self.params.get("MIS_TAKEOFF_ALT")
        keep = self._setpoint if mode.behaviour is Behaviour.OFFBOARD else None
        self._set_mode(mode)
        self._setpoint = keep
        return MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------- messages
    def on_message(self, channel: Channel, msg: Any) -> None:
        kind = msg.get_type()
        if hasattr(msg, "target_system") and msg.target_system not in (0, self.config.system_id):
            return
        if (
            hasattr(msg, "target_component")
            and msg.target_component
            not in (
                0,
                self.config.component_id,
            )
            and kind not in ("PING",)
        ):
            return
        handler = getattr(self, f"_on_{kind.lower()}", None)
        if handler is None:
            return
        try:
            handler(channel, msg)
        except Exception:
            # A message the mock cannot handle must not take the link down with it.
            log.exception("%s: handling %s failed", channel.name, kind)

    def _ack(self, channel: Channel, msg: Any, command: int, result: int) -> None:
        channel.send(
            channel.mav.command_ack_encode(
                command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def _on_command_long(self, channel: Channel, msg: Any) -> None:
        params = (
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.param5,
            msg.param6,
            msg.param7,
        )
        self._command(channel, msg, int(msg.command), params)

    def _on_command_int(self, channel: Channel, msg: Any) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7, msg.z)
        self._command(channel, msg, int(msg.command), params)

    def _command(self, channel: Channel, msg: Any, command: int, p: tuple[float, ...]) -> None:
        plan = self._faults
        if command in plan.ignored_commands:
            return
        if command in plan.refused_commands:
            self._ack(channel, msg, command, MAV_RESULT_DENIED)
            return
        result = self._execute(channel, command, p)
        self._ack(channel, msg, command, result)

    def _execute(self, channel: Channel, command: int, p: tuple[float, ...]) -> int:
        c = mavlink
        if command == c.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(p[0] >= 0.5, _int(p[1]) == FORCE_MAGIC)
        if command == c.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff(p[6])
        if command == c.MAV_CMD_NAV_LAND:
            return self._request_mode(mode_for(self.flavour, Behaviour.LAND))
        if command == c.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self._request_mode(mode_for(self.flavour, Behaviour.RETURN))
        if command == c.MAV_CMD_DO_SET_MODE:
            return self._request_mode(decode_do_set_mode(self.flavour, _int(p[1]), _int(p[2])))
        if command == c.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(channel, _int(p[0], -1), p[1] if math.isfinite(p[1]) else 0.0)
        if command == c.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = _int(p[0], -1)
            interval = channel.intervals_s.get(msg_id)
            us = -1 if interval is None or math.isinf(interval) else int(interval * 1e6)
            channel.send(channel.mav.message_interval_encode(max(msg_id, 0), us))
            return MAV_RESULT_ACCEPTED
        if command == c.MAV_CMD_REQUEST_MESSAGE:
            return self._send_once(channel, _int(p[0], -1))
        if command == c.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self._send_once(channel, tm.MSG_AUTOPILOT_VERSION)
        if command == c.MAV_CMD_GET_HOME_POSITION:
            return self._send_once(channel, tm.MSG_HOME_POSITION)
        return MAV_RESULT_UNSUPPORTED

    def _arm_disarm(self, arm: bool, force: bool) -> int:
        if arm:
            if self.armed:
                return MAV_RESULT_ACCEPTED
            if not self._estimate_ready and not force:
                text = (
                    "Arming denied: position estimate not ready"
                    if self.flavour is Flavour.PX4
                    else "PreArm: Need Position Estimate"
                )
                self._statustext(mavlink.MAV_SEVERITY_CRITICAL, text)
                return MAV_RESULT_TEMPORARILY_REJECTED
            if self._remaining_fraction() < 0.1 and not force:
                self._statustext(mavlink.MAV_SEVERITY_CRITICAL, "Arming denied: battery low")
                return MAV_RESULT_DENIED
            if self.mode.behaviour in (Behaviour.LAND, Behaviour.RETURN):
                return MAV_RESULT_DENIED
            self.armed = True
            self._terminated = False
            self._armed_at_s = self._t_s
            self._flew_since_arming = False
            self._landed_since_s = None
            self._statustext(mavlink.MAV_SEVERITY_INFO, "Armed")
            return MAV_RESULT_ACCEPTED
        if not self.armed:
            return MAV_RESULT_ACCEPTED
        if not self.truth.on_ground and not force:
            self._statustext(mavlink.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return MAV_RESULT_DENIED
        self._disarm("Disarmed by command")
        return MAV_RESULT_ACCEPTED

    def _takeoff(self, param7: float) -> int:
        if not self.armed:
            self._statustext(mavlink.MAV_SEVERITY_WARNING, "Takeoff denied: disarmed")
            return MAV_RESULT_TEMPORARILY_REJECTED
        if self.flavour is Flavour.PX4:
            alt = self.params.get("MIS_TAKEOFF_ALT")
            if math.isfinite(param7):
                alt = param7 - self.config.home_alt_m  # PX4 takes an AMSL altitude
            if alt <= 0.5:
                return MAV_RESULT_DENIED
            self._set_mode(mode_for(self.flavour, Behaviour.TAKEOFF))
            self._takeoff_alt_m = alt
            return MAV_RESULT_ACCEPTED
        if self.mode.behaviour is not Behaviour.OFFBOARD:
            self._statustext(mavlink.MAV_SEVERITY_WARNING, "Takeoff denied: mode not GUIDED")
            return MAV_RESULT_DENIED
        if not math.isfinite(param7) or param7 <= 0.5:
            return MAV_RESULT_DENIED
        self._takeoff_alt_m = param7
        self._setpoint = None
        self._hold_point = None
        return MAV_RESULT_ACCEPTED

    def _set_interval(self, channel: Channel, msg_id: int, interval_us: float) -> int:
        if msg_id not in tm.BUILDERS:
            return MAV_RESULT_DENIED
        if interval_us < 0:
            channel.intervals_s[msg_id] = math.inf
        elif interval_us == 0:
            channel.intervals_s[msg_id] = 1.0 / tm.DEFAULT_RATES_HZ[msg_id]
        else:
            channel.intervals_s[msg_id] = max(interval_us * 1e-6, 0.005)
        channel.next_due_s[msg_id] = self._t_s
        return MAV_RESULT_ACCEPTED

    def _send_once(self, channel: Channel, msg_id: int) -> int:
        if msg_id == tm.MSG_AUTOPILOT_VERSION:
            channel.send(tm.autopilot_version(channel.mav, self.flavour, self.config.system_id))
            return MAV_RESULT_ACCEPTED
        builder = tm.BUILDERS.get(msg_id)
        if builder is None:
            return MAV_RESULT_DENIED
        channel.send(builder(channel.mav, self.snapshot()))
        return MAV_RESULT_ACCEPTED

    def _on_set_mode(self, channel: Channel, msg: Any) -> None:
        result = self._request_mode(mode_by_custom(self.flavour, int(msg.custom_mode)))
        # ArduPilot answers SET_MODE with a COMMAND_ACK carrying the message id.
        self._ack(channel, msg, int(mavlink.MAVLINK_MSG_ID_SET_MODE), result)

    def _on_set_position_target_local_ned(self, channel: Channel, msg: Any) -> None:
        sp = decode_setpoint(msg, self._t_s, self.truth)
        if sp is None:
            return
        self._setpoint_times.append(self._t_s)
        if self.mode.behaviour is Behaviour.OFFBOARD or self.flavour is Flavour.PX4:
            # PX4 keeps the latest setpoint while not yet in OFFBOARD; it is flown
            # from the moment the mode is entered.
            self._setpoint = sp
            if sp.yaw_rad is not None or sp.yawspeed_rad_s is not None:
                # Yaw is commanded: the heading to hold is latched again once it stops.
                self._hold_yaw = None

    def _on_request_data_stream(self, channel: Channel, msg: Any) -> None:
        group = tm.DATA_STREAM_GROUPS.get(int(msg.req_stream_id), ())
        for msg_id in group:
            if msg.start_stop == 0 or msg.req_message_rate == 0:
                channel.intervals_s[msg_id] = math.inf
            else:
                channel.intervals_s[msg_id] = 1.0 / float(msg.req_message_rate)
            channel.next_due_s[msg_id] = self._t_s

    def _on_ping(self, channel: Channel, msg: Any) -> None:
        if msg.target_system == 0 and msg.target_component == 0:
            channel.send(
                channel.mav.ping_encode(
                    msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                )
            )

    def _on_timesync(self, channel: Channel, msg: Any) -> None:
        if msg.tc1 == 0:
            channel.send(channel.mav.timesync_encode(int(self._t_s * 1e9), msg.ts1))

    # ---------------------------------------------------------------- params
    def _param_value(self, channel: Channel, index: int) -> None:
        spec = self.params.spec(index)
        channel.send(
            channel.mav.param_value_encode(
                spec.name.encode(),
                self.params.encode(index),
                spec.param_type,
                len(self.params),
                index,
            )
        )

    def _on_param_request_list(self, channel: Channel, msg: Any) -> None:
        for index in range(len(self.params)):
            self._param_value(channel, index)

    def _on_param_request_read(self, channel: Channel, msg: Any) -> None:
        index: int | None = int(msg.param_index)
        if index is None or index < 0:
            index = self.params.index_of(str(msg.param_id).rstrip("\x00"))
        if index is None or index >= len(self.params):
            return  # real autopilots stay silent; the client times out
        self._param_value(channel, index)

    def _on_param_set(self, channel: Channel, msg: Any) -> None:
        name = str(msg.param_id).rstrip("\x00")
        index = self.params.index_of(name)
        if index is None:
            self._statustext(mavlink.MAV_SEVERITY_WARNING, f"Unknown parameter {name}")
            return
        try:
            self.params.set(name, self.params.decode(index, float(msg.param_value)))
        except ValueError as exc:
            self._statustext(mavlink.MAV_SEVERITY_WARNING, str(exc)[:50])
        for ch in list(self._channels):
            self._param_value(ch, index)

    # --------------------------------------------------------------- mission
    def _on_mission_request_list(self, channel: Channel, msg: Any) -> None:
        channel.send(
            channel.mav.mission_count_encode(
                msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0)
            )
        )

    def _on_mission_clear_all(self, channel: Channel, msg: Any) -> None:
        channel.send(
            channel.mav.mission_ack_encode(
                msg.get_srcSystem(),
                msg.get_srcComponent(),
                mavlink.MAV_MISSION_ACCEPTED,
                getattr(msg, "mission_type", 0),
            )
        )

    def _on_mission_count(self, channel: Channel, msg: Any) -> None:
        # Missions are the companion's business; the mock does not fly them.
        result = mavlink.MAV_MISSION_ACCEPTED if msg.count == 0 else mavlink.MAV_MISSION_UNSUPPORTED
        channel.send(
            channel.mav.mission_ack_encode(
                msg.get_srcSystem(),
                msg.get_srcComponent(),
                result,
                getattr(msg, "mission_type", 0),
            )
        )

    # ------------------------------------------------------------- telemetry
    def snapshot(self) -> tm.Snapshot:
        """An immutable view of the vehicle for telemetry and for tests."""
        return tm.Snapshot(
            flavour=self.flavour,
            time_s=self._t_s,
            truth=self.truth,
            error=self.error,
            mode=self.mode,
            armed=self.armed,
            estimate_ready=self._estimate_ready,
            landed_state=self._landed_state(),
            battery_voltage_v=self._battery_voltage_v(),
            battery_current_a=self._current_a(),
            battery_consumed_mah=self._battery_consumed_mah,
            battery_remaining_pct=round(100 * self._remaining_fraction()),
            cells=self.config.battery_cells,
            home_lat_deg=self.config.home_lat_deg,
            home_lon_deg=self.config.home_lon_deg,
            home_alt_m=self.config.home_alt_m,
            drag_per_s=self.config.limits.drag_per_s,
        )

    def _send_telemetry(self) -> None:
        if not self._channels:
            return
        snap: tm.Snapshot | None = None
        heartbeat_stopped = self._faults.heartbeat_stopped(self._t_s)
        for channel in list(self._channels):
            for msg_id, interval in channel.intervals_s.items():
                due = channel.next_due_s.get(msg_id, 0.0)
                if self._t_s < due or math.isinf(interval):
                    continue
                # Keep the phase; skip missed slots rather than bursting.
                channel.next_due_s[msg_id] = max(due + interval, self._t_s)
                if msg_id == tm.MSG_HEARTBEAT and heartbeat_stopped:
                    continue
                snap = snap or self.snapshot()
                channel.send(tm.BUILDERS[msg_id](channel.mav, snap))

    def _statustext(self, severity: int, text: str) -> None:
        self._statustext_log.append(text)
        log.info("STATUSTEXT %s", text)
        for channel in list(self._channels):
            channel.send(channel.mav.statustext_encode(severity, text.encode()[:50]))
