"""Parameter sets of the two flavours and the store behind the parameter protocol."""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator, Mapping
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from sitl_mock.modes import Flavour

INT32 = int(mavlink.MAV_PARAM_TYPE_INT32)
REAL32 = int(mavlink.MAV_PARAM_TYPE_REAL32)


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: its MAVLink type and default value."""

    name: str
    param_type: int
    default: float

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= 16:
            raise ValueError(f"param name {self.name!r}: must be 1 to 16 characters")
        if self.param_type not in (INT32, REAL32):
            raise ValueError(f"param {self.name}: type {self.param_type} unsupported")


def _i(name: str, value: int) -> ParamSpec:
    return ParamSpec(name, INT32, float(value))


def _f(name: str, value: float) -> ParamSpec:
    return ParamSpec(name, REAL32, value)


PX4_PARAMS: tuple[ParamSpec, ...] = (
    _f("COM_OF_LOSS_T", 1.0),
    _i("COM_OBL_RC_ACT", 0),
    _f("COM_DISARM_LAND", 2.0),
    _f("COM_DISARM_PRFLT", 10.0),
    _i("COM_ARM_WO_GPS", 0),
    _i("COM_RC_IN_MODE", 4),
    _f("COM_RC_LOSS_T", 0.5),
    _i("NAV_RCL_ACT", 2),
    _i("NAV_DLL_ACT", 0),
    _f("MIS_TAKEOFF_ALT", 2.5),
    _f("MPC_XY_VEL_MAX", 12.0),
    _f("MPC_XY_CRUISE", 5.0),
    _f("MPC_Z_VEL_MAX_UP", 3.0),
    _f("MPC_Z_VEL_MAX_DN", 1.5),
    _f("MPC_ACC_HOR", 3.0),
    _f("MPC_ACC_HOR_MAX", 5.0),
    _f("MPC_ACC_UP_MAX", 4.0),
    _f("MPC_ACC_DOWN_MAX", 3.0),
    _f("MPC_JERK_MAX", 8.0),
    _f("MPC_TKO_SPEED", 1.5),
    _f("MPC_LAND_SPEED", 0.7),
    _f("MPC_YAWRAUTO_MAX", 45.0),
    _f("MC_YAWRATE_MAX", 200.0),
    _f("RTL_RETURN_ALT", 30.0),
    _f("RTL_DESCEND_ALT", 10.0),
    _f("BAT1_CAPACITY", 5000.0),
    _i("BAT1_N_CELLS", 4),
    _i("SYS_AUTOSTART", 4001),
    _i("MAV_SYS_ID", 1),
    _i("MAV_TYPE", 2),
    _f("GF_MAX_HOR_DIST", 0.0),
    _f("GF_MAX_VER_DIST", 0.0),
)

ARDUPILOT_PARAMS: tuple[ParamSpec, ...] = (
    _f("GUID_TIMEOUT", 3.0),
    _i("GUID_OPTIONS", 0),
    _f("WPNAV_SPEED", 1000.0),  # cm/s
    _f("WPNAV_SPEED_UP", 250.0),  # cm/s
    _f("WPNAV_SPEED_DN", 150.0),  # cm/s
    _f("WPNAV_ACCEL", 250.0),  # cm/s/s
    _f("PILOT_SPEED_UP", 250.0),
    _f("LOIT_SPEED", 1250.0),
    _f("LAND_SPEED", 50.0),  # cm/s
    _f("RTL_ALT", 1500.0),  # cm
    _f("RTL_SPEED", 0.0),
    _f("ATC_RATE_Y_MAX", 0.0),
    _f("ATC_ACCEL_Y_MAX", 27000.0),
    _f("DISARM_DELAY", 10.0),
    _i("FS_GCS_ENABLE", 0),
    _i("FS_THR_ENABLE", 1),
    _i("ARMING_CHECK", 1),
    _f("BATT_CAPACITY", 5000.0),
    _i("FRAME_CLASS", 1),
    _i("SYSID_THISMAV", 1),
    _i("SYSID_MYGCS", 255),
    _i("FENCE_ENABLE", 0),
    _f("FENCE_RADIUS", 300.0),
    _f("FENCE_ALT_MAX", 100.0),
)

# ArduPilot's per-link stream-rate groups (GCS_MAVLINK streamRates), in Hz. One
# set per link, SR0_* for the first. A real ArduCopter defaults every one to 0
# (on current master they are called MAVn_*; the mock keeps the older SRn_*).
# Which messages each group carries is sitl_mock.telemetry.ARDUPILOT_STREAM_GROUPS.
STREAM_RATE_SUFFIXES: tuple[str, ...] = (
    "RAW_SENS",
    "EXT_STAT",
    "RC_CHAN",
    "RAW_CTRL",
    "POSITION",
    "EXTRA1",
    "EXTRA2",
    "EXTRA3",
    "PARAMS",
    "ADSB",
)


def stream_rate_param(link_index: int, suffix: str) -> str:
    """The name of link ``link_index``'s rate parameter for one stream group."""
    return f"SR{link_index}_{suffix}"


