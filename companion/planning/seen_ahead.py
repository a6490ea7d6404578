"""Never outrun the map: how far ahead the ground has been seen, and how fast that allows.

The camera reports ground a perception delay after it enters the view (the
frame period, the keyframe gate, the segmentation, the map update). The
vehicle must be able to stop, or turn away, inside ground it has already
seen along its heading, so a heading whose seen stretch is ``d`` metres is
flown no faster than the speed ``v`` with

    v * delay + v**2 / (2 * decel) = d

(the distance flown while the news is on its way, plus the braking distance).
Each step is its own function: :func:`seen_ahead_m` marches rays over the
planning map's ``seen`` layer, :func:`stopping_speed_m_s` solves the equation,
:func:`bound_speeds` clips the local planner's samples. Pure and vectorised.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from companion.errors import ConfigError
from companion.mapping.planning_map import PlanningMap, sample

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SeenSpeedConfig:
    """The speed bound from the ground seen ahead.

    Attributes:
        enabled: False flies at the window's speeds whatever has been seen.
        perception_delay_s: seconds from ground entering the view to it being in the
            map (frame period + gate + segmentation + fusion; the learned gate
            segments about one frame in ten at 10 Hz, so about a second).
        blind_m: unseen ground nearer than this along a heading, metres, does not end
            the seen stretch: the strip between the vehicle and the near edge of a
            forward-tilted camera's footprint, which the camera cannot see from here
            (it was seen on the way, or will never be).
        range_m: how far the rays look, metres; a heading seen this far is not bounded
            below the speed this distance allows.
        step_m: ray sample spacing, metres (about the map's cell).
    """

    enabled: bool = True
    perception_delay_s: float = 1.0
    blind_m: float = 0.0
    range_m: float = 40.0
    step_m: float = 0.5

    def __post_init__(self) -> None:
        for name in ("perception_delay_s", "blind_m"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"dwa.seen.{name}", "must be >= 0")
        for name in ("range_m", "step_m"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"dwa.seen.{name}", "must be > 0")


def seen_ahead_m(
    pmap: PlanningMap, north_m: float, east_m: float, yaw_rad: Array, cfg: SeenSpeedConfig
) -> Array:
    """Metres of seen ground along each heading (radians, any shape) from the vehicle:
    the distance to the first unseen sample beyond ``blind_m`` (``range_m`` when
    none is). Off the map counts as unseen; a map without a ``seen`` layer (made from
    labels) is seen everywhere on it."""
    yaw = np.asarray(yaw_rad, dtype=np.float64)
    s = np.arange(cfg.step_m / 2.0, cfg.range_m, cfg.step_m)
    pn = north_m + np.cos(yaw)[..., None] * s
    pe = east_m + np.sin(yaw)[..., None] * s
    if pmap.seen is None:
        known = pmap.grid.cells(pn, pe)[2]  # on the map
    else:
        known = sample(pmap.grid, pmap.seen, pn, pe, 0.0) > 0.5
    ends = ~(known | (s < cfg.blind_m))
    first = np.argmax(ends, axis=-1)
    distance = np.where(ends.any(axis=-1), s[first] - cfg.step_m / 2.0, cfg.range_m)
    return np.asarray(distance, dtype=np.float64)


def stopping_speed_m_s(distance_m: Array, delay_s: float, decel_m_s2: float) -> Array:
    """The speed (m/s) from which the vehicle stops within ``distance_m`` metres, having
    flown on for ``delay_s`` seconds first: the positive root of
    v delay + v**2 / (2 decel) = distance."""
    d = np.maximum(np.asarray(distance_m, dtype=np.float64), 0.0)
    a, t = decel_m_s2, delay_s
    return np.asarray(a * (np.sqrt(t * t + 2.0 * d / a) - t), dtype=np.float64)


def bound_speeds(
    speed_m_s: Array,
    yawrate_rad_s: Array,
    floor_m_s: float,
    pmap: PlanningMap,
    north_m: float,
    east_m: float,
    yaw_rad: float,
    dt_s: float,
    decel_m_s2: float,
    cfg: SeenSpeedConfig,
) -> tuple[Array, Array]:
    """The samples' speeds clipped to what the ground seen along each one's heading
    after one period allows, never below ``floor_m_s`` (the slowest the vehicle can be
    by then: braking harder is not possible); and each sample's limit (m/s)."""
    rates, which = np.unique(yawrate_rad_s, return_inverse=True)
    seen = seen_ahead_m(pmap, north_m, east_m, yaw_rad + rates * dt_s, cfg)
    limit = stopping_speed_m_s(seen, cfg.perception_delay_s, decel_m_s2)[which]
    return np.maximum(np.minimum(speed_m_s, limit), floor_m_s), limit
