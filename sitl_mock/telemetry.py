"""Telemetry messages built from one snapshot of the vehicle, their default rates and groups."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.core import geodesy
from sitl_mock.dynamics import VehicleState
from sitl_mock.estimation import EstimateError
from sitl_mock.modes import Behaviour, Flavour, Mode

MSG_HEARTBEAT = 0
MSG_SYS_STATUS = 1
MSG_TIMESYNC = 111
MSG_GPS_RAW_INT = 24
MSG_ATTITUDE = 30
MSG_LOCAL_POSITION_NED = 32
MSG_GLOBAL_POSITION_INT = 33
MSG_VFR_HUD = 74
MSG_AUTOPILOT_VERSION = 148
MSG_BATTERY_STATUS = 147
MSG_EKF_STATUS_REPORT = 193  # ardupilotmega dialect: ArduPilot only
MSG_HOME_POSITION = 242
MSG_EXTENDED_SYS_STATE = 245

# PX4: what its MAVLink instances stream unasked (normal mode), per link.
DEFAULT_RATES_HZ: dict[int, float] = {
    MSG_HEARTBEAT: 1.0,
    MSG_SYS_STATUS: 1.0,
    MSG_ATTITUDE: 20.0,
    MSG_LOCAL_POSITION_NED: 20.0,
    MSG_GLOBAL_POSITION_INT: 10.0,
    MSG_GPS_RAW_INT: 5.0,
    MSG_EXTENDED_SYS_STATE: 2.0,
    MSG_HOME_POSITION: 0.5,
    MSG_BATTERY_STATUS: 1.0,
    MSG_VFR_HUD: 4.0,
}

# ArduCopter: what it sends whatever its stream-rate parameters say. ArduPilot
# sends a TIMESYNC request every 10 s to estimate the link's clock offset.
ARDUPILOT_FIXED_RATES_HZ: dict[int, float] = {
    MSG_HEARTBEAT: 1.0,
    MSG_TIMESYNC: 0.1,
}


@dataclass(frozen=True)
class StreamGroup:
    """One of ArduPilot's stream groups (REQUEST_DATA_STREAM id, SRn_* suffix).

    ``messages`` are the group's members that the mock builds; the real groups
    hold more (RAW_IMU, POWER_STATUS, MEMINFO, NAV_CONTROLLER_OUTPUT, AHRS2, ...).
    """

    stream_id: int
    param_suffix: str
    messages: tuple[int, ...]


# As ArduCopter's GCS_Mavlink.cpp assigns them (STREAM_*_msgs). EXTENDED_SYS_STATE
# and HOME_POSITION belong to no group there: they come only on request
# (SET_MESSAGE_INTERVAL, REQUEST_MESSAGE).
ARDUPILOT_STREAM_GROUPS: tuple[StreamGroup, ...] = (
    StreamGroup(int(mavlink.MAV_DATA_STREAM_RAW_SENSORS), "RAW_SENS", ()),
    StreamGroup(
        int(mavlink.MAV_DATA_STREAM_EXTENDED_STATUS), "EXT_STAT", (MSG_SYS_STATUS, MSG_GPS_RAW_INT)
    ),
    StreamGroup(int(mavlink.MAV_DATA_STREAM_RC_CHANNELS), "RC_CHAN", ()),
    StreamGroup(int(mavlink.MAV_DATA_STREAM_RAW_CONTROLLER), "RAW_CTRL", ()),
    StreamGroup(
        int(mavlink.MAV_DATA_STREAM_POSITION),
        "POSITION",
        (MSG_GLOBAL_POSITION_INT, MSG_LOCAL_POSITION_NED),
    ),
    StreamGroup(int(mavlink.MAV_DATA_STREAM_EXTRA1), "EXTRA1", (MSG_ATTITUDE,)),
    StreamGroup(int(mavlink.MAV_DATA_STREAM_EXTRA2), "EXTRA2", (MSG_VFR_HUD,)),
    StreamGroup(
        int(mavlink.MAV_DATA_STREAM_EXTRA3),
        "EXTRA3",
        (MSG_BATTERY_STATUS, MSG_EKF_STATUS_REPORT),
    ),
)

# Messages of ArduPilot's own dialect, which PX4 neither streams nor accepts a rate for.
ARDUPILOT_ONLY: frozenset[int] = frozenset({MSG_EKF_STATUS_REPORT})


def stream_groups(stream_id: int) -> tuple[StreamGroup, ...]:
    """The groups a REQUEST_DATA_STREAM id names (MAV_DATA_STREAM_ALL: every one)."""
    if stream_id == int(mavlink.MAV_DATA_STREAM_ALL):
        return ARDUPILOT_STREAM_GROUPS
    return tuple(g for g in ARDUPILOT_STREAM_GROUPS if g.stream_id == stream_id)


def group_of(msg_id: int) -> StreamGroup | None:
    """The ArduPilot stream group carrying ``msg_id``, or None."""
    for group in ARDUPILOT_STREAM_GROUPS:
        if msg_id in group.messages:
            return group
    return None


def group_by_suffix(suffix: str) -> StreamGroup | None:
    """The ArduPilot stream group behind an SRn_<suffix> parameter, or None."""
    for group in ARDUPILOT_STREAM_GROUPS:
        if group.param_suffix == suffix:
            return group
    return None


_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)
_NEEDS_ESTIMATE = mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_PREARM_CHECK


@dataclass(frozen=True)
class Snapshot:
    """Everything the telemetry needs at one instant."""

    flavour: Flavour
    time_s: float
    truth: VehicleState
    error: EstimateError
    mode: Mode
    armed: bool
    estimate_ready: bool
    landed_state: int
    battery_voltage_v: float
    battery_current_a: float
    battery_consumed_mah: float
    battery_remaining_pct: int
    cells: int
    home_lat_deg: float
    home_lon_deg: float
    home_alt_m: float
    drag_per_s: float

    @property
    def estimate_ned_m(self) -> tuple[float, float, float]:
        p = self.truth.position_ned_m + self.error.position_offset_ned_m
        return float(p[0]), float(p[1]), float(p[2])


def ned_to_geodetic(
    north_m: float, east_m: float, down_m: float, lat0_deg: float, lon0_deg: float, alt0_m: float
) -> tuple[float, float, float]:
    """Flat-earth conversion around the home point: (lat deg, lon deg, alt m AMSL).

    The core's conversion (:mod:`companion.core.geodesy`), the one the world's origin uses.
    """
    # Imported here to keep this edit inside the function while telemetry.py is rewritten;
    # the import belongs at the top of the module.
    return geodesy.ned_to_geodetic(north_m, east_m, down_m, lat0_deg, lon0_deg, alt0_m)


_MANUAL_BEHAVIOURS = (Behaviour.MANUAL, Behaviour.ALTITUDE)


def base_mode(s: Snapshot) -> int:
    """HEARTBEAT.base_mode as the flavour computes it.

    ArduCopter sets custom-mode, stabilize and manual-input always (81 when
    disarmed), guided while its horizontal position controller runs (armed and
    flying in a position mode), and safety-armed (128) when armed.
    """
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    if s.flavour is Flavour.ARDUPILOT:
        base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if s.armed and not s.truth.on_ground and s.mode.behaviour not in _MANUAL_BEHAVIOURS:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    elif s.mode.behaviour not in _MANUAL_BEHAVIOURS:
        base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    if s.armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    return int(base)


BOOT_S = 1.0  # system_status is BOOT this long: in the first heartbeat, as on ArduCopter


def heartbeat(mav: Any, s: Snapshot) -> Any:
    if s.armed:
        status = mavlink.MAV_STATE_ACTIVE
    elif s.time_s < BOOT_S and not s.estimate_ready:
        status = mavlink.MAV_STATE_BOOT
    else:
        status = mavlink.MAV_STATE_STANDBY
    return mav.heartbeat_encode(
        mavlink.MAV_TYPE_QUADROTOR,
        s.flavour.mav_autopilot,
        base_mode(s),
        s.mode.custom_mode,
        status,
    )


def sys_status(mav: Any, s: Snapshot) -> Any:
    health = _SENSORS if s.estimate_ready else (_SENSORS & ~_NEEDS_ESTIMATE)
    return mav.sys_status_encode(
        _SENSORS,
        _SENSORS,
        health,
        250 if s.armed else 120,
        int(s.battery_voltage_v * 1000),
        int(s.battery_current_a * 100),
        s.battery_remaining_pct,
        0,
        0,
        0,
        0,
        0,
        0,
    )


def attitude(mav: Any, s: Snapshot) -> Any:
    roll, pitch = s.truth.roll_pitch_rad(s.drag_per_s)
    return mav.attitude_encode(
        int(s.time_s * 1000), roll, pitch, s.truth.yaw_rad, 0.0, 0.0, s.truth.yawspeed_rad_s
    )


def local_position_ned(mav: Any, s: Snapshot) -> Any:
    n, e, d = s.estimate_ned_m
    v = s.truth.velocity_ned_m_s
    return mav.local_position_ned_encode(
        int(s.time_s * 1000), n, e, d, float(v[0]), float(v[1]), float(v[2])
    )


def global_position_int(mav: Any, s: Snapshot) -> Any:
    n, e, d = s.estimate_ned_m
    lat, lon, alt = ned_to_geodetic(n, e, d, s.home_lat_deg, s.home_lon_deg, s.home_alt_m)
    v = s.truth.velocity_ned_m_s
    hdg = int(math.degrees(s.truth.yaw_rad) % 360.0 * 100)
    return mav.global_position_int_encode(
        int(s.time_s * 1000),
        int(lat * 1e7),
        int(lon * 1e7),
        int(alt * 1000),
        int(-d * 1000),
        int(v[0] * 100),
        int(v[1] * 100),
        int(v[2] * 100),
        hdg,
    )


def gps_raw_int(mav: Any, s: Snapshot) -> Any:
    n, e, d = s.estimate_ned_m
    lat, lon, alt = ned_to_geodetic(n, e, d, s.home_lat_deg, s.home_lon_deg, s.home_alt_m)
    v = s.truth.velocity_ned_m_s
    ground_speed = math.hypot(float(v[0]), float(v[1]))
    cog = int(math.degrees(math.atan2(float(v[1]), float(v[0]))) % 360.0 * 100)
    fix = mavlink.GPS_FIX_TYPE_3D_FIX if s.estimate_ready else mavlink.GPS_FIX_TYPE_NO_FIX
    # HDOP grows with the claimed horizontal accuracy (about 1.4 m per unit of HDOP).
    hdop = max(0.5, s.error.gps_eph_m / 1.4)
    vdop = max(0.5, s.error.gps_epv_m / 1.4)
    return mav.gps_raw_int_encode(
        int(s.time_s * 1e6),
        fix,
        int(lat * 1e7),
        int(lon * 1e7),
        int(alt * 1000),
        int(hdop * 100),
        int(vdop * 100),
        int(ground_speed * 100),
        cog if ground_speed > 0.2 else 65535,
        s.error.satellites if s.estimate_ready else 3,
        int(alt * 1000),
        int(s.error.gps_eph_m * 1000),
        int(s.error.gps_epv_m * 1000),
        300,
        0,
    )


def extended_sys_state(mav: Any, s: Snapshot) -> Any:
    return mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_MC, s.landed_state)


def home_position(mav: Any, s: Snapshot) -> Any:
    return mav.home_position_encode(
        int(s.home_lat_deg * 1e7),
        int(s.home_lon_deg * 1e7),
        int(s.home_alt_m * 1000),
        0.0,
        0.0,
        0.0,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        int(s.time_s * 1e6),
    )


def battery_status(mav: Any, s: Snapshot) -> Any:
    cell_mv = int(s.battery_voltage_v / s.cells * 1000)
    voltages = [cell_mv] * s.cells + [65535] * (10 - s.cells)
    return mav.battery_status_encode(
        0,
        mavlink.MAV_BATTERY_FUNCTION_ALL,
        mavlink.MAV_BATTERY_TYPE_LIPO,
        32767,
        voltages,
        int(s.battery_current_a * 100),
        int(s.battery_consumed_mah),
        -1,
        s.battery_remaining_pct,
    )


def vfr_hud(mav: Any, s: Snapshot) -> Any:
    v = s.truth.velocity_ned_m_s
    speed = math.hypot(float(v[0]), float(v[1]))
    hdg = int(math.degrees(s.truth.yaw_rad) % 360.0)
    throttle = 55 if s.armed and not s.truth.on_ground else 0
    alt = s.home_alt_m - s.estimate_ned_m[2]
    return mav.vfr_hud_encode(speed, speed, hdg, throttle, alt, -float(v[2]))


_EKF_READY_FLAGS = (
    mavlink.EKF_ATTITUDE
    | mavlink.EKF_VELOCITY_HORIZ
    | mavlink.EKF_VELOCITY_VERT
    | mavlink.EKF_POS_HORIZ_REL
    | mavlink.EKF_POS_HORIZ_ABS
    | mavlink.EKF_POS_VERT_ABS
    | mavlink.EKF_PRED_POS_HORIZ_REL
    | mavlink.EKF_PRED_POS_HORIZ_ABS
)
# Before GPS: attitude and height only, the horizontal position held constant.
_EKF_NO_GPS_FLAGS = (
    mavlink.EKF_ATTITUDE
    | mavlink.EKF_VELOCITY_VERT
    | mavlink.EKF_POS_VERT_ABS
    | mavlink.EKF_CONST_POS_MODE
)


def ekf_status_report(mav: Any, s: Snapshot) -> Any:
    """ArduPilot's EKF_STATUS_REPORT: solution flags and normalised innovation variances."""
    flags = _EKF_READY_FLAGS if s.estimate_ready else _EKF_NO_GPS_FLAGS
    return mav.ekf_status_report_encode(int(flags), 0.05, 0.05, 0.05, 0.05, 0.0)


