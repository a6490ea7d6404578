"""A flight's fused map kept on disk: one ``.npz`` with a small versioned header.

What a file holds (every array (rows, cols) of the header's grid)::

    header            a JSON string: format, version, grid, site, written_by,
                      written_utc, time_s, frames, flights, origin_lat_deg/lon_deg
    cost_sum, weight, obstacle_sum, shadow_sum   float32: the CostMap's evidence
    static_obstacles  bool: the flight's own static layer (fence, no-fly, heights
                      at its altitude); a merged site map holds none
    heights_m         float32, optional: structure height above ground per cell,
                      metres (NaN: unknown)

The grid is in the NED frame of the flight that wrote it, whose origin (home) is
``origin_lat_deg``/``origin_lon_deg`` when known; :mod:`companion.mapping.site_prior`
places a saved map on another flight's grid. Pure functions but for the two that
read and write files; a file is written whole or not at all (a temporary file
beside it, then ``os.replace``). Loading checks the format, the version, every
array's presence, shape and values, and raises :class:`ConfigError` naming the
field (``site_map.<field>``).
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from dataclasses import dataclass, fields
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from companion.core.grid import GridSpec
from companion.errors import ConfigError
from companion.mapping.fusion import CostMap

F32 = npt.NDArray[np.float32]

FORMAT = "companion-site-map"
VERSION = 1
"""The file format's version; a file of another version is refused, not guessed at."""
MAX_CELLS = 16_000_000
"""A file whose grid has more cells than this is refused (4 km x 4 km at 1 m)."""
EVIDENCE = ("cost_sum", "weight", "obstacle_sum", "shadow_sum")


@dataclass(frozen=True)
class SiteMapHeader:
    """What a saved map says of itself.

    Attributes:
        site: the site (or world) name; None: not known.
        written_by: what wrote it (``companion run``, ``eval lockstep``, ``site merge``).
        written_utc: when, ISO 8601 UTC.
        time_s: the newest observation's time, seconds of the writing flight's clock.
        frames: keyframes fused into it.
        flights: how many flights' maps were merged into it (1: one flight's).
        origin_lat_deg, origin_lon_deg: the grid's NED origin (the writing flight's
            home), WGS-84 degrees; None: not known (the map is then placed as if
            its origin were the reading flight's).
        version: the format version.
    """

    site: str | None
    written_by: str
    written_utc: str
    time_s: float = 0.0
    frames: int = 0
    flights: int = 1
    origin_lat_deg: float | None = None
    origin_lon_deg: float | None = None
    version: int = VERSION

    @property
    def origin(self) -> tuple[float, float] | None:
        """(lat, lon) degrees of the grid's origin, or None."""
        if self.origin_lat_deg is None or self.origin_lon_deg is None:
            return None
        return (self.origin_lat_deg, self.origin_lon_deg)


@dataclass(frozen=True)
class SiteMap:
    """A saved map: its header, the evidence (as a CostMap, on the header's grid) and
    the structure heights per cell (metres above ground, NaN unknown; None: none)."""

    header: SiteMapHeader
    cmap: CostMap
    heights_m: F32 | None = None

    def __post_init__(self) -> None:
        g = self.cmap.grid
        if self.heights_m is not None and self.heights_m.shape != (g.rows, g.cols):
            raise ConfigError("site_map.heights_m", f"shape {self.heights_m.shape} != grid")


def utc_now() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def site_map_of(
    cmap: CostMap,
    site: str | None,
    written_by: str,
    origin: tuple[float, float] | None = None,
    heights_m: F32 | None = None,
) -> SiteMap:
    """A flight's final map as a :class:`SiteMap` (header from ``cmap``'s time and frames)."""
    lat, lon = origin if origin is not None else (None, None)
    header = SiteMapHeader(site, written_by, utc_now(), cmap.time_s, cmap.frames, 1, lat, lon)
    return SiteMap(header, cmap, heights_m)


def _header_json(site_map: SiteMap) -> str:
    g = site_map.cmap.grid
    data: dict[str, Any] = {"format": FORMAT}
    data.update({f.name: getattr(site_map.header, f.name) for f in fields(SiteMapHeader)})
    data["grid"] = {
        "origin_north_m": g.origin_north_m,
        "origin_east_m": g.origin_east_m,
        "resolution_m": g.resolution_m,
        "rows": g.rows,
        "cols": g.cols,
    }
    return json.dumps(data, sort_keys=True, allow_nan=False)


def save_site_map(path: Path, site_map: SiteMap) -> None:
    """Write ``site_map`` to ``path`` (``.npz``), atomically: a reader sees the old
    file or the new one, never a part. The directory must exist."""
    c = site_map.cmap
    arrays: dict[str, npt.NDArray[Any]] = {
        "header": np.array(_header_json(site_map)),
        **{name: np.asarray(getattr(c, name), np.float32) for name in EVIDENCE},
        "static_obstacles": np.asarray(c.static_obstacles, bool),
    }
    if site_map.heights_m is not None:
        arrays["heights_m"] = np.asarray(site_map.heights_m, np.float32)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with tmp.open("wb") as f:
            np.savez_compressed(f, **arrays)  # type: ignore[arg-type]
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _field(data: dict[str, Any], name: str, kind: type, optional: bool = False) -> Any:
    value = data.get(name)
    if value is None and optional:
        return None
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kind) or isinstance(value, bool) is not (kind is bool):
        raise ConfigError(f"site_map.{name}", f"missing or not a {kind.__name__}")
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"site_map.{name}", "must be finite")
    return value


