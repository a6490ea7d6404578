"""The world format: a folder that describes a site, generated or surveyed.

::

    WORLD/
      world.yaml   name, metres_per_pixel, origin (lat/lon/alt of the south-west
                   corner), size, unreliable classes, GPS-shadow settings,
                   buildings, drift-model parameters
      ortho.png    RGB orthophoto, north up
      labels.png   one uint8 class index per pixel (23 SDD classes), north up
      heights.png  optional: uint16 height above ground in centimetres

World frame: metres, x north, y east, origin at the south-west corner of the
images, ground at z = 0. The images are a grid of :mod:`companion.core.grid`
stored north up: pixel (row r, column c) is cell (H - 1 - r, c) and covers the
square whose centre is north = (H - r - 0.5) * mpp, east = (c + 0.5) * mpp.

What a world file leaves out of its unreliable classes and GPS-shadow
settings comes from :data:`companion.core.reliability.DEFAULT_SITE`.

Fill one from a real site: orthophoto and a label raster of the same size
(e.g. from a GIS export), the metres per pixel, the corner's coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import yaml

from companion.core.grid import GridSpec, from_north_up
from companion.core.reliability import DEFAULT_SITE
from companion.core.taxonomy import INDEX, NAMES, NUM_CLASSES

U8 = npt.NDArray[np.uint8]


class WorldError(ValueError):
    """A world folder that cannot be used; ``field`` names what is wrong."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason


@dataclass(frozen=True)
class DriftParams:
    """Random-walk drift of the position estimate, metres per sqrt(second).

    The walk's rate is ``vo_bad_rate`` where the camera sees unreliable
    ground and ``vo_good_rate`` over good texture, interpolated by the share
    of the view that is unreliable; inside a GPS shadow ``gps_shadow_rate``
    adds to it and the GPS accuracy fields degrade to ``gps_shadow_eph_m``.
    ``gps_pull_per_s`` is how fast a healthy GPS pulls the estimate back.
    """

    vo_good_rate: float = 0.02
    vo_bad_rate: float = 0.35
    gps_shadow_rate: float = 0.4
    gps_eph_m: float = 0.7
    gps_shadow_eph_m: float = 6.0
    gps_pull_per_s: float = 0.05

    def __post_init__(self) -> None:
        for name in ("vo_good_rate", "vo_bad_rate", "gps_shadow_rate", "gps_pull_per_s"):
            if getattr(self, name) < 0:
                raise WorldError(f"drift.{name}", "must be >= 0")
        if not (self.gps_eph_m > 0 and self.gps_shadow_eph_m > 0):
            raise WorldError("drift.gps_eph_m", "must be > 0")


@dataclass(frozen=True)
class Building:
    polygon_ne_m: tuple[tuple[float, float], ...]
    height_m: float


@dataclass(frozen=True)
class World:
    """A loaded world. ``labels``/``ortho``/``heights_m`` are north-up images."""

    name: str
    metres_per_pixel: float
    origin_lat_deg: float
    origin_lon_deg: float
    origin_alt_m: float
    unreliable_classes: frozenset[int]
    shadow_height_m: float
    shadow_radius_m: float
    drift: DriftParams
    labels: U8
    ortho: U8
    heights_m: npt.NDArray[np.float32]
    buildings: tuple[Building, ...] = ()
    preset: str = "custom"
    seed: int | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def size_north_m(self) -> float:
        return float(self.labels.shape[0]) * self.metres_per_pixel

    @property
    def size_east_m(self) -> float:
        return float(self.labels.shape[1]) * self.metres_per_pixel

    @property
    def grid(self) -> GridSpec:
        """The images' grid: origin at the south-west corner, one cell per pixel."""
        return GridSpec(0.0, 0.0, self.metres_per_pixel, *self.labels.shape)

    def pixel_of(
        self, north_m: npt.ArrayLike, east_m: npt.ArrayLike
    ) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp], npt.NDArray[np.bool_]]:
        """Image (row, col) of world points (metres) and whether they fall inside."""
        grid = self.grid
        i, j, inside = grid.cells(north_m, east_m)
        return grid.north_up_row(i), j, inside

    def labels_at_cells(
        self, grid: GridSpec, home_ne_m: tuple[float, float]
    ) -> tuple[U8, npt.NDArray[np.bool_]]:
        """The label under each cell centre of ``grid`` (a map whose NED origin, home,
        lies at world metres ``home_ne_m``), and which centres fall on the world; a cell
        off the world reads the nearest edge pixel's label (mask it with the second)."""
        ii, jj = np.mgrid[0 : grid.rows, 0 : grid.cols]
        north, east = grid.centre(ii, jj)
        row, col, inside = self.pixel_of(north + home_ne_m[0], east + home_ne_m[1])
        h, w = self.labels.shape
        labels = self.labels[np.clip(row, 0, h - 1), np.clip(col, 0, w - 1)]
        return np.asarray(labels, np.uint8), np.asarray(inside, np.bool_)

    def labels_grid(self) -> U8:
        """Labels with row 0 at the south edge (the planning grid's convention)."""
        return from_north_up(self.labels)

    def shadow_mask(self) -> npt.NDArray[np.bool_]:
        """North-up mask of ground within ``shadow_radius_m`` of buildings taller than
        ``shadow_height_m`` (their GPS shadow), including the buildings."""
        tall = self.heights_m >= self.shadow_height_m
        if not tall.any() or self.shadow_radius_m <= 0:
            return tall
        dist = cv2.distanceTransform((~tall).astype(np.uint8), cv2.DIST_L2, 5)
        return dist * self.metres_per_pixel <= self.shadow_radius_m

    def unreliable_mask(self) -> npt.NDArray[np.bool_]:
        """North-up mask of ground where localisation is unreliable, by the world's
        own definition: its unreliable classes plus the GPS shadow."""
        classes = np.isin(self.labels, sorted(self.unreliable_classes))
        return classes | self.shadow_mask()


