"""Direct guidance: the velocity that flies straight at a target at cruise speed.

This is what the companion flies when no cost map is in use (and what the
planner's output is checked against). Pure function; units in the names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from companion.errors import ConfigError


@dataclass(frozen=True)
class GuidanceConfig:
    """Attributes: cruise speed m/s, altitude to hold m (up), gains 1/s."""

    cruise_m_s: float = 3.0
    altitude_m: float = 20.0
    position_gain_per_s: float = 0.6
    altitude_gain_per_s: float = 0.8
    max_climb_m_s: float = 1.5

    def __post_init__(self) -> None:
        for name in ("cruise_m_s", "position_gain_per_s", "altitude_gain_per_s", "max_climb_m_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"guidance.{name}", "must be > 0")


class VelocityNed(NamedTuple):
    north_m_s: float
    east_m_s: float
    down_m_s: float
    yaw_deg: float


def velocity_to_target(
    here_ned_m: tuple[float, float, float], target_ne_m: tuple[float, float], cfg: GuidanceConfig
) -> VelocityNed:
    """Velocity toward ``target_ne_m``, slowing within cruise/gain metres; yaw faces travel."""
    dn, de = target_ne_m[0] - here_ned_m[0], target_ne_m[1] - here_ned_m[1]
    dist = math.hypot(dn, de)
    speed = min(cfg.cruise_m_s, cfg.position_gain_per_s * dist)
    vn, ve = (speed * dn / dist, speed * de / dist) if dist > 1e-6 else (0.0, 0.0)
    climb_error = -cfg.altitude_m - here_ned_m[2]
    vd = max(-cfg.max_climb_m_s, min(cfg.max_climb_m_s, cfg.altitude_gain_per_s * climb_error))
    yaw_deg = math.degrees(math.atan2(de, dn)) if dist > 1.0 else 0.0
    return VelocityNed(vn, ve, vd, yaw_deg)
