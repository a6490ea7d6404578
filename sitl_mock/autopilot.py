"""The flight stack of the mock: modes, arming, per-mode control, failsafes, battery.

Pure: no sockets, no asyncio, no clock but the ``dt_s`` it is ticked with.
The runtime (:mod:`sitl_mock.vehicle`) calls :meth:`Autopilot.tick` with the
true state at every physics step and flies the :class:`MotionCommand` it
returns through :mod:`sitl_mock.dynamics`; the MAVLink services
(:mod:`sitl_mock.services`) call its request methods (:meth:`~Autopilot.arm_disarm`,
:meth:`~Autopilot.takeoff`, :meth:`~Autopilot.request_mode`, ...), which answer
with a MAV_RESULT, and drain the status texts it queues with
:meth:`~Autopilot.take_texts`.

Each flavour is exactly as strict as the real autopilot where the mock knows
what the real one does (see the README, "What the mock imitates"):

* PX4 accepts OFFBOARD as soon as the last setpoint is newer than
  ``COM_OF_LOSS_T`` (PX4's offboardCheck.cpp) and applies ``COM_OBL_RC_ACT``
  when setpoints stop for longer.
* ArduCopter boots in STABILIZE, refuses to arm (MAV_RESULT_FAILED,
  "Arm: ...") until its EKF has a position, accepts any mode while disarmed,
  answers FAILED without a text to a takeoff while disarmed or in a mode
  without user takeoff, and stops in GUIDED ``GUID_TIMEOUT`` after the last
  velocity setpoint.

Units: seconds, metres, NED with the origin at home on the ground.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.dynamics import (
    KinematicLimits,
    MotionCommand,
    Vec3,
    VehicleState,
    _vec,
    velocity_toward,
    yawspeed_toward,
)
from sitl_mock.modes import Behaviour, Flavour, Mode, mode_by_name, mode_for
from sitl_mock.params import ParamStore

MAV_RESULT_ACCEPTED = int(mavlink.MAV_RESULT_ACCEPTED)
MAV_RESULT_TEMPORARILY_REJECTED = int(mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
MAV_RESULT_DENIED = int(mavlink.MAV_RESULT_DENIED)
MAV_RESULT_UNSUPPORTED = int(mavlink.MAV_RESULT_UNSUPPORTED)
MAV_RESULT_FAILED = int(mavlink.MAV_RESULT_FAILED)

SEVERITY_CRITICAL = int(mavlink.MAV_SEVERITY_CRITICAL)
SEVERITY_WARNING = int(mavlink.MAV_SEVERITY_WARNING)
SEVERITY_INFO = int(mavlink.MAV_SEVERITY_INFO)

# Seconds from boot until the position estimate is valid when the configuration
# does not say. PX4 SITL is quick; a real ArduCopter's EKF uses GPS after 30-40 s.
DEFAULT_ESTIMATOR_READY_S: dict[Flavour, float] = {Flavour.PX4: 2.0, Flavour.ARDUPILOT: 35.0}

# ArduPilot repeats its failing pre-arm check this often while disarmed (AP_Arming).
ARDUPILOT_PREARM_PERIOD_S = 30.0
# ArduCopter's BRAKE hands over to LOITER after this long (ModeBrake's timeout).
ARDUPILOT_BRAKE_TO_LOITER_S = 2.5
# What ArduCopter reports while its EKF has no position (and so no home) yet.
ARDUPILOT_NOT_READY_REASON = "AHRS: waiting for home"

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

# ArduCopter modes that need a position estimate to be entered while armed
# (Mode::requires_GPS) and modes it refuses to arm in (Mode::allows_arming).
_NEEDS_POSITION = (
    Behaviour.POSITION,
    Behaviour.HOLD,
    Behaviour.BRAKE,
    Behaviour.RETURN,
    Behaviour.OFFBOARD,
)
_ARDUPILOT_NOT_ARMABLE = (Behaviour.LAND, Behaviour.RETURN, Behaviour.BRAKE)
# ArduCopter modes with a user takeoff (Mode::has_user_takeoff with navigation).
_ARDUPILOT_TAKEOFF_MODES = (Behaviour.OFFBOARD, Behaviour.POSITION)


def default_estimator_ready_s(flavour: Flavour) -> float:
    """The flavour's realistic time from boot to a valid position estimate, seconds."""
    return DEFAULT_ESTIMATOR_READY_S[flavour]


