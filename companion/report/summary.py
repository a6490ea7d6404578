"""The figures of a flight, read from its log: :class:`FlightSummary` and its Markdown."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from companion.core.grid import cell_index
from companion.core.sitemap import World
from companion.errors import ConfigError
from companion.runtime.flightlog import LogRecord
from companion.runtime.flightlog_schema import STATS_CHANNEL, decode_png_b64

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


def transitions_of(records: Iterable[LogRecord]) -> tuple[Transition, ...]:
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
        transitions=transitions_of(by_channel.get("/mission", [])),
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


def fmt_opt(value: float | None, digits: int) -> str:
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
    ratio = fmt_opt(s.keyframe_ratio, 3)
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
        f"| segmentation latency p50 / p95 | {fmt_opt(s.segment_p50_ms, 1)} / "
        f"{fmt_opt(s.segment_p95_ms, 1)} ms |",
        f"| planner cycle p50 / p95 | {fmt_opt(s.planner_cycle_p50_ms, 1)} / "
        f"{fmt_opt(s.planner_cycle_p95_ms, 1)} ms |",
        f"| setpoints | {s.setpoints} |",
        f"| setpoint interval p50 / p99 / max | {fmt_opt(s.setpoint_interval_p50_s, 3)} / "
        f"{fmt_opt(s.setpoint_interval_p99_s, 3)} / {fmt_opt(s.setpoint_interval_max_s, 3)} s |",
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
