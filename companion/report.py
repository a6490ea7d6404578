"""``companion report``: a flight log (:mod:`companion.runtime.flightlog`) as a picture
and a summary.

``companion report LOG --out DIR [--world DIR] [--world-home N,E]`` writes

* ``DIR/report.png``: the trajectory over the final cost map; with ``--world``,
  the trajectory over the world's true labels (unreliable ground outlined,
  segments that end on it drawn red); speed and the cost under the vehicle
  over time, with the mission's transitions marked.
* ``DIR/summary.md``: the figures of :class:`FlightSummary`, the mission
  transitions and the events.

Frames: positions are NED metres from home as the log has them (the
vehicle's estimate). With ``--world``, home sits at world metres
``--world-home`` (north, east; default the world's centre, as the mock
places it), the world frame having x north, y east and its origin at the
images' south-west corner.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import cv2
import numpy as np
import numpy.typing as npt

from companion.core.grid import cell_index
from companion.core.sitemap import World, WorldError, load_world
from companion.core.taxonomy import NAMES, PALETTE_RGB
from companion.errors import ConfigError
from companion.runtime.flightlog import STATS_CHANNEL, LogRecord, decode_png_b64, read_log

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]
BGR = tuple[int, int, int]


@dataclass(frozen=True)
class Transition:
    """A mission-state change: vehicle time ``time_s``, s."""

    time_s: float
    from_state: str
    to_state: str
    reason: str


@dataclass(frozen=True)
class Event:
    """An ``/events`` message: vehicle time ``time_s``, s; severity info|warning|critical."""

    time_s: float
    kind: str
    severity: str
    message: str


@dataclass(frozen=True)
class FlightSummary:
    """The figures of one flight log.

    Percentiles interpolate linearly between order statistics (numpy's default).
    None means the log holds nothing to compute the figure from.

    Attributes:
        flight_m: horizontal distance flown while armed, m: the sum of the
            segments between consecutive ``/telemetry`` positions both armed
            (and both known: a NaN/null position leaves its two segments out).
        unreliable_m: the part of ``flight_m`` whose segments end on the world's
            unreliable ground, m; None without a world.
        duration_s: from the first to the last armed ``/telemetry`` sample, s
            (0 if never armed).
        telemetry_samples: ``/telemetry`` messages.
        frames, keyframes: ``/keyframes`` messages, and those the gate kept.
        keyframe_ratio: keyframes / frames; None without frames.
        segment_p50_ms, segment_p95_ms: segmentation time of the segmented
            frames, ms; None if none was segmented.
        planner_cycle_p50_ms, planner_cycle_p95_ms: ``/planner`` cycle time, ms;
            None without planner cycles.
        setpoints: ``/setpoints`` messages.
        setpoint_interval_p50_s, setpoint_interval_p99_s, setpoint_interval_max_s:
            time between consecutive setpoints, s; None with fewer than two.
        transitions: the ``/mission`` messages, in time order.
        events: the ``/events`` messages (failsafes, warnings), in time order.
        dropped_messages: messages the logger dropped, from ``/log/stats``;
            None when the log has no stats (it was cut short).
    """

    flight_m: float
    unreliable_m: float | None
    duration_s: float
    telemetry_samples: int
    frames: int
    keyframes: int
    keyframe_ratio: float | None
    segment_p50_ms: float | None
    segment_p95_ms: float | None
    planner_cycle_p50_ms: float | None
    planner_cycle_p95_ms: float | None
    setpoints: int
    setpoint_interval_p50_s: float | None
    setpoint_interval_p99_s: float | None
    setpoint_interval_max_s: float | None
    transitions: tuple[Transition, ...]
    events: tuple[Event, ...]
    dropped_messages: int | None


@dataclass(frozen=True)
class Track:
    """``/telemetry`` as arrays, in time order: vehicle time s, NED metres from home,
    horizontal speed m/s (from the reported velocity), armed flags."""

    time_s: F64
    north_m: F64
    east_m: F64
    speed_m_s: F64
    armed: npt.NDArray[np.bool_]

    @classmethod
    def from_records(cls, records: Iterable[LogRecord]) -> Track:
        rows = sorted((r for r in records if r.channel == "/telemetry"), key=lambda r: r.time_s)
        p = [r.payload for r in rows]

        def column(name: str) -> F64:
            # The log writes NaN as null: unknown stays NaN here.
            return np.array([np.nan if x[name] is None else x[name] for x in p], np.float64)

        return cls(
            np.array([r.time_s for r in rows], np.float64),
            column("north_m"),
            column("east_m"),
            np.hypot(column("vn_m_s"), column("ve_m_s")),
            np.array([bool(x["armed"]) for x in p], np.bool_),
        )

    def flown(self) -> Track:
        """The armed samples with known positions; all known ones if none is armed. The
        estimate may jump while disarmed (the filter settling): that is not flown."""
        known = np.isfinite(self.north_m) & np.isfinite(self.east_m)
        a = known & self.armed if (known & self.armed).any() else known
        return Track(
            self.time_s[a], self.north_m[a], self.east_m[a], self.speed_m_s[a], self.armed[a]
        )

    def armed_segments(self) -> tuple[F64, npt.NDArray[np.bool_]]:
        """Length, m, of each segment (sample k-1 to k) and whether it counts: both ends
        armed and known (a segment to or from an unknown position is left out)."""
        lengths = np.hypot(np.diff(self.north_m), np.diff(self.east_m))
        return lengths, self.armed[1:] & self.armed[:-1] & np.isfinite(lengths)


@dataclass(frozen=True)
class CostSnapshot:
    """A decoded ``/costmap``: ``cost`` (rows, cols) 0-1, row 0 south; metres from home."""

    time_s: float
    origin_north_m: float
    origin_east_m: float
    resolution_m: float
    cost: npt.NDArray[np.float32]
    obstacles: npt.NDArray[np.bool_] | None

    @classmethod
    def from_record(cls, record: LogRecord) -> CostSnapshot:
        """ConfigError (field ``/costmap``) if its PNGs do not decode to rows x cols."""
        p = record.payload
        shape = (int(p["rows"]), int(p["cols"]))

        def grid(name: str) -> U8:
            try:
                image = decode_png_b64(p[name])
            except ValueError as exc:
                raise ConfigError("/costmap", f"{name} at {record.time_s} s: {exc}") from exc
            if image.shape != shape:
                raise ConfigError(
                    "/costmap", f"{name} at {record.time_s} s is {image.shape}, not {shape}"
                )
            return image

        cost = grid("cost_png_b64")
        obstacles = grid("obstacle_png_b64") > 0 if p.get("obstacle_png_b64") else None
        return cls(
            record.time_s,
            float(p["origin_north_m"]),
            float(p["origin_east_m"]),
            float(p["resolution_m"]),
            cost.astype(np.float32) / 255.0,
            obstacles,
        )

    def sample(self, north_m: F64, east_m: F64) -> F64:
        """Cost (0-1) of the cells holding the points; NaN outside the map.

        Cell lookup is the floor of the offset from the south-west corner over
        the resolution (the planner's grid convention, companion.core.grid).
        """
        rows, cols = self.cost.shape
        i = cell_index(north_m, self.origin_north_m, self.resolution_m)
        j = cell_index(east_m, self.origin_east_m, self.resolution_m)
        inside = (i >= 0) & (i < rows) & (j >= 0) & (j < cols)
        out = np.full(north_m.shape, np.nan)
        out[inside] = self.cost[i[inside], j[inside]]
        return out


def _percentile(values: Sequence[float] | F64, q: float) -> float | None:
    return float(np.percentile(np.asarray(values, np.float64), q)) if len(values) else None


def world_home(world: World, world_home_ne_m: tuple[float, float] | None) -> tuple[float, float]:
    """Home in world metres (north, east): as given, or the world's centre."""
    if world_home_ne_m is not None:
        return world_home_ne_m
    return world.size_north_m / 2.0, world.size_east_m / 2.0


def unreliable_ends(
    track: Track, world: World, home_ne_m: tuple[float, float]
) -> npt.NDArray[np.bool_]:
    """Per segment (sample k-1 to k): whether sample k lies on the world's unreliable
    ground. Points outside the world count as reliable (nothing is known there)."""
    # An unknown position (NaN) is put west of the world, where nothing is unreliable.
    north = np.nan_to_num(track.north_m[1:] + home_ne_m[0], nan=-1.0)
    east = np.nan_to_num(track.east_m[1:] + home_ne_m[1], nan=-1.0)
    r, c, inside = world.pixel_of(north, east)
    mask = world.unreliable_mask()
    out = np.zeros(r.shape, np.bool_)
    out[inside] = mask[r[inside], c[inside]]
    return out


def _transitions(records: Iterable[LogRecord]) -> tuple[Transition, ...]:
    rows = sorted((r for r in records if r.channel == "/mission"), key=lambda r: r.time_s)
    return tuple(
        Transition(
            r.time_s,
            str(r.payload["from_state"]),
            str(r.payload["to_state"]),
            str(r.payload["reason"]),
        )
        for r in rows
    )


def summarise(
    records: Iterable[LogRecord],
    world: World | None = None,
    world_home_ne_m: tuple[float, float] | None = None,
) -> FlightSummary:
    """The figures of a flight log (see :class:`FlightSummary`).

    ``world``: the site the flight was over, for ``unreliable_m``; None skips it.
    ``world_home_ne_m``: home in world metres (north, east); None: the world's centre.
    """
    recs = list(records)
    by_channel: dict[str, list[LogRecord]] = {}
    for rec in sorted(recs, key=lambda r: r.time_s):
        by_channel.setdefault(rec.channel, []).append(rec)

    track = Track.from_records(by_channel.get("/telemetry", []))
    lengths, armed = track.armed_segments()
    flight_m = float(lengths[armed].sum())
    unreliable_m = None
    if world is not None:
        bad = unreliable_ends(track, world, world_home(world, world_home_ne_m))
        unreliable_m = float(lengths[armed & bad].sum())
    armed_t = track.time_s[track.armed]
    duration_s = float(armed_t[-1] - armed_t[0]) if armed_t.size else 0.0

    frames = [r.payload for r in by_channel.get("/keyframes", [])]
    keyframes = sum(1 for f in frames if f["keyframe"])
    segment_ms = [float(f["segment_ms"]) for f in frames if f.get("segment_ms") is not None]
    cycle_ms = [
        float(r.payload["cycle_ms"])
        for r in by_channel.get("/planner", [])
        if r.payload["cycle_ms"] is not None
    ]
    setpoint_t = np.array([r.time_s for r in by_channel.get("/setpoints", [])], np.float64)
    intervals = np.diff(setpoint_t)
    stats = by_channel.get(STATS_CHANNEL, [])

    return FlightSummary(
        flight_m=flight_m,
        unreliable_m=unreliable_m,
        duration_s=duration_s,
        telemetry_samples=int(track.time_s.size),
        frames=len(frames),
        keyframes=keyframes,
        keyframe_ratio=keyframes / len(frames) if frames else None,
        segment_p50_ms=_percentile(segment_ms, 50),
        segment_p95_ms=_percentile(segment_ms, 95),
        planner_cycle_p50_ms=_percentile(cycle_ms, 50),
        planner_cycle_p95_ms=_percentile(cycle_ms, 95),
        setpoints=int(setpoint_t.size),
        setpoint_interval_p50_s=_percentile(intervals, 50),
        setpoint_interval_p99_s=_percentile(intervals, 99),
        setpoint_interval_max_s=float(intervals.max()) if intervals.size else None,
        transitions=_transitions(by_channel.get("/mission", [])),
        events=tuple(
            Event(
                r.time_s,
                str(r.payload["kind"]),
                str(r.payload["severity"]),
                str(r.payload["message"]),
            )
            for r in by_channel.get("/events", [])
        ),
        dropped_messages=int(stats[-1].payload["dropped"]) if stats else None,
    )


def _fmt(value: float | None, digits: int) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def format_summary(summary: FlightSummary, title: str = "Flight report") -> str:
    """``summary.md``: a table of the figures, then the transitions and the events."""
    s = summary
    unreliable = "n/a (no --world)"
    if s.unreliable_m is not None:
        share = (
            f" ({100.0 * s.unreliable_m / s.flight_m:.1f} % of the flight)" if s.flight_m else ""
        )
        unreliable = f"{s.unreliable_m:.2f} m{share}"
    ratio = _fmt(s.keyframe_ratio, 3)
    lines = [
        f"# {title}",
        "",
        "| figure | value |",
        "|---|---|",
        f"| flight distance (armed, horizontal) | {s.flight_m:.2f} m |",
        f"| over unreliable ground | {unreliable} |",
        f"| duration (armed) | {s.duration_s:.1f} s |",
        f"| telemetry samples | {s.telemetry_samples} |",
        f"| keyframes / frames | {s.keyframes} / {s.frames} (ratio {ratio}) |",
        f"| segmentation latency p50 / p95 | {_fmt(s.segment_p50_ms, 1)} / "
        f"{_fmt(s.segment_p95_ms, 1)} ms |",
        f"| planner cycle p50 / p95 | {_fmt(s.planner_cycle_p50_ms, 1)} / "
        f"{_fmt(s.planner_cycle_p95_ms, 1)} ms |",
        f"| setpoints | {s.setpoints} |",
        f"| setpoint interval p50 / p99 / max | {_fmt(s.setpoint_interval_p50_s, 3)} / "
        f"{_fmt(s.setpoint_interval_p99_s, 3)} / {_fmt(s.setpoint_interval_max_s, 3)} s |",
        "| messages dropped by the logger | "
        + ("n/a (log cut short)" if s.dropped_messages is None else str(s.dropped_messages))
        + " |",
        "",
        "## Mission transitions",
        "",
    ]
    lines += [
        f"- {t.time_s:.1f} s: {t.from_state} → {t.to_state} ({t.reason})" for t in s.transitions
    ] or ["(none)"]
    lines += ["", "## Failsafe events", ""]
    lines += [f"- {e.time_s:.1f} s [{e.severity}] {e.kind}: {e.message}" for e in s.events] or [
        "(none)"
    ]
    return "\n".join(lines) + "\n"


# --- drawing -----------------------------------------------------------------------------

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
    transitions = _transitions(records)
    flown = track.flown()
    view = _shared_view(flown, cost)
    panels = [_cost_panel(flown, cost, view)]
    if world is not None:
        panels.append(_world_panel(flown, world, world_home(world, world_home_ne_m), view))
    panels.append(_time_panel(track, cost, transitions))
    return np.hstack(panels)


def write_report(
    records: Sequence[LogRecord],
    out_dir: Path,
    world: World | None = None,
    world_home_ne_m: tuple[float, float] | None = None,
    title: str = "Flight report",
) -> FlightSummary:
    """Write ``out_dir/report.png`` and ``out_dir/summary.md``; return the summary."""
    summary = summarise(records, world, world_home_ne_m)
    out_dir.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out_dir / "report.png"), render_report(records, world, world_home_ne_m)):
        raise OSError(f"could not write {out_dir / 'report.png'}")
    (out_dir / "summary.md").write_text(format_summary(summary, title), encoding="utf-8")
    return summary


