"""Seeded procedural worlds of the paper's two kinds, Baxall (village) and Singapore (bay).

Everything is drawn from one ``numpy.random.Generator`` seeded by the caller,
with OpenCV's integer rasteriser, so the same seed, preset and size give the
same bytes. Labels are drawn first (layer by layer, later layers on top);
the orthophoto is then textured per class – base colour, multi-scale noise,
structure (mowing stripes, roof tiles, road markings, water ripples and
glints) and cast shadows – so that segmenting it is not a colour lookup.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt

from companion.core.reliability import SITES
from companion.core.sitemap import Building, DriftParams, World
from companion.core.taxonomy import INDEX

U8 = npt.NDArray[np.uint8]
C = INDEX

PRESETS = ("baxall", "singapore", "random")


def _noise(
    rng: np.random.Generator, shape: tuple[int, int], scale_px: float
) -> npt.NDArray[np.float32]:
    """Smooth noise in [-1, 1] with features of about ``scale_px`` pixels."""
    h, w = shape
    sh, sw = max(2, int(h / scale_px) + 2), max(2, int(w / scale_px) + 2)
    coarse = rng.uniform(-1, 1, (sh, sw)).astype(np.float32)
    return cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC).clip(-1, 1)


def _poly(img: U8, pts: npt.NDArray[np.float64], value: int) -> None:
    cv2.fillPoly(img, [np.round(pts).astype(np.int32)], int(value))


def _rect(cx: float, cy: float, w: float, h: float, angle: float) -> npt.NDArray[np.float64]:
    box = cv2.boxPoints(((cx, cy), (w, h), math.degrees(angle)))
    return np.asarray(box, np.float64)


class _Canvas:
    """Label raster plus bookkeeping of what was drawn (in pixels)."""

    def __init__(self, size_px: int, mpp: float, rng: np.random.Generator) -> None:
        self.n, self.mpp, self.rng = size_px, mpp, rng
        self.labels = np.full((size_px, size_px), C["grass"], np.uint8)
        self.heights = np.zeros((size_px, size_px), np.float32)
        self.roads: list[tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], float]] = []
        self.buildings: list[Building] = []
        self.roof_ids = np.zeros((size_px, size_px), np.int32)

    def px(self, metres: float) -> float:
        return metres / self.mpp

    def road(self, p0: tuple[float, float], p1: tuple[float, float], width_m: float) -> None:
        a, b = np.array(p0, float), np.array(p1, float)
        cv2.line(
            self.labels,
            tuple(np.round(a).astype(int)),
            tuple(np.round(b).astype(int)),
            C["paved-area"],
            max(1, round(self.px(width_m))),
        )
        self.roads.append((a, b, width_m))

    def building(
        self,
        cx: float,
        cy: float,
        w_m: float,
        h_m: float,
        angle: float,
        height_m: float,
        roof_id: int,
    ) -> None:
        pts = _rect(cx, cy, self.px(w_m), self.px(h_m), angle)
        _poly(self.labels, pts, C["wall"])
        inner = _rect(
            cx, cy, self.px(w_m) - 2 * self.px(0.5), self.px(h_m) - 2 * self.px(0.5), angle
        )
        _poly(self.labels, inner, C["roof"])
        mask = np.zeros_like(self.labels)
        _poly(mask, pts, 1)
        self.heights[mask > 0] = height_m
        self.roof_ids[mask > 0] = roof_id
        ne = [((self.n - p[1]) * self.mpp, p[0] * self.mpp) for p in pts]
        self.buildings.append(Building(tuple(ne), height_m))

    def free(self, pts: npt.NDArray[np.float64], allowed: tuple[int, ...]) -> bool:
        mask = np.zeros_like(self.labels)
        _poly(mask, pts, 1)
        inside = self.labels[mask > 0]
        return inside.size > 0 and bool(np.isin(inside, allowed).all())


def _baxall(cv: _Canvas) -> None:
    rng, n = cv.rng, cv.n
    # Two crossing village roads and a lane.
    y = n * rng.uniform(0.35, 0.55)
    cv.road((0, y), (n, y + rng.uniform(-0.1, 0.1) * n), 7.0)
    x = n * rng.uniform(0.3, 0.6)
    cv.road((x, 0), (x + rng.uniform(-0.15, 0.15) * n, n), 6.0)
    cv.road((0, n * rng.uniform(0.75, 0.9)), (n * 0.5, n * rng.uniform(0.8, 0.95)), 4.0)
    # Dirt and gravel paths.
    for kind in ("dirt", "gravel", "dirt"):
        pts = np.cumsum(rng.normal(0, n * 0.08, (6, 2)), axis=0) + rng.uniform(0, n, 2)
        cv2.polylines(
            cv.labels, [np.round(pts).astype(np.int32)], False, C[kind], max(1, int(cv.px(2.0)))
        )
    # A pond.
    cx, cy = rng.uniform(0.15, 0.85, 2) * n
    cv2.ellipse(
        cv.labels,
        (int(cx), int(cy)),
        (int(cv.px(rng.uniform(8, 14))), int(cv.px(rng.uniform(5, 9)))),
        float(rng.uniform(0, 180)),
        0,
        360,
        C["water"],
        -1,
    )
    # Houses along the roads, each with a garden, a fence and parked cars.
    roof = 1
    for a, b, width in list(cv.roads):
        d = (b - a) / np.linalg.norm(b - a)
        normal = np.array([-d[1], d[0]])
        length = float(np.linalg.norm(b - a))
        for s in np.arange(cv.px(8), length - cv.px(8), cv.px(rng.uniform(16, 22))):
            for side in (-1, 1):
                if rng.random() < 0.25:
                    continue
                w, h = rng.uniform(8, 12), rng.uniform(7, 10)
                off = cv.px(width / 2 + rng.uniform(4, 7)) + cv.px(h / 2)
                c = a + d * s + side * normal * off
                angle = math.atan2(d[1], d[0])
                _rect(c[0], c[1], cv.px(w), cv.px(h), angle)
                garden = _rect(
                    c[0] + side * normal[0] * cv.px(h * 0.4),
                    c[1] + side * normal[1] * cv.px(h * 0.4),
                    cv.px(w + 6),
                    cv.px(h + 8),
                    angle,
                )
                if not cv.free(garden, (C["grass"], C["dirt"], C["gravel"])):
                    continue
                _poly(cv.labels, garden, C["vegetation"] if rng.random() < 0.3 else C["grass"])
                cv2.polylines(
                    cv.labels,
                    [np.round(garden).astype(np.int32)],
                    True,
                    C["fence"],
                    max(1, int(cv.px(0.3))),
                )
                for corner in garden:
                    cv2.circle(
                        cv.labels,
                        tuple(np.round(corner).astype(int)),
                        max(1, int(cv.px(0.3))),
                        C["fence-pole"],
                        -1,
                    )
                cv.building(c[0], c[1], w, h, angle, float(rng.uniform(6, 10)), roof)
                roof += 1
                if rng.random() < 0.6:
                    win = _rect(
                        c[0] + d[0] * cv.px(w * 0.2),
                        c[1] + d[1] * cv.px(w * 0.2),
                        cv.px(1.2),
                        cv.px(1.0),
                        angle,
                    )
                    _poly(cv.labels, win, C["window"])
                door = a + d * s + side * normal * (cv.px(width / 2 + 3.5))
                cv2.circle(
                    cv.labels,
                    tuple(np.round(door).astype(int)),
                    max(1, int(cv.px(0.6))),
                    C["door"],
                    -1,
                )
                if rng.random() < 0.7:
                    car_c = (
                        a
                        + d * (s + cv.px(rng.uniform(-5, 5)))
                        + side * normal * cv.px(width / 2 - 1.2)
                    )
                    _poly(
                        cv.labels,
                        _rect(car_c[0], car_c[1], cv.px(4.5), cv.px(1.9), angle),
                        C["car"],
                    )
    # Trees and bushes on grass; a few people and a dog; an AR marker.
    for _ in range(int(n * n * cv.mpp**2 / 150)):
        cx, cy = rng.uniform(0, n, 2)
        if cv.labels[int(cy), int(cx)] != C["grass"]:
            continue
        r = cv.px(rng.uniform(1.5, 4.0))
        kind = rng.choice([C["tree"], C["tree"], C["vegetation"], C["bald-tree"]])
        cv2.circle(cv.labels, (int(cx), int(cy)), int(r), int(kind), -1)
    for kind, count, radius in (
        ("person", 6, 0.35),
        ("dog", 1, 0.3),
        ("bicycle", 2, 0.6),
        ("rocks", 4, 1.0),
    ):
        for _ in range(count):
            cx, cy = rng.uniform(0, n, 2)
            cv2.circle(cv.labels, (int(cx), int(cy)), max(1, int(cv.px(radius))), C[kind], -1)
    m = rng.uniform(0.1, 0.9, 2) * n
    cv2.rectangle(
        cv.labels,
        (int(m[0]), int(m[1])),
        (int(m[0] + cv.px(1.0)), int(m[1] + cv.px(1.0))),
        C["ar-marker"],
        -1,
    )


def _singapore(cv: _Canvas) -> None:
    rng, n = cv.rng, cv.n
    # The bay: water over the east side with a wavy shoreline, a promenade along it.
    shore = n * rng.uniform(0.72, 0.8)
    rows = np.arange(n)
    wave = shore + n * 0.06 * np.sin(
        rows / n * 2 * math.pi * rng.uniform(0.8, 1.6) + rng.uniform(0, 6)
    )
    cols = np.arange(n)[None, :]
    cv.labels[cols >= wave[:, None]] = C["water"]
    prom = (cols >= wave[:, None] - cv.px(8)) & (cols < wave[:, None])
    cv.labels[prom] = C["paved-area"]
    # A road grid on land.
    step = cv.px(rng.uniform(55, 70))
    for x in np.arange(step * 0.5, shore - cv.px(10), step):
        cv.road((x, 0), (x, n), 10.0)
    for y in np.arange(step * 0.5, n, step):
        cv.road((0, y), (shore - cv.px(12), y), 10.0)
    # High-rise blocks between the roads, parks in some; pools beside towers.
    roof = 1
    for x in np.arange(step * 0.5, shore - cv.px(10), step):
        for y in np.arange(step * 0.5, n, step):
            cx, cy = x + step / 2, y + step / 2
            if cx > shore - cv.px(15):
                continue
            if rng.random() < 0.45:
                park = _rect(cx, cy, step - cv.px(14), step - cv.px(14), 0.0)
                _poly(cv.labels, park, C["grass"])
                for _ in range(12):
                    tx, ty = (
                        cx + rng.uniform(-0.35, 0.35) * step,
                        cy + rng.uniform(-0.35, 0.35) * step,
                    )
                    cv2.circle(
                        cv.labels, (int(tx), int(ty)), int(cv.px(rng.uniform(2, 4))), C["tree"], -1
                    )
                continue
            block = _rect(cx, cy, step - cv.px(14), step - cv.px(14), 0.0)
            _poly(cv.labels, block, C["paved-area"] if rng.random() < 0.5 else C["vegetation"])
            size = rng.uniform(20, 30)
            cv.building(
                cx,
                cy,
                size,
                size * rng.uniform(0.7, 1.0),
                rng.uniform(-0.2, 0.2),
                float(rng.uniform(60, 200)),
                roof,
            )
            roof += 1
            if rng.random() < 0.5:
                px_, py_ = cx + cv.px(size * 0.5 + 5), cy
                cv2.rectangle(
                    cv.labels,
                    (int(px_ - cv.px(3)), int(py_ - cv.px(6))),
                    (int(px_ + cv.px(3)), int(py_ + cv.px(6))),
                    C["pool"],
                    -1,
                )
    for _ in range(10):
        cx, cy = rng.uniform(0, n, 2)
        if cv.labels[int(cy), int(cx)] == C["paved-area"]:
            _poly(
                cv.labels, _rect(cx, cy, cv.px(4.5), cv.px(1.9), rng.uniform(0, math.pi)), C["car"]
            )


_COLOURS = {
    "grass": (70, 120, 45),
    "paved-area": (95, 95, 100),
    "dirt": (125, 95, 60),
    "gravel": (150, 140, 125),
    "water": (30, 60, 110),
    "rocks": (90, 85, 80),
    "pool": (40, 150, 190),
    "vegetation": (60, 100, 35),
    "roof": (150, 70, 55),
    "wall": (170, 160, 150),
    "window": (60, 80, 110),
    "door": (110, 70, 40),
    "fence": (140, 120, 90),
    "fence-pole": (100, 90, 80),
    "person": (200, 60, 70),
    "dog": (120, 80, 40),
    "car": (170, 30, 30),
    "bicycle": (40, 40, 40),
    "tree": (35, 75, 30),
    "bald-tree": (110, 95, 70),
    "ar-marker": (240, 240, 240),
    "obstacle": (120, 120, 40),
    "unlabeled": (0, 0, 0),
}
_GRAIN = {  # per-class (fine noise amplitude, coarse noise amplitude)
    "grass": (18, 14),
    "paved-area": (9, 6),
    "dirt": (16, 12),
    "gravel": (26, 8),
    "water": (3, 10),
    "vegetation": (22, 16),
    "tree": (20, 18),
    "roof": (8, 5),
    "rocks": (30, 10),
    "pool": (4, 4),
}


def texture(
    labels: U8,
    roof_ids: npt.NDArray[np.int32],
    heights: npt.NDArray[np.float32],
    mpp: float,
    rng: np.random.Generator,
) -> U8:
    """The orthophoto for a label raster (RGB)."""
    h, w = labels.shape
    img = np.zeros((h, w, 3), np.float32)
    fine = rng.normal(0, 1, (h, w)).astype(np.float32)
    coarse = _noise(rng, (h, w), 12.0 / mpp)
    medium = _noise(rng, (h, w), 2.0 / mpp)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    for name, index in INDEX.items():
        m = labels == index
        if not m.any():
            continue
        f_amp, c_amp = _GRAIN.get(name, (10, 6))
        base = np.array(_COLOURS[name], np.float32)
        shade = f_amp * fine[m] * 0.5 + c_amp * coarse[m] + 0.5 * f_amp * medium[m]
        px = base[None, :] + shade[:, None]
        if name == "grass":  # mowing stripes
            px += (6 * np.sign(np.sin(xx[m] * mpp / 1.5)))[:, None]
        if name == "water":  # ripples and specular glints
            ripple = np.sin((xx[m] * 0.9 + yy[m] * 0.4) * mpp * 2.5 + 3 * medium[m])
            px += (8 * ripple)[:, None]
            glint = rng.random(int(m.sum())) < 0.004
            px[glint] = 235
        if name == "roof":  # per-house colour and tile rows
            hue = (roof_ids[m].astype(np.int64) * 2654435761 % 97).astype(np.float32) / 97.0
            px += np.stack([60 * hue - 20, 30 * (1 - hue) - 10, 20 * hue], axis=1)
            px += (10 * (np.sin(yy[m] * mpp * 6.0) > 0.6))[:, None]
        if name == "paved-area":
            px += (4 * np.sin(xx[m] * mpp * 0.3))[:, None]
        img[m] = px
    # Road markings: dashed white lines along paved pixels' skeleton are costly to
    # find; instead paint short dashes where paved pixels meet a regular lattice.
    paved = labels == INDEX["paved-area"]
    dash = ((np.floor(xx * mpp / 3.0) + np.floor(yy * mpp / 3.0)) % 5 == 0) & (
        np.abs(((xx + yy) * mpp) % 9.0 - 4.5) < 0.15
    )
    img[paved & dash] = 225
    # Shadows cast toward the south-east by anything tall (buildings, trees).
    tall = (heights > 0) | (labels == INDEX["tree"])
    length = np.where(heights > 0, np.minimum(heights, 30.0), 4.0)
    shadow = np.zeros((h, w), bool)
    for k in (1.0, 2.0, 3.0, 4.0):
        dx = round(k / mpp)
        shifted = np.zeros_like(tall)
        shifted[dx:, dx:] = tall[:-dx, :-dx] & (length[:-dx, :-dx] >= k)
        shadow |= shifted
    shadow &= ~tall
    img[shadow] *= 0.6
    return np.clip(img, 0, 255).astype(np.uint8)


def generate(preset: str, seed: int, size_m: float, mpp: float | None = None) -> World:
    """A world of ``preset`` (baxall | singapore | random), ``size_m`` on a side."""
    if preset not in PRESETS:
        raise ValueError(f"preset {preset!r}: must be one of {', '.join(PRESETS)}")
    if not 40.0 <= size_m <= 2000.0:
        raise ValueError(f"size_m {size_m}: must be 40..2000")
    rng = np.random.default_rng(seed)
    if preset == "random":
        preset = str(rng.choice(["baxall", "singapore"]))
    mpp = mpp or (0.25 if preset == "baxall" else 0.5)
    cv = _Canvas(round(size_m / mpp), mpp, rng)
    if preset == "baxall":
        _baxall(cv)
    else:
        _singapore(cv)
    # What is unreliable there, and how far the towers shadow the GPS, is the site's
    # definition in the core, which the planner's profiles read too.
    site = SITES[preset]
    ortho = texture(cv.labels, cv.roof_ids, cv.heights, mpp, rng)
    origin = (51.5705, -0.1410, 60.0) if preset == "baxall" else (1.2830, 103.8590, 5.0)
    return World(
        preset,
        mpp,
        *origin,
        site.unreliable_classes,
        site.gps_shadow_min_height_m,
        site.gps_shadow_radius_m,
        DriftParams(),
        cv.labels,
        ortho,
        cv.heights,
        tuple(cv.buildings),
        preset=preset,
        seed=seed,
    )