def _grid(data: Any) -> GridSpec:
    if not isinstance(data, dict):
        raise ConfigError("site_map.grid", "missing or not a mapping")
    n0 = _field(data, "origin_north_m", float)
    e0 = _field(data, "origin_east_m", float)
    res = _field(data, "resolution_m", float)
    rows, cols = _field(data, "rows", int), _field(data, "cols", int)
    if rows * cols > MAX_CELLS:
        raise ConfigError("site_map.grid", f"{rows} x {cols} cells: more than {MAX_CELLS}")
    try:
        return GridSpec(n0, e0, res, rows, cols)
    except ConfigError as exc:
        raise ConfigError(f"site_map.{exc.field}", exc.reason) from None


def _header(raw: str) -> tuple[SiteMapHeader, GridSpec]:
    try:
        data = json.loads(raw)
    except ValueError as exc:
        raise ConfigError("site_map.header", f"not JSON: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ConfigError("site_map.format", f"not a {FORMAT} file")
    version = data.get("version")
    if version != VERSION:
        raise ConfigError("site_map.version", f"{version!r}: this companion reads {VERSION}")
    frames, flights = _field(data, "frames", int), _field(data, "flights", int)
    if frames < 0 or flights < 1:
        raise ConfigError("site_map.frames", "frames must be >= 0 and flights >= 1")
    header = SiteMapHeader(
        site=_field(data, "site", str, optional=True),
        written_by=_field(data, "written_by", str),
        written_utc=_field(data, "written_utc", str),
        time_s=_field(data, "time_s", float),
        frames=frames,
        flights=flights,
        origin_lat_deg=_field(data, "origin_lat_deg", float, optional=True),
        origin_lon_deg=_field(data, "origin_lon_deg", float, optional=True),
    )
    if (header.origin_lat_deg is None) != (header.origin_lon_deg is None):
        raise ConfigError("site_map.origin_lat_deg", "origin latitude and longitude go together")
    return header, _grid(data.get("grid"))


def _layer(files: Any, name: str, shape: tuple[int, int], dtype: type) -> npt.NDArray[Any]:
    if name not in files:
        raise ConfigError(f"site_map.{name}", "missing")
    arr = files[name]
    if arr.shape != shape:
        raise ConfigError(f"site_map.{name}", f"shape {arr.shape} != grid {shape}")
    if dtype is bool:
        if arr.dtype != np.bool_:
            raise ConfigError(f"site_map.{name}", f"dtype {arr.dtype}, not bool")
        return np.array(arr, bool)
    if not np.issubdtype(arr.dtype, np.floating):
        raise ConfigError(f"site_map.{name}", f"dtype {arr.dtype}, not float")
    return np.array(arr, np.float32)


def _check_evidence(layers: dict[str, F32]) -> None:
    w = layers["weight"]
    if not np.isfinite(w).all() or (w < 0).any():
        raise ConfigError("site_map.weight", "must be finite and >= 0")
    slack = 1e-3 * np.maximum(w, 1.0)
    for name in ("cost_sum", "obstacle_sum", "shadow_sum"):
        a = layers[name]
        # Each is a weighted sum of values in [0, 1] under the same weights.
        if not np.isfinite(a).all() or (a < -slack).any() or (a > w + slack).any():
            raise ConfigError(f"site_map.{name}", "must lie in [0, weight] in every cell")


def load_site_map(path: Path) -> SiteMap:
    """Read and check a saved map.

    Raises:
        ConfigError: ``site_map`` when the file cannot be read as an ``.npz``;
            ``site_map.<field>`` naming what is wrong inside it.
    """
    try:
        with np.load(path, allow_pickle=False) as files:
            if "header" not in files:
                raise ConfigError("site_map.header", "missing")
            header, grid = _header(str(files["header"][()]))
            shape = (grid.rows, grid.cols)
            layers = {name: _layer(files, name, shape, float) for name in EVIDENCE}
            static = _layer(files, "static_obstacles", shape, bool)
            heights = _layer(files, "heights_m", shape, float) if "heights_m" in files else None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError("site_map", f"{path}: not a readable .npz ({exc})") from None
    _check_evidence(layers)
    if heights is not None and (np.isinf(heights).any() or (heights < 0).any()):
        raise ConfigError("site_map.heights_m", "must be >= 0 (NaN: unknown)")
    cmap = CostMap(
        grid, static_obstacles=static, time_s=header.time_s, frames=header.frames, **layers
    )
    return SiteMap(header, cmap, heights)


__all__ = [
    "EVIDENCE",
    "FORMAT",
    "MAX_CELLS",
    "VERSION",
    "SiteMap",
    "SiteMapHeader",
    "load_site_map",
    "save_site_map",
    "site_map_of",
    "utc_now",
]
