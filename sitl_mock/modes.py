"""Flight modes of the two autopilot flavours the mock imitates.

Each flavour maps its own custom-mode numbers (what goes in HEARTBEAT.custom_mode
and in DO_SET_MODE) onto one flavour-independent :class:`Behaviour`, which is
what the simulator actually flies.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink


class Flavour(enum.StrEnum):
    """Which autopilot the mock pretends to be."""

    PX4 = "px4"
    ARDUPILOT = "ardupilot"

    @property
    def mav_autopilot(self) -> int:
        """The MAV_AUTOPILOT value sent in HEARTBEAT."""
        if self is Flavour.PX4:
            return int(mavlink.MAV_AUTOPILOT_PX4)
        return int(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)


class Behaviour(enum.Enum):
    """What the vehicle does, whatever the flavour calls it."""

    MANUAL = "manual"  # no stick input on a mock: hover without position hold
    ALTITUDE = "altitude"  # holds altitude, drifts horizontally to a stop
    POSITION = "position"  # holds position (PX4 POSCTL, ArduPilot LOITER)
    TAKEOFF = "takeoff"
    HOLD = "hold"  # PX4 AUTO.LOITER
    BRAKE = "brake"  # ArduPilot BRAKE: stop as fast as possible, then hold
    LAND = "land"
    RETURN = "return"
    OFFBOARD = "offboard"  # PX4 OFFBOARD and ArduPilot GUIDED


@dataclass(frozen=True)
class Mode:
    """One flight mode of one flavour.

    ``custom_mode`` is the 32-bit value of HEARTBEAT.custom_mode.
    """

    name: str
    custom_mode: int
    behaviour: Behaviour


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 packs main mode in bits 16-23 and sub mode in bits 24-31."""
    return (main << 16) | (sub << 24)


PX4_MAIN_MANUAL = 1
PX4_MAIN_ALTCTL = 2
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_STABILIZED = 7
PX4_SUB_TAKEOFF = 2
PX4_SUB_LOITER = 3
PX4_SUB_RTL = 5
PX4_SUB_LAND = 6

PX4_MODES: tuple[Mode, ...] = (
    Mode("MANUAL", px4_custom_mode(PX4_MAIN_MANUAL), Behaviour.MANUAL),
    Mode("STABILIZED", px4_custom_mode(PX4_MAIN_STABILIZED), Behaviour.MANUAL),
    Mode("ALTCTL", px4_custom_mode(PX4_MAIN_ALTCTL), Behaviour.ALTITUDE),
    Mode("POSCTL", px4_custom_mode(PX4_MAIN_POSCTL), Behaviour.POSITION),
    Mode("AUTO.TAKEOFF", px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_TAKEOFF), Behaviour.TAKEOFF),
    Mode("AUTO.LOITER", px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_LOITER), Behaviour.HOLD),
    Mode("AUTO.RTL", px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_RTL), Behaviour.RETURN),
    Mode("AUTO.LAND", px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_LAND), Behaviour.LAND),
    Mode("OFFBOARD", px4_custom_mode(PX4_MAIN_OFFBOARD), Behaviour.OFFBOARD),
)

ARDUPILOT_MODES: tuple[Mode, ...] = (
    Mode("STABILIZE", 0, Behaviour.MANUAL),
    Mode("ALT_HOLD", 2, Behaviour.ALTITUDE),
    Mode("GUIDED", 4, Behaviour.OFFBOARD),
    Mode("LOITER", 5, Behaviour.POSITION),
    Mode("RTL", 6, Behaviour.RETURN),
    Mode("LAND", 9, Behaviour.LAND),
    Mode("POSHOLD", 16, Behaviour.POSITION),
    Mode("BRAKE", 17, Behaviour.BRAKE),
)


def modes_of(flavour: Flavour) -> tuple[Mode, ...]:
    """All modes a flavour knows."""
    return PX4_MODES if flavour is Flavour.PX4 else ARDUPILOT_MODES


def mode_by_custom(flavour: Flavour, custom_mode: int) -> Mode | None:
    """The mode with this custom_mode value, or None if the flavour has none."""
    for mode in modes_of(flavour):
        if mode.custom_mode == custom_mode:
            return mode
    return None


def mode_by_name(flavour: Flavour, name: str) -> Mode:
    """The mode called ``name`` (case-insensitive); KeyError names the known ones."""
    for mode in modes_of(flavour):
        if mode.name.lower() == name.lower():
            return mode
    known = ", ".join(m.name for m in modes_of(flavour))
    raise KeyError(f"{flavour.value} has no mode {name!r}; known: {known}")


def mode_for(flavour: Flavour, behaviour: Behaviour) -> Mode:
    """The flavour's first mode that flies ``behaviour``.

    BRAKE falls back to HOLD on PX4, which has no brake mode.
    """
    for mode in modes_of(flavour):
        if mode.behaviour is behaviour:
            return mode
    if behaviour is Behaviour.BRAKE:
        return mode_for(flavour, Behaviour.HOLD)
    if behaviour is Behaviour.HOLD:
        return mode_for(flavour, Behaviour.POSITION)
    raise KeyError(f"{flavour.value} has no mode for {behaviour.value}")


def decode_do_set_mode(flavour: Flavour, param2: int, param3: int) -> Mode | None:
    """Resolve DO_SET_MODE's parameters to a mode, or None if unknown.

    PX4 takes the main mode in param2 and the sub mode in param3; ArduPilot takes
    the custom mode in param2. param1 (base mode) is not relied on, as MAVSDK's
    value there differs between versions.
    """
    if flavour is Flavour.PX4:
        main, sub = int(param2), int(param3)
        mode = mode_by_custom(flavour, px4_custom_mode(main, sub))
        if mode is None and main == PX4_MAIN_AUTO and sub == 0:
            mode = mode_by_custom(flavour, px4_custom_mode(main, PX4_SUB_LOITER))
        return mode
    return mode_by_custom(flavour, int(param2))
