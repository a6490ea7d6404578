"""Points, polygons and the geofence of a mission, in either of its frames.

A ``local_ned`` point is metres north and east of home (:class:`PointNE`), a
``global`` one WGS-84 degrees (:class:`PointGeo`); both are written as a mapping
or as a two-number list. Polygons (the fence, no-fly zones) need three vertices
and a non-zero area.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated, Any, Protocol

import numpy as np
import numpy.typing as npt
from pydantic import (
    AfterValidator,
    AllowInfNan,
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Strict,
    Tag,
    model_validator,
)
from pydantic_core import PydanticCustomError

from companion.core.geodesy import geodetic_to_ned
from mission.errors import MissionError

MAX_VERTICES = 256
MAX_LOCAL_M = 20_000.0
"""Largest |north| or |east| of a local point, metres (the flat-earth frame's reach)."""

Number = Annotated[float, Strict(), AllowInfNan(False)]
"""A finite int or float: no string, no bool, no NaN or infinity."""

MODEL_CONFIG = ConfigDict(
    extra="forbid", frozen=True, allow_inf_nan=False, hide_input_in_errors=True
)
"""Every mission model: unknown keys refused, frozen, finite numbers, no input echoed."""


def _pair_schema(schema: dict[str, Any], first: str, second: str) -> None:
    """A point's JSON Schema: the mapping, or the two-number list ``[first, second]``."""
    obj = {k: schema.pop(k) for k in list(schema) if k not in ("title", "description")}
    props = obj["properties"]
    schema["anyOf"] = [
        obj,
        {
            "type": "array",
            "prefixItems": [props[first], props[second]],
            "items": False,
            "minItems": 2,
            "maxItems": 2,
        },
    ]


def _from_pair(data: Any, first: str, second: str) -> Any:
    if isinstance(data, GeoRaw):
        data = data.value
    if isinstance(data, list | tuple):
        if len(data) != 2:
            raise PydanticCustomError(
                "point_shape", "a point is [{first}, {second}]", {"first": first, "second": second}
            )
        return {first: data[0], second: data[1]}
    if not isinstance(data, dict | BaseModel):
        raise PydanticCustomError(
            "point_type",
            "a point is [{first}, {second}] or a mapping with {first} and {second}",
            {"first": first, "second": second},
        )
    return data


_UNSET: Any = object()


class PointNE(BaseModel):
    """A point in metres north and east of home; written ``{north_m, east_m}`` or
    ``[north, east]``."""

    model_config = ConfigDict(
        **MODEL_CONFIG, json_schema_extra=lambda s: _pair_schema(s, "north_m", "east_m")
    )

    north_m: Number = Field(
        ge=-MAX_LOCAL_M, le=MAX_LOCAL_M, description="metres north of home (the EKF origin)"
    )
    east_m: Number = Field(ge=-MAX_LOCAL_M, le=MAX_LOCAL_M, description="metres east of home")

    def __init__(self, north_m: Any = _UNSET, east_m: Any = _UNSET, /, **data: Any) -> None:
        # Positional ``PointNE(north, east)`` as the dataclass it replaces took them.
        if north_m is not _UNSET:
            data["north_m"] = north_m
        if east_m is not _UNSET:
            data["east_m"] = east_m
        super().__init__(**data)

    @model_validator(mode="before")
    @classmethod
    def _pair(cls, data: Any) -> Any:
        return _from_pair(data, "north_m", "east_m")


class PointGeo(BaseModel):
    """A point of a ``global``-frame mission: WGS-84 degrees, ``{lat_deg, lon_deg}``
    or ``[lat, lon]``. It has no north/east until :meth:`Mission.to_local`."""

    model_config = ConfigDict(
        **MODEL_CONFIG, json_schema_extra=lambda s: _pair_schema(s, "lat_deg", "lon_deg")
    )

    lat_deg: Number = Field(ge=-90.0, le=90.0, description="latitude, degrees north")
    lon_deg: Number = Field(ge=-180.0, le=180.0, description="longitude, degrees east")

    @model_validator(mode="before")
    @classmethod
    def _pair(cls, data: Any) -> Any:
        return _from_pair(data, "lat_deg", "lon_deg")

    @property
    def north_m(self) -> float:
        """Always raises: a global point must be resolved first (:meth:`Mission.to_local`)."""
        raise MissionError("frame", "a global-frame point has no north_m: use Mission.to_local")

    @property
    def east_m(self) -> float:
        """Always raises, as :attr:`north_m`."""
        raise MissionError("frame", "a global-frame point has no east_m: use Mission.to_local")


@dataclass(frozen=True)
class GeoRaw:
    """A raw point of a global-frame document, marked so that it validates as PointGeo."""

    value: Any


def _point_kind(value: Any) -> str:
    return "geo" if isinstance(value, GeoRaw | PointGeo) else "ne"


Point = Annotated[
    Annotated[PointNE, Tag("ne")] | Annotated[PointGeo, Tag("geo")],
    Discriminator(_point_kind),
]
"""A point in the mission's frame: PointNE (``local_ned``) or PointGeo (``global``)."""
POINT_TAGS = frozenset({"ne", "geo"})


class _NE(Protocol):
    @property
    def north_m(self) -> float: ...
    @property
    def east_m(self) -> float: ...


def point_in_polygon(point: _NE, polygon: Sequence[_NE]) -> bool:
    """Even-odd rule, in metres north/east."""
    return _inside((point.north_m, point.east_m), [(p.north_m, p.east_m) for p in polygon])


def _inside(point: tuple[float, float], polygon: Sequence[tuple[float, float]]) -> bool:
    inside = False
    n = len(polygon)
    pn, pe = point
    for i in range(n):
        (an, ae), (bn, be) = polygon[i], polygon[(i + 1) % n]
        if (ae > pe) != (be > pe):
            t = (pe - ae) / (be - ae)
            if pn < an + t * (bn - an):
                inside = not inside
    return inside


def inside_all(
    points: npt.NDArray[np.float64], polygon: Sequence[tuple[float, float]]
) -> list[bool]:
    """:func:`_inside` for every (north, east) row of ``points`` at once (the largest
    document holds thousands of vertices and hundreds of targets)."""
    poly = np.asarray(polygon, np.float64)
    an, ae = poly[:, 0], poly[:, 1]
    bn, be = np.roll(an, -1), np.roll(ae, -1)
    pn, pe = points[:, 0:1], points[:, 1:2]
    crosses = (ae > pe) != (be > pe)
    # Edges that do not cross the point's east line give inf/nan here, masked out.
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (pe - ae) / (be - ae)
        hits = crosses & (pn < an + t * (bn - an))
    return [bool(x) for x in np.count_nonzero(hits, axis=1) % 2 == 1]


def metres(points: Sequence[PointNE | PointGeo], ref: PointGeo | None) -> list[tuple[float, float]]:
    """North/east metres of ``points``: as they are, or (global) about ``ref``: the
    flat-earth map is affine, so inclusion and zero area are the same either way."""
    out: list[tuple[float, float]] = []
    for p in points:
        if isinstance(p, PointGeo):
            assert ref is not None
            n, e, _ = geodetic_to_ned(p.lat_deg, p.lon_deg, 0.0, ref.lat_deg, ref.lon_deg, 0.0)
            out.append((n, e))
        else:
            out.append((p.north_m, p.east_m))
    return out


def _nonzero_area(polygon: tuple[PointNE | PointGeo, ...]) -> tuple[PointNE | PointGeo, ...]:
    first = polygon[0]
    pts = metres(polygon, first if isinstance(first, PointGeo) else None)
    area2 = sum(a[0] * b[1] - b[0] * a[1] for a, b in zip(pts, pts[1:] + pts[:1], strict=True))
    if abs(area2) < 1e-6:
        raise PydanticCustomError("polygon_area", "polygon has zero area")
    return polygon


Polygon = Annotated[
    tuple[Point, ...],
    Field(min_length=3, max_length=MAX_VERTICES, description="vertices, at least 3"),
    AfterValidator(_nonzero_area),
]


class Geofence(BaseModel):
    """Where the vehicle may be: inside ``polygon``, at most ``max_altitude_m`` above home."""

    model_config = MODEL_CONFIG

    polygon: Polygon
    max_altitude_m: Number = Field(
        default=120.0, ge=2.0, le=500.0, description="the ceiling, metres above home"
    )

    def __init__(self, polygon: Any = _UNSET, max_altitude_m: Any = _UNSET, /, **data: Any) -> None:
        # Positional ``Geofence(polygon, ceiling)`` as the dataclass it replaces took them.
        if polygon is not _UNSET:
            data["polygon"] = polygon
        if max_altitude_m is not _UNSET:
            data["max_altitude_m"] = max_altitude_m
        super().__init__(**data)


__all__ = [
    "MAX_LOCAL_M",
    "MODEL_CONFIG",
    "POINT_TAGS",
    "GeoRaw",
    "Geofence",
    "Number",
    "Point",
    "PointGeo",
    "PointNE",
    "Polygon",
    "inside_all",
    "metres",
    "point_in_polygon",
]