@dataclass(frozen=True)
class AutopilotConfig:
    """What the flight stack needs to know about the airframe and its start-up.

    Attributes:
        flavour: PX4 or ArduPilot copter.
        estimator_ready_s: seconds from boot until the position estimate is
            valid (arming is refused before); None takes the flavour's
            realistic default (:data:`DEFAULT_ESTIMATOR_READY_S`).
        home_alt_m: home altitude AMSL, metres (PX4 takes AMSL takeoff altitudes).
        battery_cells: LiPo cells in series.
        limits: airframe envelope; speeds are also capped by the flavour's params.
    """

    flavour: Flavour = Flavour.PX4
    estimator_ready_s: float | None = None
    home_alt_m: float = 488.0
    battery_cells: int = 4
    limits: KinematicLimits = field(default_factory=KinematicLimits)

    def __post_init__(self) -> None:
        ready = self.estimator_ready_s
        if ready is not None and not (math.isfinite(ready) and ready >= 0):
            raise ValueError(f"AutopilotConfig.estimator_ready_s: must be >= 0, got {ready}")
        if not math.isfinite(self.home_alt_m):
            raise ValueError(f"AutopilotConfig.home_alt_m: must be finite, got {self.home_alt_m}")
        if not 1 <= self.battery_cells <= 10:
            raise ValueError(f"AutopilotConfig.battery_cells: 1..10, got {self.battery_cells}")

    @property
    def ready_s(self) -> float:
        """``estimator_ready_s`` with the flavour's default filled in, seconds."""
        if self.estimator_ready_s is None:
            return default_estimator_ready_s(self.flavour)
        return self.estimator_ready_s


@dataclass(frozen=True)
class StatusText:
    """One STATUSTEXT the autopilot wants sent: MAV_SEVERITY and at most 50 characters."""

    severity: int
    text: str


@dataclass(frozen=True)
class Setpoint:
    """One SET_POSITION_TARGET_LOCAL_NED, resolved to NED at the time it arrived.

    Attributes:
        received_s: autopilot time of arrival, seconds.
        position_ned_m: target position, or None where type_mask ignores it.
        velocity_ned_m_s: target velocity (feed-forward with a position), or None.
        yaw_rad: target heading, or None.
        yawspeed_rad_s: target yaw rate, or None.
    """

    received_s: float
    position_ned_m: Vec3 | None
    velocity_ned_m_s: Vec3 | None
    yaw_rad: float | None
    yawspeed_rad_s: float | None