def timesync(mav: Any, s: Snapshot) -> Any:
    """A TIMESYNC request (tc1 = 0), stamped with vehicle time in nanoseconds."""
    return mav.timesync_encode(0, int(s.time_s * 1e9))


def autopilot_version(mav: Any, flavour: Flavour, system_id: int) -> Any:
    caps = (
        mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    )
    if flavour is Flavour.PX4:
        caps |= mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        version = (1 << 24) | (15 << 16) | (0 << 8) | 0xFF
    else:
        caps |= mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
        version = (4 << 24) | (5 << 16) | (0 << 8) | 0xFF
    return mav.autopilot_version_encode(
        int(caps), version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x5157_0000 + system_id
    )


BUILDERS = {
    MSG_HEARTBEAT: heartbeat,
    MSG_SYS_STATUS: sys_status,
    MSG_ATTITUDE: attitude,
    MSG_LOCAL_POSITION_NED: local_position_ned,
    MSG_GLOBAL_POSITION_INT: global_position_int,
    MSG_GPS_RAW_INT: gps_raw_int,
    MSG_EXTENDED_SYS_STATE: extended_sys_state,
    MSG_HOME_POSITION: home_position,
    MSG_BATTERY_STATUS: battery_status,
    MSG_VFR_HUD: vfr_hud,
    MSG_TIMESYNC: timesync,
    MSG_EKF_STATUS_REPORT: ekf_status_report,
}