def parse_stream_rate_param(name: str) -> tuple[int, str] | None:
    """(link index, group suffix) of an ``SRn_GROUP`` name, or None for other names."""
    head, sep, suffix = name.partition("_")
    if not sep or not head.startswith("SR") or not head[2:].isdigit():
        return None
    if suffix not in STREAM_RATE_SUFFIXES:
        return None
    return int(head[2:]), suffix


def specs_for(flavour: Flavour, links: int = 1) -> tuple[ParamSpec, ...]:
    """The parameter set of a flavour serving ``links`` links, in index order."""
    if links < 1:
        raise ValueError(f"specs_for links: at least 1, got {links}")
    if flavour is Flavour.PX4:
        return PX4_PARAMS
    rates = tuple(
        _i(stream_rate_param(n, suffix), 0) for n in range(links) for suffix in STREAM_RATE_SUFFIXES
    )
    return ARDUPILOT_PARAMS + rates


class ParamStore:
    """Values of a flavour's parameters for one run, plus their wire encoding.

    PX4 sends integer parameters bytewise (the int32's bytes reinterpreted as a
    float); ArduPilot casts them to float. Clients pick the decoding from the
    autopilot type, so the store must encode as the flavour does.
    """

    def __init__(
        self, flavour: Flavour, overrides: Mapping[str, float] | None = None, links: int = 1
    ) -> None:
        self._flavour = flavour
        self._specs = specs_for(flavour, links)
        self._index = {spec.name: i for i, spec in enumerate(self._specs)}
        self._values = [spec.default for spec in self._specs]
        for name, value in (overrides or {}).items():
            self.set(name, value)

    def __len__(self) -> int:
        return len(self._specs)

    def __iter__(self) -> Iterator[tuple[int, ParamSpec, float]]:
        for i, spec in enumerate(self._specs):
            yield i, spec, self._values[i]

    def get(self, name: str) -> float:
        """The value of ``name``; KeyError if the flavour has no such parameter."""
        return self._values[self._index[name]]

    def index_of(self, name: str) -> int | None:
        """Index of ``name``, or None if unknown."""
        return self._index.get(name)

    def spec(self, index: int) -> ParamSpec:
        return self._specs[index]

    def value(self, index: int) -> float:
        return self._values[index]

    def set(self, name: str, value: float) -> float:
        """Set ``name`` and return the stored value (integers are rounded)."""
        i = self._index.get(name)
        if i is None:
            raise KeyError(f"{self._flavour.value} has no parameter {name!r}")
        if not math.isfinite(value):
            raise ValueError(f"param {name}: value {value} is not finite")
        stored = float(round(value)) if self._specs[i].param_type == INT32 else float(value)
        self._values[i] = stored
        return stored

    def encode(self, index: int) -> float:
        """The float that goes in PARAM_VALUE.param_value for this parameter."""
        spec, value = self._specs[index], self._values[index]
        if spec.param_type == INT32 and self._flavour is Flavour.PX4:
            return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
        return value

    def decode(self, index: int, wire_value: float) -> float:
        """The value a PARAM_SET's param_value stands for."""
        spec = self._specs[index]
        if spec.param_type == INT32 and self._flavour is Flavour.PX4:
            return float(struct.unpack("<i", struct.pack("<f", wire_value))[0])
        return wire_value
