"""The flight log's payloads built from the app's values: ``/planner``, ``/setpoints``
and ``/costmap`` (the channels' fields: :mod:`companion.runtime.flightlog`)."""

from __future__ import annotations

import math
from dataclasses import asdict, is_dataclass
from typing import Any

import numpy as np

from companion.mapping.planning_map import PlanningMap
from companion.planning.planner import PlannerOutput
from companion.runtime.autopilot import BodyVelocity
from companion.runtime.flightlog import encode_png_b64


def candidate(c: Any) -> dict[str, Any]:
    """One of the planner's best candidates (a dataclass or a plain object) as log
    fields: its speed as ``forward_m_s``, its yaw rate in degrees per second, its
    numbers as floats and its per-critic ``scores``."""
    raw = asdict(c) if is_dataclass(c) and not isinstance(c, type) else dict(vars(c))
    out: dict[str, Any] = {}
    for key, value in raw.items():
        if key == "speed_m_s":
            out["forward_m_s"] = float(value)
        elif key == "yawrate_rad_s":
            out["yawspeed_deg_s"] = math.degrees(float(value))
        elif isinstance(value, dict):
            out[key] = {str(k): float(v) for k, v in value.items()}
        elif isinstance(value, int | float):
            out[key] = float(value)
    out.setdefault("total", out.get("objective", 0.0))
    if "scores" not in out:
        out["scores"] = {
            k: v
            for k, v in out.items()
            if k not in ("forward_m_s", "yawspeed_deg_s", "total", "objective")
            and isinstance(v, float)
        }
    return out


def planner_payload(time_s: float, kind: str, out: PlannerOutput) -> dict[str, Any]:
    """``/planner``: one cycle's decision (as the planner made it, before the
    inadmissible -> zero rule) at vehicle seconds ``time_s``."""
    d = out.decision
    return {
        "time_s": time_s,
        "kind": kind,
        "forward_m_s": d.speed_m_s,
        "yawspeed_deg_s": math.degrees(d.yawrate_rad_s),
        "admissible": d.reason is None,
        "reason": d.reason,
        "cycle_ms": out.cycle_s * 1000.0,
        "replanned": out.replanned,
        "replan_reason": out.replan_reason,
        "seen_ahead_m": d.seen_ahead_m,
        "speed_limit_m_s": d.speed_limit_m_s,
        "target_north_m": out.target_ne_m[0],
        "target_east_m": out.target_ne_m[1],
        "top": [candidate(c) for c in d.best[:3]],
    }


def setpoint_payload(
    time_s: float, setpoint: BodyVelocity, source: str, command_age_s: float | None
) -> dict[str, Any]:
    """``/setpoints``: one sent setpoint, its source and its command's age (seconds;
    None: no command)."""
    return {
        "time_s": time_s,
        "forward_m_s": setpoint.forward_m_s,
        "right_m_s": setpoint.right_m_s,
        "down_m_s": setpoint.down_m_s,
        "yawspeed_deg_s": setpoint.yawspeed_deg_s,
        "source": source,
        "command_age_s": command_age_s,
    }


def _png_b64(image: np.ndarray[Any, np.dtype[np.uint8]]) -> str:
    try:
        return encode_png_b64(image)
    except ValueError:
        return ""  # a snapshot that cannot be encoded is left out, never the flight


def map_pngs(pmap: PlanningMap) -> tuple[str, str]:
    """The planning cost (0-255 grey) and the obstacles as base64 PNGs, row 0 south."""
    cost = (np.clip(pmap.cost, 0.0, 1.0) * 255).astype(np.uint8)
    return _png_b64(cost), _png_b64(pmap.obstacles.astype(np.uint8) * 255)


def costmap_payload(time_s: float, pmap: PlanningMap) -> dict[str, Any]:
    """``/costmap``: a planning-map snapshot (PNG encoding is CPU work: call it off the
    event loop)."""
    g = pmap.grid
    cost_png, obstacle_png = map_pngs(pmap)
    return {
        "time_s": time_s,
        "origin_north_m": g.origin_north_m,
        "origin_east_m": g.origin_east_m,
        "resolution_m": g.resolution_m,
        "rows": g.rows,
        "cols": g.cols,
        "cost_png_b64": cost_png,
        "obstacle_png_b64": obstacle_png,
    }


__all__ = ["candidate", "costmap_payload", "map_pngs", "planner_payload", "setpoint_payload"]