class Autopilot:
    """The simulated flight stack of one vehicle (no I/O).

    Args:
        config: airframe and start-up.
        params: the flavour's parameters; shared with the MAVLink services,
            which change them on PARAM_SET. Read at every use, as the real
            autopilots do for the ones the mock implements.
    """

    def __init__(self, config: AutopilotConfig, params: ParamStore) -> None:
        self.config = config
        self.flavour = config.flavour
        self.params = params
        self._t_s = 0.0
        self._truth = VehicleState()
        self._last_command = MotionCommand()
        self._armed = False
        self._mode: Mode = (
            mode_by_name(Flavour.ARDUPILOT, "STABILIZE")
            if config.flavour is Flavour.ARDUPILOT
            else mode_for(config.flavour, Behaviour.POSITION)
        )
        self._mode_entered_s = 0.0
        self._estimate_ready = False
        self._next_prearm_text_s = 1.0
        self._setpoint: Setpoint | None = None
        self._last_setpoint_s: float | None = None
        self._hold_point: Vec3 | None = None
        self._hold_yaw: float | None = None
        self._takeoff_alt_m: float | None = None
        self._return_phase = "climb"
        self._armed_at_s = 0.0
        self._flew_since_arming = False
        self._landed_since_s: float | None = None
        self._battery_consumed_mah = 0.0
        self._texts: list[StatusText] = []

    # ------------------------------------------------------------- read-only
    @property
    def time_s(self) -> float:
        """Seconds since boot (the sum of the ticks' ``dt_s``)."""
        return self._t_s

    @property
    def mode(self) -> Mode:
        return self._mode

    @property
    def armed(self) -> bool:
        return self._armed

    @property
    def estimate_ready(self) -> bool:
        """Whether the position estimate (and with it home) is valid."""
        return self._estimate_ready

    @property
    def battery_consumed_mah(self) -> float:
        return self._battery_consumed_mah

    def battery_current_a(self) -> float:
        """Current drawn now, amperes (idle, spinning on the ground, or flying)."""
        if not self._armed:
            return 0.4
        if self._truth.on_ground:
            return 4.0
        return 16.0 + 1.5 * float(np.linalg.norm(self._truth.velocity_ned_m_s))

    def battery_remaining_fraction(self) -> float:
        """Charge left, 0..1."""
        name = "BAT1_CAPACITY" if self.flavour is Flavour.PX4 else "BATT_CAPACITY"
        capacity = max(self.params.get(name), 1.0)
        return max(0.0, 1.0 - self._battery_consumed_mah / capacity)

    def battery_voltage_v(self) -> float:
        """Pack voltage, volts."""
        # A LiPo's resting curve, roughly linear between 4.2 and 3.5 V a cell,
        # with sag under load from an internal resistance of about 15 mOhm a cell.
        per_cell = (
            3.5 + 0.7 * self.battery_remaining_fraction() - 0.015 * self.battery_current_a() / 4.0
        )
        return per_cell * self.config.battery_cells

    def landed_state(self, truth: VehicleState) -> int:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE."""
        if truth.on_ground:
            return int(mavlink.MAV_LANDED_STATE_ON_GROUND)
        behaviour = self._mode.behaviour
        if behaviour is Behaviour.TAKEOFF or (
            self._takeoff_alt_m is not None
            and behaviour in (Behaviour.OFFBOARD, Behaviour.POSITION)
        ):
            return int(mavlink.MAV_LANDED_STATE_TAKEOFF)
        if behaviour is Behaviour.LAND or (
            behaviour is Behaviour.RETURN and self._return_phase == "land"
        ):
            return int(mavlink.MAV_LANDED_STATE_LANDING)
        return int(mavlink.MAV_LANDED_STATE_IN_AIR)

    def limits(self) -> KinematicLimits:
        """The airframe envelope capped by the flavour's speed and acceleration parameters."""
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

    def take_texts(self) -> list[StatusText]:
        """The status texts queued since the last call, oldest first (the outbox is emptied)."""
        texts, self._texts = self._texts, []
        return texts

    # ------------------------------------------------------------------ tick
    def tick(self, truth: VehicleState, dt_s: float) -> MotionCommand:
        """Advance ``dt_s`` seconds with ``truth`` the state now; the command for the next step.

        ``truth`` is what the airframe did with the previous command; the
        caller steps the dynamics with the returned command for ``dt_s``.
        """
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"Autopilot.tick dt_s: must be finite and > 0, got {dt_s}")
        self._t_s += dt_s
        self._observe(truth, dt_s)
        self._update_readiness()
        self._auto_disarm()
        self._check_offboard_loss()
        self._check_brake_timeout()
        command = self._control()
        self._last_command = command
        return command

    def pause(self, seconds: float) -> None:
        """Let ``seconds`` pass unsimulated (a debugger, a suspended host): only the clock moves."""
        if not (math.isfinite(seconds) and seconds >= 0):
            raise ValueError(f"Autopilot.pause seconds: must be finite and >= 0, got {seconds}")
        self._t_s += seconds

    def _observe(self, truth: VehicleState, dt_s: float) -> None:
        was_on_ground = self._truth.on_ground
        self._truth = truth
        if not truth.on_ground:
            self._flew_since_arming = True
            self._landed_since_s = None
        elif not was_on_ground:
            self._landed_since_s = self._t_s
            if self._last_command.free_fall:
                self._text(SEVERITY_CRITICAL, "Vehicle hit the ground")
        self._battery_consumed_mah += self.battery_current_a() * dt_s / 3.6

    def _update_readiness(self) -> None:
        if not self._estimate_ready and self._t_s >= self.config.ready_s:
            self._estimate_ready = True
            text = (
                "EKF: position estimate ready"
                if self.flavour is Flavour.PX4
                else "EKF3 IMU0 is using GPS"
            )
            self._text(SEVERITY_INFO, text)
        if (
            self.flavour is Flavour.ARDUPILOT
            and not self._estimate_ready
            and not self._armed
            and self._t_s >= self._next_prearm_text_s
        ):
            self._next_prearm_text_s = self._t_s + ARDUPILOT_PREARM_PERIOD_S
            self._text(SEVERITY_CRITICAL, f"PreArm: {ARDUPILOT_NOT_READY_REASON}")

    # -------------------------------------------------------------- requests
    def arm_disarm(self, arm: bool, force: bool = False) -> int:
        """MAV_CMD_COMPONENT_ARM_DISARM; ``force`` skips the checks (param2 = 21196)."""
        return self._arm(force) if arm else self._disarm_request(force)

    def _arm(self, force: bool) -> int:
        if self._armed:
            return MAV_RESULT_ACCEPTED
        if not force:
            refusal = self._arming_refusal()
            if refusal is not None:
                return refusal
        self._armed = True
        self._armed_at_s = self._t_s
        self._flew_since_arming = False
        self._landed_since_s = None
        text = "Arming motors" if self.flavour is Flavour.ARDUPILOT else "Armed"
        self._text(SEVERITY_INFO, text)
        return MAV_RESULT_ACCEPTED

    def _arming_refusal(self) -> int | None:
        """The answer to an arming request that the checks refuse, or None."""
        low_battery = self.battery_remaining_fraction() < 0.1
        if self.flavour is Flavour.ARDUPILOT:
            # ArduPilot reports the first failing check as "Arm: ..." and answers FAILED.
            if not self._estimate_ready:
                reason = ARDUPILOT_NOT_READY_REASON
            elif low_battery:
                reason = "Battery 1 below minimum"
            elif self._mode.behaviour in _ARDUPILOT_NOT_ARMABLE:
                reason = "Mode not armable"
            else:
                return None
            self._text(SEVERITY_CRITICAL, f"Arm: {reason}")
            return MAV_RESULT_FAILED
        if not self._estimate_ready:
            self._text(SEVERITY_CRITICAL, "Arming denied: position estimate not ready")
            return MAV_RESULT_TEMPORARILY_REJECTED
        if low_battery:
            self._text(SEVERITY_CRITICAL, "Arming denied: battery low")
            return MAV_RESULT_DENIED
        if self._mode.behaviour in (Behaviour.LAND, Behaviour.RETURN):
            return MAV_RESULT_DENIED
        return None

    def _disarm_request(self, force: bool) -> int:
        if not self._armed:
            return MAV_RESULT_ACCEPTED
        if not self._truth.on_ground and not force:
            if self.flavour is Flavour.ARDUPILOT:
                return MAV_RESULT_FAILED  # AP_Arming_Copter: no disarm from a GCS in the air
            self._text(SEVERITY_CRITICAL, "Disarming denied: not landed")
            return MAV_RESULT_DENIED
        self._disarm("Disarmed by command")
        return MAV_RESULT_ACCEPTED

    def takeoff(self, altitude_m: float) -> int:
        """MAV_CMD_NAV_TAKEOFF with ``altitude_m`` its param7.

        PX4 reads param7 as AMSL (NaN: ``MIS_TAKEOFF_ALT``) and switches to
        AUTO.TAKEOFF; ArduCopter reads it as metres above home and climbs in
        the mode it is in, if that mode has a user takeoff.
        """
        if self.flavour is Flavour.PX4:
            if not self._armed:
                self._text(SEVERITY_WARNING, "Takeoff denied: disarmed")
                return MAV_RESULT_TEMPORARILY_REJECTED
            alt = self.params.get("MIS_TAKEOFF_ALT")
            if math.isfinite(altitude_m):
                alt = altitude_m - self.config.home_alt_m
            if alt <= 0.5:
                return MAV_RESULT_DENIED
            self._set_mode(mode_for(self.flavour, Behaviour.TAKEOFF))
            self._takeoff_alt_m = alt
            return MAV_RESULT_ACCEPTED
        # ArduCopter's Mode::do_user_takeoff answers every refusal with FAILED, no text.
        if not self._armed or self._mode.behaviour not in _ARDUPILOT_TAKEOFF_MODES:
            return MAV_RESULT_FAILED
        if not self._truth.on_ground:
            return MAV_RESULT_FAILED  # already flying
        if not math.isfinite(altitude_m) or altitude_m <= self._truth.altitude_m:
            return MAV_RESULT_FAILED
        self._takeoff_alt_m = altitude_m
        self._setpoint = None
        self._hold_point = None
        return MAV_RESULT_ACCEPTED

    def land(self) -> int:
        """MAV_CMD_NAV_LAND: the flavour's land mode."""
        return self.request_mode(mode_for(self.flavour, Behaviour.LAND))

    def return_to_launch(self) -> int:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH: the flavour's return mode."""
        return self.request_mode(mode_for(self.flavour, Behaviour.RETURN))

    def request_mode(self, mode: Mode | None, number: int | None = None) -> int:
        """A mode change asked by a client; ``mode`` None means the flavour has none.

        ``number`` is the custom mode the client asked for, for the text
        ArduPilot sends about a mode it does not know.
        """
        if mode is None:
            if self.flavour is Flavour.ARDUPILOT:
                self._text(
                    SEVERITY_WARNING, "No such mode" + ("" if number is None else f" {number}")
                )
                return MAV_RESULT_FAILED
            return MAV_RESULT_DENIED
        if mode == self._mode:
            # Both autopilots accept the mode they are in and change nothing (a
            # takeoff in GUIDED goes on when a client asks for GUIDED again).
            return MAV_RESULT_ACCEPTED
        if self.flavour is Flavour.ARDUPILOT:
            # Copter::set_mode skips the mode's checks while disarmed: the arming
            # checks catch what they would have caught.
            if self._armed and mode.behaviour in _NEEDS_POSITION and not self._estimate_ready:
                self._text(
                    SEVERITY_WARNING, f"Mode change to {mode.name} failed: requires position"
                )
                return MAV_RESULT_FAILED
        elif mode.behaviour is Behaviour.OFFBOARD:
            if not self._estimate_ready:
                return MAV_RESULT_TEMPORARILY_REJECTED
            if not self._offboard_signal_ok():
                self._text(SEVERITY_WARNING, "Switching to Offboard denied: no setpoints")
                return MAV_RESULT_TEMPORARILY_REJECTED
        if mode.behaviour is Behaviour.TAKEOFF and not self._armed:
            self._takeoff_alt_m = self.params.get("MIS_TAKEOFF_ALT")
        keep = self._setpoint if mode.behaviour is Behaviour.OFFBOARD else None
        self._set_mode(mode)
        self._setpoint = keep
        return MAV_RESULT_ACCEPTED

    def setpoint(self, setpoint: Setpoint) -> None:
        """A position/velocity target from SET_POSITION_TARGET_LOCAL_NED.

        PX4 keeps the latest setpoint outside OFFBOARD and flies it from the
        moment OFFBOARD is entered; ArduCopter acts on it only in GUIDED.
        """
        self._last_setpoint_s = setpoint.received_s
        if self._mode.behaviour is Behaviour.OFFBOARD or self.flavour is Flavour.PX4:
            self._setpoint = setpoint
            if setpoint.yaw_rad is not None or setpoint.yawspeed_rad_s is not None:
                # Yaw is commanded: the heading to hold is latched again once it stops.
                self._hold_yaw = None

    def _offboard_signal_ok(self) -> bool:
        """PX4's offboard check: the last setpoint is newer than COM_OF_LOSS_T."""
        last = self._last_setpoint_s
        return last is not None and self._t_s - last <= self.params.get("COM_OF_LOSS_T")

    # ------------------------------------------------------------- failsafes
    def _auto_disarm(self) -> None:
        if not (self._armed and self._truth.on_ground):
            return
        if not self._flew_since_arming:
            limit = (
                self.params.get("COM_DISARM_PRFLT")
                if self.flavour is Flavour.PX4
                else self.params.get("DISARM_DELAY")
            )
            if limit > 0 and self._t_s - self._armed_at_s > limit:
                self._disarm("Disarmed: no takeoff after arming")
            return
        if self._landed_since_s is None:
            return
        if self.flavour is Flavour.PX4:
            limit = self.params.get("COM_DISARM_LAND")
        else:
            limit = (
                1.0 if self._mode.behaviour is Behaviour.LAND else self.params.get("DISARM_DELAY")
            )
        if limit > 0 and self._t_s - self._landed_since_s > limit:
            self._disarm("Landing detected, disarmed")

    def _disarm(self, px4_reason: str) -> None:
        self._armed = False
        self._setpoint = None
        # ArduPilot says the same whatever disarmed it; PX4 says why.
        self._text(
            SEVERITY_INFO, "Disarming motors" if self.flavour is Flavour.ARDUPILOT else px4_reason
        )
        if self.flavour is Flavour.PX4 and self._mode.behaviour in (
            Behaviour.LAND,
            Behaviour.RETURN,
            Behaviour.TAKEOFF,
        ):
            self._set_mode(mode_for(self.flavour, Behaviour.HOLD))

    def _check_offboard_loss(self) -> None:
        if self.flavour is not Flavour.PX4 or self._mode.behaviour is not Behaviour.OFFBOARD:
            return
        # The age of the last setpoint counts, however long ago OFFBOARD was entered.
        last = self._last_setpoint_s if self._last_setpoint_s is not None else self._mode_entered_s
        if self._t_s - last <= self.params.get("COM_OF_LOSS_T"):
            return
        action = int(self.params.get("COM_OBL_RC_ACT"))
        self._text(SEVERITY_CRITICAL, "Failsafe: offboard signal lost")
        self._setpoint = None
        if action in (_PX4_TERMINATE, _PX4_DISARM):
            self._armed = False
            self._set_mode(mode_for(self.flavour, Behaviour.POSITION))
            self._text(SEVERITY_CRITICAL, "Failsafe: motors off")
            return
        behaviour = _PX4_OFFBOARD_LOSS_ACTIONS.get(action, Behaviour.POSITION)
        self._set_mode(mode_for(self.flavour, behaviour))

    def _check_brake_timeout(self) -> None:
        if (
            self.flavour is Flavour.ARDUPILOT
            and self._mode.behaviour is Behaviour.BRAKE
            and self._armed
            and self._t_s - self._mode_entered_s >= ARDUPILOT_BRAKE_TO_LOITER_S
        ):
            self._set_mode(mode_by_name(Flavour.ARDUPILOT, "LOITER"), keep_hold=True)

    # ------------------------------------------------------------------ modes
    def _set_mode(self, mode: Mode, keep_hold: bool = False) -> None:
        self._mode = mode
        self._mode_entered_s = self._t_s
        if not keep_hold:
            self._hold_point = None
        self._hold_yaw = None
        if mode.behaviour is Behaviour.RETURN:
            self._return_phase = "climb"
        if mode.behaviour is not Behaviour.OFFBOARD:
            self._setpoint = None
        if mode.behaviour is not Behaviour.TAKEOFF:
            self._takeoff_alt_m = None

    def _text(self, severity: int, text: str) -> None:
        self._texts.append(StatusText(severity, text[:50]))

    # ------------------------------------------------------------- controller
    def _hold(self) -> MotionCommand:
        s = self._truth
        if s.on_ground:
            return MotionCommand()
        if self._hold_point is None:
            if float(np.linalg.norm(s.velocity_ned_m_s)) > 0.3:
                return MotionCommand(_vec((0.0, 0.0, 0.0)))
            self._hold_point = s.position_ned_m
        return MotionCommand(velocity_toward(s.position_ned_m, self._hold_point, self.limits()))

    def _control(self) -> MotionCommand:
        s = self._truth
        if not self._armed:
            return MotionCommand(free_fall=not s.on_ground)
        behaviour = self._mode.behaviour
        if behaviour is Behaviour.POSITION and self._takeoff_alt_m is not None:
            return self._takeoff_control(then_hold=False)
        if behaviour in (Behaviour.POSITION, Behaviour.HOLD, Behaviour.BRAKE):
            return self._hold()
        if behaviour in (Behaviour.MANUAL, Behaviour.ALTITUDE):
            # No sticks on a mock: the throttle is at hover, the position drifts to a stop.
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
        s = self._truth
        target_alt = self._takeoff_alt_m if self._takeoff_alt_m is not None else 2.5
        if self.flavour is Flavour.PX4:
            speed = self.params.get("MPC_TKO_SPEED")
        else:
            speed = self.params.get("PILOT_SPEED_UP") / 100.0
        error = target_alt - s.altitude_m
        if abs(error) < 0.15 and abs(float(s.velocity_ned_m_s[2])) < 0.3:
            self._takeoff_alt_m = None
            self._hold_point = s.position_ned_m
            self._text(SEVERITY_INFO, "Takeoff complete")
            if then_hold:
                self._set_mode(mode_for(self.flavour, Behaviour.HOLD), keep_hold=True)
            return self._hold()
        if self._hold_point is None:
            self._hold_point = s.position_ned_m
        vz = -min(speed, max(-speed, 1.2 * error))
        xy = velocity_toward(s.position_ned_m, self._hold_point, self.limits())
        return MotionCommand(_vec((xy[0], xy[1], vz)))

    def _land_speed_m_s(self) -> float:
        if self.flavour is Flavour.PX4:
            return self.params.get("MPC_LAND_SPEED")
        return self.params.get("LAND_SPEED") / 100.0

    def _land_control(self) -> MotionCommand:
        s = self._truth
        if s.on_ground:
            return MotionCommand(_vec((0.0, 0.0, 0.5)))
        if self._hold_point is None:
            if float(np.linalg.norm(s.velocity_ned_m_s[:2])) > 0.5:
                return MotionCommand(_vec((0.0, 0.0, 0.0)))
            self._hold_point = s.position_ned_m
        xy = velocity_toward(s.position_ned_m, self._hold_point, self.limits())
        return MotionCommand(_vec((xy[0], xy[1], self._land_speed_m_s())))

    def _return_control(self) -> MotionCommand:
        s = self._truth
        limits = self.limits()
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
        s = self._truth
        limits = self.limits()
        sp = self._setpoint
        velocity_only = sp is not None and sp.position_ned_m is None
        if (
            self.flavour is Flavour.ARDUPILOT
            and sp is not None
            and velocity_only
            and self._t_s - sp.received_s > self.params.get("GUID_TIMEOUT")
        ):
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
