"""``report.png``: the trajectory over the final cost map and the true labels, and the
time plots (speed, the cost under the vehicle, the mission's transitions)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import cv2
import numpy as np
import numpy.typing as npt

from companion.core.sitemap import World
from companion.core.taxonomy import NAMES, PALETTE_RGB
from companion.report.summary import (
    BGR,
    F64,
    U8,
    CostSnapshot,
    Track,
    Transition,
    transitions_of,
    unreliable_ends,
    world_home,
)
from companion.runtime.flightlog import LogRecord

PANEL_W_PX: Final = 640
PANEL_H_PX: Final = 760  # room under the map for all 23 classes in the world's legend
_MAP_X0, _MAP_Y0, _MAP_PX = 70, 50, 540  # the square map area inside a panel
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_BLACK: Final[BGR] = (0, 0, 0)
_WHITE: Final[BGR] = (255, 255, 255)
_TRACK: Final[BGR] = (255, 0, 200)  # magenta: stands out on grey costs and on the palette
_BAD: Final[BGR] = (0, 0, 255)  # the outline of unreliable ground
_ON_BAD: Final[BGR] = (0, 230, 255)  # yellow: the trajectory where it ends on unreliable ground
_START: Final[BGR] = (0, 200, 0)
_END: Final[BGR] = (0, 0, 200)
_SPEED: Final[BGR] = (200, 80, 0)
_COST: Final[BGR] = (0, 110, 230)


def _text(
    img: U8,
    text: str,
    xy: tuple[int, int],
    scale: float = 0.45,
    colour: BGR = _BLACK,
    right: bool = False,
    centre: bool = False,
) -> None:
    (w, _), _ = cv2.getTextSize(text, _FONT, scale, 1)
    x = xy[0] - w if right else xy[0] - w // 2 if centre else xy[0]
    cv2.putText(img, text, (x, xy[1]), _FONT, scale, colour, 1, cv2.LINE_AA)


def _nice_step(span: float, ticks: int = 5) -> float:
    """A 1-2-5 step giving about ``ticks`` intervals over ``span``."""
    raw = max(span, 1e-9) / ticks
    base = 10.0 ** math.floor(math.log10(raw))
    return next(m * base for m in (1.0, 2.0, 5.0, 10.0) if m * base >= raw)


def _label(value: float, step: float) -> str:
    return f"{value:.0f}" if step >= 1 else f"{value:.{max(0, -math.floor(math.log10(step)))}f}"


@dataclass(frozen=True)
class _MapView:
    """A square map area: metres (north, east) from home to area pixels, north up."""

    north_max_m: float
    east_min_m: float
    metres_per_px: float

    @classmethod
    def fitting(cls, bounds: tuple[float, float, float, float]) -> _MapView:
        """The view that holds (north_min, north_max, east_min, east_max), 5 % margin."""
        n0, n1, e0, e1 = bounds
        span = max(n1 - n0, e1 - e0, 1.0) * 1.1
        mpp = span / _MAP_PX
        return cls((n0 + n1) / 2 + span / 2, (e0 + e1) / 2 - span / 2, mpp)

    def x_px(self, east_m: npt.ArrayLike) -> F64:
        """Area column of points east of home, with pixel centres at whole numbers."""
        return np.asarray((np.asarray(east_m) - self.east_min_m) / self.metres_per_px - 0.5)

    def y_px(self, north_m: npt.ArrayLike) -> F64:
        """Area row of points north of home, with pixel centres at whole numbers."""
        return np.asarray((self.north_max_m - np.asarray(north_m)) / self.metres_per_px - 0.5)

    def px(self, north_m: F64, east_m: F64) -> npt.NDArray[np.int32]:
        """(N, 2) area pixels (x, y) of points."""
        return np.round(np.column_stack([self.x_px(east_m), self.y_px(north_m)])).astype(np.int32)

    def place(self, area: U8, image: U8, south_m: float, west_m: float, res_m: float) -> None:
        """Draw a north-up raster whose south-west corner is at (south_m, west_m), cells
        ``res_m`` wide, into ``area`` (pixels outside the raster keep their colour)."""
        k = res_m / self.metres_per_px
        h = image.shape[0]
        # Pixel centres at whole coordinates on both sides (OpenCV's warp convention).
        tx = (west_m - self.east_min_m) / self.metres_per_px + 0.5 * k - 0.5
        ty = (self.north_max_m - south_m) / self.metres_per_px - h * k + 0.5 * k - 0.5
        m = np.array([[k, 0.0, tx], [0.0, k, ty]])
        cv2.warpAffine(
            image,
            m,
            (area.shape[1], area.shape[0]),
            dst=area,
            flags=cv2.INTER_NEAREST,  # cells stay cells: no blending of classes or costs
            borderMode=cv2.BORDER_TRANSPARENT,
        )


def _axes(panel: U8, view: _MapView, title: str) -> None:
    """Frame, ticks in metres from home, axis names, a scale bar and the title."""
    x0, y0, size = _MAP_X0, _MAP_Y0, _MAP_PX
    cv2.rectangle(panel, (x0, y0), (x0 + size, y0 + size), _BLACK, 1)
    span = size * view.metres_per_px
    step = _nice_step(span)
    e = math.ceil(view.east_min_m / step) * step
    while e <= view.east_min_m + span:
        x = x0 + round(float(view.x_px(e)))
        cv2.line(panel, (x, y0 + size), (x, y0 + size + 5), _BLACK, 1)
        _text(panel, _label(e, step), (x, y0 + size + 20), 0.4, centre=True)
        e += step
    n = math.ceil((view.north_max_m - span) / step) * step
    while n <= view.north_max_m:
        y = y0 + round(float(view.y_px(n)))
        cv2.line(panel, (x0 - 5, y), (x0, y), _BLACK, 1)
        _text(panel, _label(n, step), (x0 - 8, y + 4), 0.4, right=True)
        n += step
    _text(panel, "east of home [m]", (x0 + size // 2, y0 + size + 40), 0.45, centre=True)
    _text(panel, "north of home [m]", (8, y0 - 8), 0.45)
    _text(panel, title, (PANEL_W_PX // 2, 24), 0.55, centre=True)
    # Scale bar: a round length of a tenth to a quarter of the view, bottom left, on white.
    bar_m = _nice_step(span, 10)
    bar_px = round(bar_m / view.metres_per_px)
    bx, by = x0 + 12, y0 + size - 14
    cv2.rectangle(panel, (bx - 6, by - 20), (bx + bar_px + 6, by + 8), _WHITE, -1)
    cv2.rectangle(panel, (bx, by - 3), (bx + bar_px, by + 3), _BLACK, -1)
    _text(panel, f"{_label(bar_m, bar_m)} m", (bx + bar_px // 2, by - 7), 0.4, centre=True)


def _draw_track(area: U8, view: _MapView, track: Track, bad: npt.NDArray[np.bool_] | None) -> None:
    if track.time_s.size == 0:
        return
    pts = view.px(track.north_m, track.east_m)
    cv2.polylines(area, [pts], False, _BLACK, 4, cv2.LINE_AA)  # outline: readable on any colour
    cv2.polylines(area, [pts], False, _TRACK, 2, cv2.LINE_AA)
    if bad is not None:
        for k in np.flatnonzero(bad):
            p, q = pts[k], pts[k + 1]
            cv2.line(area, (int(p[0]), int(p[1])), (int(q[0]), int(q[1])), _ON_BAD, 2, cv2.LINE_AA)
    s, e = pts[0], pts[-1]
    cv2.circle(area, (int(s[0]), int(s[1])), 6, _START, -1, cv2.LINE_AA)
    cv2.rectangle(area, (int(e[0]) - 5, int(e[1]) - 5), (int(e[0]) + 5, int(e[1]) + 5), _END, -1)


def _legend_row(panel: U8, y: int, entries: Sequence[tuple[str, BGR, str]]) -> int:
    """Legend entries (kind, colour, text) from the map's left edge at baseline ``y``,
    wrapping onto further rows 18 px apart; returns the last row's baseline. ``kind`` is
    'line', 'dot', 'square', 'outline' or 'box' (a filled swatch)."""
    x = _MAP_X0
    for kind, colour, text in entries:
        (w, _), _ = cv2.getTextSize(text, _FONT, 0.4, 1)
        if x > _MAP_X0 and x + 28 + w > PANEL_W_PX - 8:
            x, y = _MAP_X0, y + 18
        if kind == "line":
            cv2.line(panel, (x, y - 4), (x + 22, y - 4), colour, 2, cv2.LINE_AA)
        elif kind == "dot":
            cv2.circle(panel, (x + 11, y - 4), 5, colour, -1, cv2.LINE_AA)
        elif kind == "square":
            cv2.rectangle(panel, (x + 6, y - 9), (x + 16, y + 1), colour, -1)
        elif kind == "outline":
            cv2.rectangle(panel, (x, y - 11), (x + 22, y + 3), colour, 1)
        else:
            cv2.rectangle(panel, (x, y - 11), (x + 22, y + 3), colour, -1)
            cv2.rectangle(panel, (x, y - 11), (x + 22, y + 3), _BLACK, 1)
        _text(panel, text, (x + 28, y), 0.4)
        x += 28 + w + 16
    return y


def _shared_view(track: Track, cost: CostSnapshot | None) -> _MapView:
    """One view for both maps (the same pixel is the same place): the final cost map's
    extent and the trajectory; without a cost map, the trajectory and 10 m around it."""
    ns, es = list(track.north_m), list(track.east_m)
    if cost is not None:
        rows, cols = cost.cost.shape
        ns += [cost.origin_north_m, cost.origin_north_m + rows * cost.resolution_m]
        es += [cost.origin_east_m, cost.origin_east_m + cols * cost.resolution_m]
    elif ns:
        ns += [min(ns) - 10.0, max(ns) + 10.0]
        es += [min(es) - 10.0, max(es) + 10.0]
    else:
        ns, es = [-10.0, 10.0], [-10.0, 10.0]
    return _MapView.fitting((min(ns), max(ns), min(es), max(es)))


def _cost_panel(track: Track, cost: CostSnapshot | None, view: _MapView) -> U8:
    panel = np.full((PANEL_H_PX, PANEL_W_PX, 3), 255, np.uint8)
    area = np.full((_MAP_PX, _MAP_PX, 3), 235, np.uint8)
    if cost is not None:
        # Free ground white, costly ground dark; the grid's row 0 is south, so flip.
        grey = np.round(255.0 * (1.0 - cost.cost)).astype(np.uint8)
        img = np.asarray(
            cv2.cvtColor(np.ascontiguousarray(np.flipud(grey)), cv2.COLOR_GRAY2BGR), np.uint8
        )
        if cost.obstacles is not None:
            img[np.flipud(cost.obstacles)] = (60, 60, 160)
        view.place(area, img, cost.origin_north_m, cost.origin_east_m, cost.resolution_m)
        title = f"Final cost map (t = {cost.time_s:.1f} s)"
    else:
        _text(area, "no /costmap in the log", (_MAP_PX // 2, _MAP_PX // 2), 0.6, centre=True)
        title = "Trajectory (no cost map)"
    _draw_track(area, view, track, None)
    panel[_MAP_Y0 : _MAP_Y0 + _MAP_PX, _MAP_X0 : _MAP_X0 + _MAP_PX] = area
    _axes(panel, view, title)
    y = _MAP_Y0 + _MAP_PX + 70
    _legend_row(
        panel,
        y,
        [
            ("line", _TRACK, "trajectory"),
            ("dot", _START, "start"),
            ("square", _END, "end"),
            ("box", (60, 60, 160), "obstacle"),
        ],
    )
    # Colour bar of the cost scale.
    bar = np.tile(np.linspace(255, 0, 200).astype(np.uint8), (12, 1))
    x = _MAP_X0 + 60
    panel[y + 18 : y + 30, x : x + 200] = cv2.cvtColor(bar, cv2.COLOR_GRAY2BGR)
    cv2.rectangle(panel, (x, y + 18), (x + 199, y + 29), _BLACK, 1)
    _text(panel, "cost", (_MAP_X0, y + 28), 0.4)
    _text(panel, "0", (x - 4, y + 44), 0.4)
    _text(panel, "1", (x + 196, y + 44), 0.4)
    return panel


def _world_panel(track: Track, world: World, home_ne_m: tuple[float, float], view: _MapView) -> U8:
    panel = np.full((PANEL_H_PX, PANEL_W_PX, 3), 255, np.uint8)
    area = np.full((_MAP_PX, _MAP_PX, 3), 235, np.uint8)
    south, west = -home_ne_m[0], -home_ne_m[1]  # the world's south-west corner from home
    colours = np.ascontiguousarray(PALETTE_RGB[world.labels][..., ::-1])
    view.place(area, colours, south, west, world.metres_per_pixel)
    # Outline the unreliable ground so the palette's own colours stay readable.
    mask = np.zeros(area.shape[:2], np.uint8)
    view.place(
        mask,
        np.where(world.unreliable_mask(), 255, 0).astype(np.uint8),
        south,
        west,
        world.metres_per_pixel,
    )
    contours, _ = cv2.findContours(mask, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(area, contours, -1, _WHITE, 3)
    cv2.drawContours(area, contours, -1, _BAD, 1)
    bad = unreliable_ends(track, world, home_ne_m) if track.time_s.size else None
    _draw_track(area, view, track, bad)
    panel[_MAP_Y0 : _MAP_Y0 + _MAP_PX, _MAP_X0 : _MAP_X0 + _MAP_PX] = area
    _axes(
        panel,
        view,
        f"World labels: {world.name} (home at {home_ne_m[0]:.0f}, {home_ne_m[1]:.0f} m)",
    )
    y = _MAP_Y0 + _MAP_PX + 70
    y = _legend_row(
        panel,
        y,
        [
            ("line", _TRACK, "trajectory"),
            ("line", _ON_BAD, "on unreliable ground"),
            ("outline", _BAD, "unreliable ground"),
        ],
    )
    present = [int(c) for c in np.unique(world.labels)]
    entries = [
        ("box", (int(b), int(g), int(r)), NAMES[c]) for c in present for r, g, b in [PALETTE_RGB[c]]
    ]
    _legend_row(panel, y + 22, entries)
    return panel


def _plot(
    panel: U8,
    rect: tuple[int, int, int, int],
    t: F64,
    y: F64,
    t_range: tuple[float, float],
    y_max: float,
    y_label: str,
    colour: BGR,
    marks: Sequence[Transition],
) -> None:
    """A line plot of y(t) in rect (x, y, w, h); NaN values leave gaps."""
    x0, y0, w, h = rect
    t0, t1 = t_range
    t_span = max(t1 - t0, 1e-6)

    def tx(v: float) -> int:
        return x0 + round((v - t0) / t_span * w)

    def vy(v: float) -> int:
        return y0 + h - round(v / y_max * h)

    step = _nice_step(y_max, 4)
    v = 0.0
    while v <= y_max + 1e-9:
        cv2.line(panel, (x0, vy(v)), (x0 + w, vy(v)), (230, 230, 230), 1)
        _text(panel, _label(v, step), (x0 - 6, vy(v) + 4), 0.4, right=True)
        v += step
    tstep = _nice_step(t_span, 6)
    v = math.ceil(t0 / tstep) * tstep
    while v <= t1 + 1e-9:
        cv2.line(panel, (tx(v), y0 + h), (tx(v), y0 + h + 5), _BLACK, 1)
        _text(panel, _label(v, tstep), (tx(v), y0 + h + 20), 0.4, centre=True)
        v += tstep
    for k, m in enumerate(marks):
        x = tx(m.time_s)
        for yy in range(y0, y0 + h, 8):  # dashed: it marks a time, it is not data
            cv2.line(panel, (x, yy), (x, min(yy + 4, y0 + h)), (150, 150, 150), 1)
        _text(panel, m.to_state, (x + 3, y0 + 12 + 12 * (k % 3)), 0.35, (90, 90, 90))
    ok = np.isfinite(y)
    # Split the series at NaNs so that a gap is drawn as a gap.
    breaks = np.flatnonzero(np.diff(ok.astype(np.int8)) != 0) + 1
    for seg_t, seg_y, seg_ok in zip(
        np.split(t, breaks), np.split(y, breaks), np.split(ok, breaks), strict=True
    ):
        if seg_ok.size and seg_ok[0]:
            pts = np.array(
                [[tx(a), vy(min(b, y_max))] for a, b in zip(seg_t, seg_y, strict=True)], np.int32
            )
            cv2.polylines(panel, [pts], False, colour, 2, cv2.LINE_AA)
    cv2.rectangle(panel, (x0, y0), (x0 + w, y0 + h), _BLACK, 1)
    _text(panel, y_label, (x0, y0 - 8), 0.45, colour)


def _time_panel(track: Track, cost: CostSnapshot | None, transitions: Sequence[Transition]) -> U8:
    panel = np.full((PANEL_H_PX, PANEL_W_PX, 3), 255, np.uint8)
    _text(panel, "Speed and cost under the vehicle", (PANEL_W_PX // 2, 24), 0.55, centre=True)
    t = track.time_s
    t_range = (float(t[0]), float(t[-1])) if t.size else (0.0, 1.0)
    known = track.speed_m_s[np.isfinite(track.speed_m_s)]
    speed_max = max(1.0, float(known.max()) * 1.1) if known.size else 1.0
    under = (
        cost.sample(track.north_m, track.east_m) if cost is not None else np.full(t.shape, np.nan)
    )
    x0, w, h = _MAP_X0, _MAP_PX, 240
    _plot(
        panel,
        (x0, 70, w, h),
        t,
        track.speed_m_s,
        t_range,
        speed_max,
        "horizontal speed [m/s]",
        _SPEED,
        transitions,
    )
    _plot(
        panel,
        (x0, 70 + h + 70, w, h),
        t,
        under,
        t_range,
        1.0,
        "cost under the vehicle (final cost map) [0-1]",
        _COST,
        transitions,
    )
    _text(panel, "vehicle time [s]", (x0 + w // 2, 70 + 2 * h + 70 + 40), 0.45, centre=True)
    y = 70 + 2 * h + 70 + 75  # under the time axis label
    _legend_row(
        panel,
        y,
        [
            ("line", _SPEED, "speed"),
            ("line", _COST, "cost"),
            ("line", (150, 150, 150), "mission transition"),
        ],
    )
    return panel


def render_report(
    records: Sequence[LogRecord],
    world: World | None = None,
    world_home_ne_m: tuple[float, float] | None = None,
) -> U8:
    """``report.png`` as a BGR image: PANEL_H_PX high, PANEL_W_PX wide per panel
    (cost map, then the world's labels when ``world`` is given, then the time plots).
    The maps show the armed part of the trajectory, the plots all of the telemetry."""
    track = Track.from_records(records)
    costmaps = sorted((r for r in records if r.channel == "/costmap"), key=lambda r: r.time_s)
    cost = CostSnapshot.from_record(costmaps[-1]) if costmaps else None
    transitions = transitions_of(records)
    flown = track.flown()
    view = _shared_view(flown, cost)
    panels = [_cost_panel(flown, cost, view)]
    if world is not None:
        panels.append(_world_panel(flown, world, world_home(world, world_home_ne_m), view))
    panels.append(_time_panel(track, cost, transitions))
    return np.hstack(panels)
