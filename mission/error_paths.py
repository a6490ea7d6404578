"""pydantic's validation errors as the document's own field paths.

``goal.north_m`` for a point written as a mapping, ``waypoints[2][1]`` for one
written ``[north, east]``; the tag a point union adds to pydantic's location is
dropped; ``<document>`` for the document as a whole.
"""

from __future__ import annotations

from typing import Any

from pydantic import ValidationError

from mission.errors import FieldError, MissionRejected
from mission.points import POINT_TAGS

# Where a tagged point union puts its tag into pydantic's location, by field.
_TAG_AT = {"goal": 1, "waypoints": 2, "geofence": 3, "no_fly": 3}
_PAIR_INDEX = {"north_m": 0, "east_m": 1, "lat_deg": 0, "lon_deg": 1}


def _path(loc: tuple[int | str, ...], raw: Any) -> str:
    """pydantic's location as ``a.b[0][1]``, written as the document wrote it: a
    point given as ``[n, e]`` names its element by index."""
    parts = list(loc)
    if parts and isinstance(parts[0], str):
        at = _TAG_AT.get(parts[0])
        if at is not None and len(parts) > at and parts[at] in POINT_TAGS:
            del parts[at]
    out, node = "", raw
    for part in parts:
        if part == "[key]":
            continue
        if isinstance(part, int):
            out += f"[{part}]"
            node = node[part] if isinstance(node, list) and 0 <= part < len(node) else None
        elif isinstance(node, list) and len(node) == 2 and part in _PAIR_INDEX:
            index = _PAIR_INDEX[part]
            out += f"[{index}]"
            node = node[index]
        else:
            out += f".{part}" if out else part
            node = node.get(part) if isinstance(node, dict) else None
    return out or "<document>"


def field_errors(exc: ValidationError, raw: Any) -> list[FieldError]:
    """Every error of ``exc`` at its path in ``raw`` (the validated data)."""
    out: list[FieldError] = []
    for err in exc.errors(include_url=False, include_input=False):
        cause = (err.get("ctx") or {}).get("error")
        if isinstance(cause, MissionRejected):
            out.extend(cause.errors)
            continue
        kind = err["type"]
        if kind == "extra_forbidden":
            reason = "unknown key"
        elif kind == "missing":
            reason = "is required"
        else:
            reason = str(err["msg"]).removeprefix("Value error, ")
        out.append(FieldError(_path(tuple(err["loc"]), raw), reason))
    return out


__all__ = ["field_errors"]
