"""Telemetry messages built from one snapshot of the vehicle, and their default rates."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.dynamics import VehicleState
from sitl_mock.estimation import EstimateError
from sitl_mock.modes import Behaviour, Flavour, Mode

EARTH_RADIUS_M = 6_378_137.0

MSG_HEARTBEAT = 0
MSG_SYS_STATUS = 1
MSG_GPS_RAW_INT = 24
MSG_ATTITUDE = 30
MSG_LOCAL_POSITION_NED = 32
MSG_GLOBAL_POSITION_INT = 33
MSG_VFR_HUD = 74
MSG_AUTOPILOT_VERSION = 148
MSG_BATTERY_STATUS = 147
MSG_HOME_POSITION = 242
MSG_EXTENDED_SYS_STATE = 245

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

# REQUEST_DATA_STREAM groups, as ArduPilot assigns messages to them.
DATA_STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    int(mavlink.MAV_DATA_STREAM_EXTENDED_STATUS): (
        MSG_SYS_STATUS,
        MSG_GPS_RAW_INT,
        MSG_EXTENDED_SYS_STATE,
    ),
    int(mavlink.MAV_DATA_STREAM_POSITION): (MSG_GLOBAL_POSITION_INT, MSG_LOCAL_POSITION_NED),
    int(mavlink.MAV_DATA_STREAM_EXTRA1): (MSG_ATTITUDE,),
    int(mavlink.MAV_DATA_STREAM_EXTRA2): (MSG_VFR_HUD,),
    int(mavlink.MAV_DATA_STREAM_EXTRA3): (MSG_BATTERY_STATUS, MSG_HOME_POSITION),
}
DATA_STREAM_GROUPS[int(mavlink.MAV_DATA_STREAM_ALL)] = tuple(
    sorted({m for group in DATA_STREAM_GROUPS.values() for m in group})
)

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
    """Flat-earth conversion around the home point: (lat deg, lon deg, alt m AMSL)."""
    lat = lat0_deg + math.degrees(north_m / EARTH_RADIUS_M)
    lon = lon0_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))))
    return lat, lon, alt0_m - down_m


def _base_mode(s: Snapshot) -> int:
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    if s.armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    if s.mode.behaviour not in (Behaviour.MANUAL, Behaviour.ALTITUDE):
        base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    return int(base)


def heartbeat(mav: Any, s: Snapshot) -> Any:
    if not s.estimate_ready:
        status = mavlink.MAV_STATE_BOOT if s.time_s < 0.5 else mavlink.MAV_STATE_STANDBY
    else:
        status = mavlink.MAV_STATE_ACTIVE if s.armed else mavlink.MAV_STATE_STANDBY
    return mav.heartbeat_encode(
        mavlink.MAV_TYPE_QUADROTOR,
        s.flavour.mav_autopilot,
        _base_mode(s),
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
}
