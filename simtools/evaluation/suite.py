"""Sets of lockstep flights, their tables (CSV, markdown) and trajectory figures.

``flights.csv`` holds only what the seeds decide (distances, errors, frame
counts), written with fixed precision, so that the same command writes the same
bytes; wall-clock figures (segmentation and planner times, real-time ratio) go
to ``timings.csv``.
"""

from __future__ import annotations

import csv
import math
import statistics
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from companion.core.sitemap import World, load_world
from companion.perception.gate import GateWeights
from companion.perception.segmenter import Segmenter
from companion.planning.bound import LowerBound, avoided_share
from companion.runtime.config import WEIGHTS_DIR, AppConfig
from simtools.evaluation.lockstep import FlightResult, FlightSetup, Models, flight_bound, fly
from simtools.evaluation.metrics import Interval, bootstrap_mean

WORLDS_DIR = Path(__file__).resolve().parents[2] / "sitl_mock" / "worlds"
DEFAULT_ROUTES: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {
    "baxall": ((10.0, 10.0), (150.0, 150.0)),
    "singapore": ((20.0, 20.0), (300.0, 330.0)),
}
"""Start and goal (world metres) on the checked-in worlds: the routes of ``companion plan``
in the README."""

PAPER_TABLE2: dict[str, dict[str, tuple[float, float]]] = {
    "baxall": {"dwa": (17.3, 5.8), "theirs": (19.3, 3.8)},
    "singapore": {"dwa": (50.6, 20.3), "theirs": (72.1, 10.2)},
}
"""Canh et al. (ICCAS 2024) Table 2, (flight m, unreliable m): their own shorter flights in
Unity (../shared/notes/anchors.md)."""

RANDOM_SEED_BASE = 1000
"""Random world i is ``sitl-mock world generate --preset random --seed 1000+i``."""


@dataclass(frozen=True)
class Site:
    """A world to fly, its route (world metres) and its lower bound for that route."""

    name: str
    world: World
    start_ne_m: tuple[float, float]
    goal_ne_m: tuple[float, float]
    bound: LowerBound
    random: bool = False


def named_site(name: str) -> Site:
    """A checked-in world (``baxall``, ``singapore``) or a world folder, on its route
    (folders other than the two: corner to corner, 10 m in)."""
    folder = WORLDS_DIR / name if (WORLDS_DIR / name).is_dir() else Path(name)
    world = load_world(folder)
    key = folder.name
    if key in DEFAULT_ROUTES:
        start, goal = DEFAULT_ROUTES[key]
    else:
        start, goal = (10.0, 10.0), (world.size_north_m - 10.0, world.size_east_m - 10.0)
    return Site(key, world, start, goal, flight_bound(world, start, goal))


def random_site(index: int, size_m: float) -> Site:
    """Random world ``index``: seed ``RANDOM_SEED_BASE + index``, ``size_m`` on a side,
    flown corner to corner 10 m in."""
    from sitl_mock.worldgen import generate

    seed = RANDOM_SEED_BASE + index
    world = generate("random", seed, size_m)
    start, goal = (10.0, 10.0), (size_m - 10.0, size_m - 10.0)
    return Site(f"random-{seed}", world, start, goal, flight_bound(world, start, goal), True)


def load_models(segmentation_threads: int = 1) -> Models:
    """The app's models: ``canh-sim`` (ONNX Runtime, the network trained on renders of these
    worlds, as the demo uses) and the learned gate; the app's camera."""
    segmenter = Segmenter(WEIGHTS_DIR / "canh-sim.onnx", "onnx", segmentation_threads)
    gate = GateWeights.load(WEIGHTS_DIR / "gate.json")
    return Models(segmenter, gate, AppConfig().camera.model())


@dataclass(frozen=True)
class Row:
    """One flight with its group (what the table compares), its site and the dwa flight
    of the same site and seed (None when none was flown)."""

    group: str
    site: Site
    result: FlightResult
    dwa: FlightResult | None

    @property
    def avoided(self) -> float:
        if self.dwa is None:
            return math.nan
        return avoided_share(
            self.dwa.score.unreliable_m,
            self.result.score.unreliable_m,
            self.site.bound.unreliable_m,
        )


