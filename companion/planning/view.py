"""Look before you get there: the unseen ground on the route, and what a heading shows of it.

The camera is fixed to the body and the vehicle flies where it faces, so the
heading decides what the map learns next. The ``view`` critic
(:func:`companion.planning.critics.view`) prefers rollouts whose end pose has
the unseen part of the route ahead inside the camera's ground footprint,
approximated as a wedge ahead of the heading: from ``near_m`` to ``far_m``
along it, ``half_angle_rad`` either side. Each step is its own function:
:func:`route_ahead` samples the route, :func:`unseen_points` keeps what the map
has not seen, :func:`in_view` tests points against end poses. Pure, vectorised.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from companion.errors import ConfigError
from companion.mapping.planning_map import PlanningMap, sample

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class ViewConfig:
    """The camera's footprint as the planner sees it, and how much route to look at.

    Attributes:
        near_m, far_m: the footprint's extent along the heading, metres (from the
            camera model at the mission altitude,
            :func:`companion.core.camera_model.footprint_ahead_m`); ``far_m`` 0 turns
            the view critic's score to 0 everywhere.
        half_angle_rad: the footprint's half width as an angle from the heading.
        route_m: how far along the route unseen ground counts, metres.
        step_m: route sample spacing, metres.
    """

    near_m: float = 0.0
    far_m: float = 0.0
    half_angle_rad: float = math.radians(35.0)
    route_m: float = 40.0
    step_m: float = 1.0

    def __post_init__(self) -> None:
        if self.far_m < 0 or (self.far_m > 0 and self.far_m < self.near_m):
            raise ConfigError("dwa.view.far_m", "must be 0 (off) or >= near_m")
        if not 0.0 < self.half_angle_rad < math.pi / 2:
            raise ConfigError("dwa.view.half_angle_rad", "must be in (0, pi/2)")
        for name in ("route_m", "step_m"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"dwa.view.{name}", "must be > 0")

    @property
    def enabled(self) -> bool:
        return self.far_m > 0.0


def route_ahead(polyline_ne_m: Array, cfg: ViewConfig) -> Array:
    """Points every ``step_m`` along a polyline (M, 2 north/east, metres), up to
    ``route_m`` of it: (K, 2)."""
    pts = np.asarray(polyline_ne_m, dtype=np.float64).reshape(-1, 2)
    if len(pts) < 2:
        return pts
    seg = np.hypot(*np.diff(pts, axis=0).T)
    along = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.arange(0.0, min(float(along[-1]), cfg.route_m), cfg.step_m)
    return np.column_stack([np.interp(s, along, pts[:, 0]), np.interp(s, along, pts[:, 1])])


def unseen_points(pmap: PlanningMap, points_ne_m: Array) -> Array:
    """The points (K, 2) on cells the map has not seen (none for a map made from labels)."""
    if pmap.seen is None or len(points_ne_m) == 0:
        return np.zeros((0, 2))
    n, e = points_ne_m[:, 0], points_ne_m[:, 1]
    seen = sample(pmap.grid, pmap.seen, n, e, 1.0)
    return np.asarray(points_ne_m[seen < 0.5], dtype=np.float64)


def in_view(ends_ne_m: Array, yaw_rad: Array, points_ne_m: Array, cfg: ViewConfig) -> Array:
    """Share (N,) of ``points_ne_m`` (K, 2) inside the footprint wedge of each end pose
    (``ends_ne_m`` (N, 2), ``yaw_rad`` (N,)); 0 where there are no points."""
    if len(points_ne_m) == 0:
        return np.zeros(len(ends_ne_m))
    dn = points_ne_m[None, :, 0] - ends_ne_m[:, None, 0]
    de = points_ne_m[None, :, 1] - ends_ne_m[:, None, 1]
    c, s = np.cos(yaw_rad)[:, None], np.sin(yaw_rad)[:, None]
    ahead = dn * c + de * s
    across = -dn * s + de * c
    inside = (
        (ahead >= cfg.near_m)
        & (ahead <= cfg.far_m)
        & (np.abs(across) <= np.maximum(ahead, 0.0) * math.tan(cfg.half_angle_rad))
    )
    return np.asarray(inside.mean(axis=1), dtype=np.float64)