# --- command line ------------------------------------------------------------------------


def _north_east(text: str) -> tuple[float, float]:
    try:
        n, e = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N,E in metres, got {text!r}") from None
    return n, e


def _report_command(args: argparse.Namespace) -> int:
    log_path: Path = args.log
    if not log_path.is_file():
        raise ConfigError("LOG", f"{log_path} is not a file")
    try:
        records = list(read_log(log_path))
    except ValueError as exc:
        raise ConfigError("LOG", str(exc)) from exc
    world = None
    if args.world_home is not None and args.world is None:
        raise ConfigError("--world-home", "needs --world")
    if args.world is not None:
        try:
            world = load_world(args.world)
        except WorldError as exc:
            raise ConfigError("--world", str(exc)) from exc
    summary = write_report(
        records, args.out, world, args.world_home, f"Flight report: {log_path.name}"
    )
    print(
        f"flight_m={summary.flight_m:.2f} unreliable_m={_fmt(summary.unreliable_m, 2)} "
        f"duration_s={summary.duration_s:.1f} keyframe_ratio={_fmt(summary.keyframe_ratio, 3)} "
        f"events={len(summary.events)} out={args.out}"
    )
    return 0


def add_report_parser(sub: Any) -> None:
    """Add ``report`` to ``companion``'s sub-commands (``sub``: argparse sub-parsers)."""
    p = sub.add_parser("report", help="draw and summarise a flight log (report.png, summary.md)")
    p.add_argument("log", type=Path, metavar="LOG", help="flight log (.mcap)")
    p.add_argument("--out", type=Path, required=True, help="folder for report.png and summary.md")
    p.add_argument("--world", type=Path, help="the world folder flown over (true labels)")
    p.add_argument(
        "--world-home",
        type=_north_east,
        metavar="N,E",
        help="home in world metres (north,east); default the world's centre",
    )
    p.set_defaults(handler=_report_command)