Log = Callable[[str], None]


def dwa_flights(rows: Sequence[Row]) -> dict[tuple[str, int], FlightResult]:
    """The dwa flights of ``rows`` by (site name, seed): the ``dwa_reference`` of
    :func:`fly_group` for another group flown over the same sites and seeds."""
    return {
        (r.site.name, r.result.setup.seed): r.result
        for r in rows
        if r.result.setup.planner == "dwa"
    }


def fly_group(
    group: str,
    sites: Sequence[Site],
    setups: Iterable[FlightSetup],
    models: Models,
    log: Log = print,
    dwa_reference: dict[tuple[str, int], FlightResult] | None = None,
) -> list[Row]:
    """Fly every setup on every site (each setup's route replaced by the site's). The dwa
    reference of a flight (for its avoided share) is the group's dwa flight of the same
    site and seed, else ``dwa_reference[(site name, seed)]``."""
    rows: list[Row] = []
    setups = list(setups)
    reference = dict(dwa_reference or {})
    for site in sites:
        flown: list[FlightResult] = []
        for setup in setups:
            s = replace(setup, start_ne_m=site.start_ne_m, goal_ne_m=site.goal_ne_m)
            r = fly(site.world, s, models)
            flown.append(r)
            if s.planner == "dwa":
                reference.setdefault((site.name, s.seed), r)
            log(
                f"{group} {site.name} {s.planner} seed={s.seed} gate={s.gate.label} "
                f"seg={s.segmentation} prior={s.prior}: flight_m={r.score.flight_m:.1f} "
                f"unreliable_m={r.score.unreliable_m:.1f} reached={str(r.reached).lower()} "
                f"reached_true={str(r.reached_true).lower()} goal_error_m={r.goal_error_m:.2f} "
                f"rms_m={r.score.rms_error_m:.2f} keyframes={r.keyframes}/{r.frames} "
                f"wall_s={r.wall_s:.1f}"
            )
        for r in flown:
            rows.append(Row(group, site, r, reference.get((site.name, r.setup.seed))))
    return rows


CSV_COLUMNS = (
    "group",
    "world",
    "planner",
    "seed",
    "segmentation",
    "gate",
    "prior",
    "profile",
    "objective",
    "discount_per_s",
    "flight_m",
    "unreliable_m",
    "reached",
    "reached_true",
    "goal_error_m",
    "time_s",
    "rms_error_m",
    "final_error_m",
    "frames",
    "keyframes",
    "keyframe_share",
    "map_error",
    "recoveries",
    "bound_flight_m",
    "bound_unreliable_m",
    "dwa_unreliable_m",
    "avoided",
)


def _f(x: float, digits: int = 3) -> str:
    return "nan" if math.isnan(x) else f"{x:.{digits}f}"


def csv_row(row: Row) -> list[str]:
    r, s = row.result, row.result.setup
    return [
        row.group,
        row.site.name,
        s.planner,
        str(s.seed),
        s.segmentation,
        s.gate.label,
        s.prior,
        s.profile or "site",
        s.objective,
        "planner" if s.discount_per_s is None else f"{s.discount_per_s:g}",
        _f(r.score.flight_m),
        _f(r.score.unreliable_m),
        str(r.reached).lower(),
        str(r.reached_true).lower(),
        _f(r.goal_error_m),
        _f(r.score.duration_s, 2),
        _f(r.score.rms_error_m, 4),
        _f(r.score.final_error_m, 4),
        str(r.frames),
        str(r.keyframes),
        _f(r.keyframe_share, 4),
        _f(r.map_error, 4),
        str(r.recoveries),
        _f(row.site.bound.flight_m),
        _f(row.site.bound.unreliable_m),
        "nan" if row.dwa is None else _f(row.dwa.score.unreliable_m),
        _f(row.avoided),
    ]