def _read_png(path: Path, flags: int) -> npt.NDArray[Any]:
    img = cv2.imread(str(path), flags)
    if img is None:
        raise WorldError(path.name, "missing or not an image")
    return img


def load_world(folder: Path) -> World:
    """Read and check a world folder."""
    meta_path = folder / "world.yaml"
    if not meta_path.exists():
        raise WorldError("world.yaml", f"not found in {folder}")
    meta = yaml.safe_load(meta_path.read_text()) or {}
    try:
        mpp = float(meta["metres_per_pixel"])
        origin = meta.get("origin", {})
        unreliable = meta.get(
            "unreliable_classes", [NAMES[i] for i in sorted(DEFAULT_SITE.unreliable_classes)]
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise WorldError("world.yaml", f"missing or bad field: {exc}") from exc
    if not mpp > 0:
        raise WorldError("metres_per_pixel", "must be > 0")
    unknown = [n for n in unreliable if n not in INDEX]
    if unknown:
        raise WorldError("unreliable_classes", f"unknown classes {unknown}")
    labels = _read_png(folder / "labels.png", cv2.IMREAD_UNCHANGED)
    if labels.ndim != 2 or labels.dtype != np.uint8:
        raise WorldError("labels.png", "must be single-channel uint8")
    if labels.max() >= NUM_CLASSES:
        raise WorldError("labels.png", f"class index {int(labels.max())} >= {NUM_CLASSES}")
    ortho = np.asarray(
        cv2.cvtColor(_read_png(folder / "ortho.png", cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB),
        dtype=np.uint8,
    )
    if ortho.shape[:2] != labels.shape:
        raise WorldError("ortho.png", f"size {ortho.shape[:2]} != labels {labels.shape}")
    heights_path = folder / "heights.png"
    if heights_path.exists():
        raw = _read_png(heights_path, cv2.IMREAD_UNCHANGED)
        if raw.shape != labels.shape:
            raise WorldError("heights.png", "size differs from labels.png")
        heights = raw.astype(np.float32) / 100.0
    else:
        heights = np.zeros(labels.shape, np.float32)
    buildings = tuple(
        Building(tuple((float(p[0]), float(p[1])) for p in b["polygon"]), float(b["height_m"]))
        for b in meta.get("buildings", [])
    )
    shadow = meta.get("gps_shadow", {})
    return World(
        name=str(meta.get("name", folder.name)),
        metres_per_pixel=mpp,
        origin_lat_deg=float(origin.get("lat_deg", 0.0)),
        origin_lon_deg=float(origin.get("lon_deg", 0.0)),
        origin_alt_m=float(origin.get("alt_m", 0.0)),
        unreliable_classes=frozenset(INDEX[n] for n in unreliable),
        shadow_height_m=float(shadow.get("min_height_m", DEFAULT_SITE.gps_shadow_min_height_m)),
        shadow_radius_m=float(shadow.get("radius_m", DEFAULT_SITE.gps_shadow_radius_m)),
        drift=DriftParams(**meta.get("drift", {})),
        labels=labels,
        ortho=ortho,
        heights_m=heights,
        buildings=buildings,
        preset=str(meta.get("preset", "custom")),
        seed=meta.get("seed"),
    )


def save_world(world: World, folder: Path) -> None:
    """Write a world folder (PNG images are written losslessly and deterministically)."""
    folder.mkdir(parents=True, exist_ok=True)
    meta = {
        "name": world.name,
        "preset": world.preset,
        "seed": None if world.seed is None else int(world.seed),
        "metres_per_pixel": float(world.metres_per_pixel),
        "size_m": {"north": world.size_north_m, "east": world.size_east_m},
        "origin": {
            "lat_deg": world.origin_lat_deg,
            "lon_deg": world.origin_lon_deg,
            "alt_m": world.origin_alt_m,
        },
        "unreliable_classes": [NAMES[i] for i in sorted(world.unreliable_classes)],
        "gps_shadow": {"min_height_m": world.shadow_height_m, "radius_m": world.shadow_radius_m},
        "drift": {k: getattr(world.drift, k) for k in DriftParams.__dataclass_fields__},
        "buildings": [
            {
                "polygon": [[round(float(x), 3) for x in p] for p in b.polygon_ne_m],
                "height_m": round(float(b.height_m), 2),
            }
            for b in world.buildings
        ],
    }
    (folder / "world.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    png = [cv2.IMWRITE_PNG_COMPRESSION, 9]
    cv2.imwrite(str(folder / "labels.png"), world.labels, png)
    cv2.imwrite(str(folder / "ortho.png"), cv2.cvtColor(world.ortho, cv2.COLOR_RGB2BGR), png)
    if world.heights_m.any():
        cm = np.clip(np.round(world.heights_m * 100.0), 0, 65535).astype(np.uint16)
        cv2.imwrite(str(folder / "heights.png"), cm, png)