def write_csv(rows: Sequence[Row], path: Path) -> None:
    """The seed-determined columns, one line per flight (byte-for-byte repeatable)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(CSV_COLUMNS)
        for row in rows:
            w.writerow(csv_row(row))


@dataclass(frozen=True)
class Timing:
    """Wall-clock figures of a set of flights: segmentation ms per segmented frame (median),
    planner local cycle ms (median, p95), simulated seconds per wall second."""

    segment_ms_p50: float
    cycle_ms_p50: float
    cycle_ms_p95: float
    realtime_ratio: float


def timing(rows: Sequence[Row]) -> Timing:
    seg = [m for row in rows for m in row.result.segment_ms]
    cyc = [m for row in rows for m in row.result.cycle_ms]
    sim = sum(row.result.score.duration_s for row in rows)
    wall = sum(row.result.wall_s for row in rows)
    return Timing(
        statistics.median(seg) if seg else math.nan,
        statistics.median(cyc) if cyc else math.nan,
        float(np.quantile(cyc, 0.95)) if cyc else math.nan,
        sim / wall if wall > 0 else math.nan,
    )


def write_timings(rows: Sequence[Row], path: Path) -> None:
    """Wall-clock figures per flight (they vary from run to run)."""
    with path.open("w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(
            [
                "group",
                "world",
                "planner",
                "seed",
                "gate",
                "segment_ms_p50",
                "cycle_ms_p50",
                "cycle_ms_p95",
                "wall_s",
                "realtime_ratio",
            ]
        )
        for row in rows:
            t = timing([row])
            s = row.result.setup
            w.writerow(
                [
                    row.group,
                    row.site.name,
                    s.planner,
                    s.seed,
                    s.gate.label,
                    _f(t.segment_ms_p50, 2),
                    _f(t.cycle_ms_p50, 2),
                    _f(t.cycle_ms_p95, 2),
                    _f(row.result.wall_s, 2),
                    _f(t.realtime_ratio, 1),
                ]
            )


# ------------------------------------------------------------------ tables


def _mean(values: Iterable[float]) -> float:
    xs = [v for v in values if not math.isnan(v)]
    return statistics.fmean(xs) if xs else math.nan


def spread(values: Iterable[float], digits: int) -> str:
    """Mean of the values (nan dropped), with ``[min, max]`` beside when there are several:
    the spread over seeds."""
    xs = [v for v in values if not math.isnan(v)]
    if not xs:
        return "nan"
    mean = f"{statistics.fmean(xs):.{digits}f}"
    if len(xs) == 1:
        return mean
    return f"{mean} [{min(xs):.{digits}f}, {max(xs):.{digits}f}]"


PLANNER_TABLE_HEAD = (
    "| planner | flights | flight m | unreliable m | avoided | reached (planner, on its "
    "estimate) | reached (true, ≤ tolerance) | true goal error m | time s | RMS loc. error m "
    "| final loc. error m | keyframe share | map error |"
)


def planner_line(name: str, rs: Sequence[Row]) -> str:
    """One row of :func:`planner_table`: ``rs`` (flights of one kind) under ``name``."""
    res = [r.result for r in rs]
    return (
        f"| {name} | {len(rs)} | {spread((x.score.flight_m for x in res), 1)} "
        f"| {spread((x.score.unreliable_m for x in res), 1)} "
        f"| {spread((r.avoided for r in rs), 2)} "
        f"| {sum(x.reached for x in res)}/{len(res)} "
        f"| {sum(x.reached_true for x in res)}/{len(res)} "
        f"| {spread((x.goal_error_m for x in res), 1)} "
        f"| {_mean(x.score.duration_s for x in res):.1f} "
        f"| {spread((x.score.rms_error_m for x in res), 2)} "
        f"| {_mean(x.score.final_error_m for x in res):.2f} "
        f"| {_mean(x.keyframe_share for x in res):.3f} "
        f"| {spread((x.map_error for x in res), 3)} |"
    )


def planner_table(
    rows: Sequence[Row], world: str, extra: Sequence[tuple[str, Sequence[Row]]] = ()
) -> list[str]:
    """Markdown rows for one world: per planner the mean over seeds, ``[min, max]`` over
    the seeds beside when there are several, then each of ``extra`` (a name and its
    flights, e.g. the online reference), the lower bound and the paper's
    Table 2 rows. ``reached (planner)`` is the planner's verdict on its estimated pose;
    ``reached (true)`` whether the true end point lies within the goal tolerance
    (:attr:`FlightResult.reached_true`); ``true goal error m``: the true end point's
    distance to the goal."""
    lines = [PLANNER_TABLE_HEAD, "|---" * 13 + "|"]
    mine = [r for r in rows if r.site.name == world]
    for planner in dict.fromkeys(r.result.setup.planner for r in mine):
        lines.append(planner_line(planner, [r for r in mine if r.result.setup.planner == planner]))
    for name, rs in extra:
        if rs:
            lines.append(planner_line(name, rs))
    if mine:
        b = mine[0].site.bound
        lines.append(
            f"| lower bound (true labels, k = {b.k:g}) | | {b.flight_m:.1f} "
            f"| {b.unreliable_m:.1f} | 1 |" + " |" * 8
        )
    for name, (fd, ud) in PAPER_TABLE2.get(world, {}).items():
        lines.append(
            f"| paper Table 2: {'DWA' if name == 'dwa' else 'theirs'} (Unity, shorter flight) "
            f"| | {fd} | {ud} |" + " |" * 9
        )
    return lines


def paired(rows: Sequence[Row], planner: str, seed: int = 0) -> dict[str, Interval]:
    """Over random worlds: ``planner`` minus dwa, same world and seed (unreliable m,
    flight m, RMS error m), and ``planner``'s avoided share; seeded bootstrap of the mean."""
    pairs = [
        (r.result, r.dwa, r.avoided)
        for r in rows
        if r.site.random and r.result.setup.planner == planner and r.dwa is not None
    ]
    return {
        "unreliable_m": bootstrap_mean(
            [a.score.unreliable_m - d.score.unreliable_m for a, d, _ in pairs], seed
        ),
        "flight_m": bootstrap_mean(
            [a.score.flight_m - d.score.flight_m for a, d, _ in pairs], seed
        ),
        "rms_error_m": bootstrap_mean(
            [a.score.rms_error_m - d.score.rms_error_m for a, d, _ in pairs], seed
        ),
        "avoided": bootstrap_mean([v for _, _, v in pairs], seed),
    }


def random_table(rows: Sequence[Row], seed: int = 0) -> list[str]:
    """Markdown: per planner over the random worlds, mean and spread, and the paired
    differences against dwa with a 95 % bootstrap interval."""
    rnd = [r for r in rows if r.site.random]
    if not rnd:
        return []
    lines = [
        "| planner | worlds | flight m mean (sd) | unreliable m mean (sd) | reached (planner) "
        "| reached (true) | RMS loc. error m mean (sd) | avoided mean [95 % CI] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for planner in dict.fromkeys(r.result.setup.planner for r in rnd):
        res = [r for r in rnd if r.result.setup.planner == planner]
        fl = bootstrap_mean([r.result.score.flight_m for r in res], seed)
        ur = bootstrap_mean([r.result.score.unreliable_m for r in res], seed)
        rm = bootstrap_mean([r.result.score.rms_error_m for r in res], seed)
        av = bootstrap_mean([r.avoided for r in res], seed)
        lines.append(
            f"| {planner} | {len(res)} | {fl.mean:.1f} ({fl.std:.1f}) | {ur.mean:.1f} "
            f"({ur.std:.1f}) | {sum(r.result.reached for r in res)}/{len(res)} "
            f"| {sum(r.result.reached_true for r in res)}/{len(res)} "
            f"| {rm.mean:.2f} ({rm.std:.2f}) "
            + (
                "| 0 (the reference) |"
                if planner == "dwa"
                else f"| {_f(av.mean, 2)} [{_f(av.low, 2)}, {_f(av.high, 2)}] (n={av.n}) |"
            )
        )
    b = bootstrap_mean([r.site.bound.unreliable_m for r in rnd if r.result.setup.planner == "dwa"])
    bf = bootstrap_mean([r.site.bound.flight_m for r in rnd if r.result.setup.planner == "dwa"])
    lines.append(
        f"| lower bound (k = 10) | | {bf.mean:.1f} ({bf.std:.1f}) | {b.mean:.1f} "
        f"({b.std:.1f}) | | | | 1 |"
    )
    lines += [
        "",
        "Paired differences against dwa (same world, same seed), mean [95 % bootstrap CI, "
        f"2000 resamples, seed {seed}]:",
        "",
        "| planner | Δ unreliable m | Δ flight m | Δ RMS loc. error m |",
        "|---|---|---|---|",
    ]
    for planner in dict.fromkeys(r.result.setup.planner for r in rnd):
        if planner == "dwa":
            continue
        p = paired(rnd, planner, seed)

        def ci(x: Interval) -> str:
            return f"{x.mean:+.2f} [{x.low:+.2f}, {x.high:+.2f}]"

        lines.append(
            f"| {planner} − dwa | {ci(p['unreliable_m'])} | {ci(p['flight_m'])} "
            f"| {ci(p['rms_error_m'])} |"
        )
    return lines


# ------------------------------------------------------------------ figures


PANEL_PX = 480
"""Width of one trajectory panel, pixels."""


def draw_panel(site: Site, result: FlightResult, title: str) -> npt.NDArray[np.uint8]:
    """The world's orthophoto, unreliable ground tinted red, the lower bound's path
    (white), the true track (cyan) and the estimated track (yellow), start and goal."""
    world = site.world
    img = cv2.cvtColor(world.ortho, cv2.COLOR_RGB2BGR).astype(np.float32)
    bad = world.unreliable_mask()
    img[bad] = 0.55 * img[bad] + 0.45 * np.array([40, 40, 230], np.float32)
    # Drawn at PANEL_PX wide, the texture softened and quantised: the figure stays a few
    # hundred kB (it is committed with docs/results.md).
    scale = PANEL_PX / img.shape[1]
    soft = cv2.GaussianBlur(img, (0, 0), 1.0)
    small = cv2.resize(soft, (PANEL_PX, round(img.shape[0] * scale)), interpolation=cv2.INTER_AREA)
    out = np.asarray((small.astype(np.uint8) // 8) * 8, np.uint8)
    out[:62] //= 3  # a dark band under the three lines of text (drawn before the tracks)
    thick = 2

    def px(ne: npt.NDArray[np.float64]) -> npt.NDArray[np.int32]:
        r, c, _ = world.pixel_of(ne[:, 0], ne[:, 1])
        xy = np.round(np.column_stack([c + 0.5, r + 0.5]) * scale)
        return np.asarray(xy, np.int32)

    def poly(ne: npt.NDArray[np.float64], colour: tuple[int, int, int], width: int) -> None:
        cv2.polylines(out, [px(ne)], False, colour, width, cv2.LINE_AA)

    poly(site.bound.path_ne_m, (255, 255, 255), 1)
    poly(result.est_ne_m, (0, 230, 255), 1)
    poly(result.true_ne_m, (255, 255, 0), thick)
    for point, colour in ((site.start_ne_m, (0, 255, 0)), (site.goal_ne_m, (0, 0, 255))):
        ((cc, rr),) = px(np.array([point], np.float64))
        cv2.circle(out, (int(cc), int(rr)), 5, colour, -1)
    s = result.score
    text = [
        title,
        f"flight {s.flight_m:.1f} m, unreliable {s.unreliable_m:.1f} m",
        f"RMS loc. error {s.rms_error_m:.2f} m, keyframes {result.keyframes}/{result.frames}",
    ]
    for k, line in enumerate(text):
        cv2.putText(
            out,
            line,
            (8, 18 + 18 * k),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.5,
            (255, 255, 255),
            1,
            cv2.LINE_AA,
        )
    return np.asarray(out, np.uint8)


def draw_trajectories(rows: Sequence[Row], out_dir: Path, seed: int = 0) -> list[Path]:
    """One PNG per world (seed ``seed``): the planners' flights side by side, as the paper's
    trajectory figure (dwa beside the semantic planners)."""
    paths = []
    for name in dict.fromkeys(r.site.name for r in rows):
        mine = [r for r in rows if r.site.name == name and r.result.setup.seed == seed]
        if not mine:
            continue
        panels = [draw_panel(r.site, r.result, f"{name}: {r.result.setup.planner}") for r in mine]
        path = out_dir / f"trajectories-{name}.png"
        cv2.imwrite(str(path), cv2.hconcat(panels), [cv2.IMWRITE_PNG_COMPRESSION, 9])
        paths.append(path)
    return paths
