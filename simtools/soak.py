"""Soak runs (issue 19): what a process holds over a long run, against the targets.

A soak samples a process's resident memory (``VmRSS`` in ``/proc/<pid>/status``),
its threads (``Threads``, native ones included), its open file descriptors
(``/proc/<pid>/fd``) and, where it runs an event loop, its asyncio tasks, over
time; :func:`summarise` compares the checkpoints (samples taken between flights,
when nothing is flying) after the warm-up with the targets: resident memory grows
less than :data:`RSS_GROWTH_TARGET_PCT`, threads, tasks and descriptors not at all.

Two soaks: :func:`lockstep_soak` flies the lockstep evaluation's flights
(:func:`simtools.evaluation.lockstep.fly`: the app's perception and planning steps)
back to back in this one process; :mod:`simtools.soak_service` runs the service
(``companion run --broker``) against the mock and uploads missions one after
another. ``companion soak lockstep|service`` runs them and writes their section of
``docs/soak.md`` (:func:`write_section`).
"""

from __future__ import annotations

import gc
import itertools
import math
import os
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from companion.runtime.health import threads_in_status

RSS_GROWTH_TARGET_PCT = 5.0
"""Largest growth of resident memory after the warm-up, per cent of its value then."""
EXECUTOR_CAP = min(32, (os.cpu_count() or 1) + 4)
"""The default executor's most threads (:class:`concurrent.futures.ThreadPoolExecutor`'s
default on this machine)."""
WARM_UP_SHARE = 0.1
"""The first tenth of a soak (flight time or wall time) is its warm-up: the first
checkpoint at or after it is the baseline."""

Log = Callable[[str], None]


@dataclass(frozen=True)
class Usage:
    """What a process holds: resident memory KiB, threads (native ones included), open
    file descriptors."""

    rss_kib: int
    threads: int
    fds: int


def usage(pid: int | None = None) -> Usage:
    """The usage of process ``pid`` (None: this one) from ``/proc``.

    Raises:
        FileNotFoundError: no such process (it ended).
    """
    root = Path("/proc") / ("self" if pid is None else str(pid))
    status = (root / "status").read_text()
    rss = re.search(r"^VmRSS:\s+(\d+) kB", status, re.MULTILINE)
    threads = threads_in_status(status)
    if rss is None or threads is None:
        raise FileNotFoundError(f"{root}/status: no VmRSS or Threads (a zombie?)")
    return Usage(int(rss[1]), threads, len(os.listdir(root / "fd")))


@dataclass(frozen=True)
class Sample:
    """One sample. ``wall_s``: wall seconds since the soak began; ``flight_s``: flight
    seconds flown so far (simulated in lockstep, real in the service); ``missions``:
    flights finished; ``tasks``: asyncio tasks (None: no event loop, or none reported
    yet); ``checkpoint``: taken between flights (what the summary compares);
    ``note``: what was just flown; ``pool_threads``: how many of the threads are the
    event loop's default executor's (None: not known), a pool that grows on demand up
    to :data:`EXECUTOR_CAP`.
    """

    wall_s: float
    flight_s: float
    missions: int
    usage: Usage
    tasks: int | None
    checkpoint: bool
    note: str = ""
    pool_threads: int | None = None

    @property
    def own_threads(self) -> int:
        """The threads less the default executor's (all of them where that is unknown)."""
        return self.usage.threads - (self.pool_threads or 0)


@dataclass(frozen=True)
class Growth:
    """A quantity at the baseline, at the end, and its largest value in between."""

    baseline: float
    end: float
    peak: float

    @property
    def change(self) -> float:
        return self.end - self.baseline

    @property
    def change_pct(self) -> float:
        return 100.0 * self.change / self.baseline if self.baseline else math.nan

    @property
    def peak_pct(self) -> float:
        return 100.0 * (self.peak - self.baseline) / self.baseline if self.baseline else math.nan


@dataclass(frozen=True)
class Summary:
    """The checkpoints after the warm-up against the targets. ``tasks`` None: the
    process has no event loop. ``threads``: less the default executor's (``pool``,
    None where not known), which may grow up to :data:`EXECUTOR_CAP`. ``passed``: RSS
    at the end grew less than the target over the baseline, threads, tasks and
    descriptors at the end are not above it, the pool within its cap."""

    baseline: Sample
    end: Sample
    checkpoints: int
    rss: Growth
    threads: Growth
    fds: Growth
    tasks: Growth | None
    pool: Growth | None = None

    @property
    def rss_ok(self) -> bool:
        return self.rss.change_pct < RSS_GROWTH_TARGET_PCT

    @property
    def counts_ok(self) -> bool:
        grown = [g.change > 0 for g in (self.threads, self.fds, self.tasks) if g is not None]
        return not any(grown) and (self.pool is None or self.pool.peak <= EXECUTOR_CAP)

    @property
    def passed(self) -> bool:
        return self.rss_ok and self.counts_ok


def _growth(values: Sequence[float]) -> Growth:
    return Growth(values[0], values[-1], max(values))


def summarise(samples: Sequence[Sample], warm_up_s: float, clock: str = "flight") -> Summary:
    """Compare the checkpoints from the first one at or after ``warm_up_s`` (of
    ``flight_s``, or of ``wall_s`` with ``clock="wall"``) to the last.

    Raises:
        ValueError: fewer than two checkpoints after the warm-up.
    """
    points = [s for s in samples if s.checkpoint]
    after = [s for s in points if (s.flight_s if clock == "flight" else s.wall_s) >= warm_up_s]
    if len(after) < 2:
        raise ValueError(
            f"soak: {len(after)} checkpoint(s) after a warm-up of {warm_up_s:g} s "
            f"({len(points)} in all): too short a run to judge"
        )
    tasks = [s.tasks for s in after]
    pools = [s.pool_threads for s in after]
    return Summary(
        after[0],
        after[-1],
        len(after),
        _growth([s.usage.rss_kib for s in after]),
        _growth([s.own_threads for s in after]),
        _growth([s.usage.fds for s in after]),
        None if any(t is None for t in tasks) else _growth([t for t in tasks if t is not None]),
        None if any(p is None for p in pools) else _growth([p for p in pools if p is not None]),
    )


def _hms(seconds: float) -> str:
    m, s = divmod(round(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}"


def table(samples: Sequence[Sample]) -> list[str]:
    """A markdown table of the samples (checkpoints marked ``*``)."""
    lines = [
        "| wall | flight | missions | RSS MiB | threads (pool) | tasks | fds | |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in samples:
        u = s.usage
        tasks = "-" if s.tasks is None else str(s.tasks)
        pool = "" if s.pool_threads is None else f" ({s.pool_threads})"
        lines.append(
            f"| {_hms(s.wall_s)} | {_hms(s.flight_s)} | {s.missions} | {u.rss_kib / 1024:.1f} "
            f"| {u.threads}{pool} | {tasks} | {u.fds} | {'*' if s.checkpoint else ''} {s.note} |"
        )
    return lines


def summary_lines(summary: Summary) -> list[str]:
    """The summary against the targets, one line each."""
    b, e = summary.baseline, summary.end

    def count(name: str, g: Growth | None) -> str:
        if g is None:
            return f"- {name}: no event loop in this process"
        verdict = "met" if g.change <= 0 else "NOT met"
        return (
            f"- {name}: {g.baseline:.0f} -> {g.end:.0f} (largest {g.peak:.0f}); "
            f"target no growth: {verdict}"
        )

    rss, pool = summary.rss, summary.pool
    pool_lines = []
    if pool is not None:
        pool_lines = [
            f"- the event loop's default executor (`asyncio.to_thread`): {pool.baseline:.0f} "
            f"-> {pool.end:.0f} threads (largest {pool.peak:.0f}); target within its cap of "
            f"{EXECUTOR_CAP}: {'met' if pool.peak <= EXECUTOR_CAP else 'NOT met'}"
        ]
    return [
        f"Baseline: the checkpoint at flight {_hms(b.flight_s)} (wall {_hms(b.wall_s)}, "
        f"{b.missions} flights, after the warm-up); end: flight {_hms(e.flight_s)} "
        f"(wall {_hms(e.wall_s)}, {e.missions} flights); {summary.checkpoints} checkpoints.",
        "",
        f"- RSS: {rss.baseline / 1024:.1f} -> {rss.end / 1024:.1f} MiB ({rss.change_pct:+.2f} %; "
        f"largest {rss.peak / 1024:.1f} MiB, {rss.peak_pct:+.2f} %); target growth "
        f"< {RSS_GROWTH_TARGET_PCT:g} %: {'met' if summary.rss_ok else 'NOT met'}",
        count("threads" if pool is None else "threads less the executor's", summary.threads),
        *pool_lines,
        count("asyncio tasks", summary.tasks),
        count("open fds", summary.fds),
        f"- verdict: {'all targets met' if summary.passed else 'a target NOT met'}",
    ]


def write_section(path: Path, name: str, lines: Sequence[str]) -> None:
    """Replace the section ``name`` of ``path`` (between ``<!-- soak:NAME -->`` and
    ``<!-- /soak:NAME -->``) with ``lines``, appending it when absent."""
    start, end = f"<!-- soak:{name} -->", f"<!-- /soak:{name} -->"
    block = "\n".join([start, *lines, end])
    text = path.read_text() if path.exists() else "# Soak runs\n"
    pattern = re.compile(re.escape(start) + r".*?" + re.escape(end), re.DOTALL)
    if pattern.search(text):
        text = pattern.sub(lambda _: block, text)
    else:
        text = text.rstrip("\n") + "\n\n" + block
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text.rstrip("\n") + "\n")


# ------------------------------------------------------------------ lockstep

LOCKSTEP_SITES = ("baxall", "singapore", "random-0", "random-1")
"""Flown in turn: the two checked-in worlds on their routes and two random 80 m
worlds (``sitl-mock world generate --preset random --seed 1000``, ``1001``)."""
LOCKSTEP_PLANNERS = ("hierarchical", "semantic-dwa", "dwa")


def lockstep_soak(
    flight_hours: float,
    segmentation: str = "learned",
    max_time_s: float = 300.0,
    log: Log = print,
) -> list[Sample]:
    """Fly lockstep flights back to back in this process until ``flight_hours`` of
    simulated flight are flown: the sites of :data:`LOCKSTEP_SITES` in turn, the
    planners of :data:`LOCKSTEP_PLANNERS` in turn, a new drift seed each flight,
    learned gate, keyframes only (prior ``none``), each flight at most
    ``max_time_s``. A checkpoint after every flight (and one before the first)."""
    from simtools.evaluation.lockstep import FlightSetup, fly
    from simtools.evaluation.suite import load_models, named_site, random_site

    models = load_models()
    sites = [
        random_site(int(n.split("-")[1]), 80.0) if n.startswith("random-") else named_site(n)
        for n in LOCKSTEP_SITES
    ]
    target_s = flight_hours * 3600.0
    wall0 = time.monotonic()
    flown_s = 0.0
    gc.collect()
    samples = [Sample(0.0, 0.0, 0, usage(), None, True, "loaded")]
    log_sample(samples[-1], log)
    for k in itertools.count():
        # Not a flight of under a second: the planner's first cycle is at 0 s, so a
        # flight capped at less than a cycle adds no time (and the soak would not end).
        if target_s - flown_s < 1.0:
            break
        site = sites[k % len(sites)]
        planner = LOCKSTEP_PLANNERS[k % len(LOCKSTEP_PLANNERS)]
        setup = FlightSetup(
            site.start_ne_m,
            site.goal_ne_m,
            planner=planner,
            seed=k,
            segmentation=segmentation,
            prior="none",
            max_time_s=min(max_time_s, target_s - flown_s),
        )
        result = fly(site.world, setup, models)
        flown_s += float(result.times_s[-1]) if len(result.times_s) else 0.0
        if flown_s == samples[-1].flight_s:
            raise RuntimeError(f"soak: flight {k} ({site.name}, {planner}) flew no time")
        note = f"{site.name} {planner} seed {k}: {'reached' if result.reached else 'not reached'}"
        samples.append(Sample(time.monotonic() - wall0, flown_s, k + 1, usage(), None, True, note))
        log_sample(samples[-1], log)
    return samples


def lockstep_warm_up_s(samples: Sequence[Sample]) -> float:
    """The lockstep soak's warm-up, flight seconds: :data:`WARM_UP_SHARE` of the flight
    time, and at least the first round of flights (every site with every planner once:
    each site's map and each planner's buffers allocated)."""
    first_round = len(LOCKSTEP_SITES) * len(LOCKSTEP_PLANNERS)
    checkpoints = [s for s in samples if s.checkpoint]
    round_s = checkpoints[min(first_round, len(checkpoints) - 1)].flight_s
    return max(WARM_UP_SHARE * checkpoints[-1].flight_s, round_s)


def log_sample(s: Sample, log: Log) -> None:
    """One sample as one line (the soak's progress)."""
    u = s.usage
    tasks = "-" if s.tasks is None else s.tasks
    log(
        f"soak: wall {_hms(s.wall_s)} flight {_hms(s.flight_s)} missions {s.missions} "
        f"rss {u.rss_kib / 1024:.1f} MiB threads {u.threads} tasks {tasks} fds {u.fds} "
        f"{'*' if s.checkpoint else ' '} {s.note}"
    )


__all__ = [
    "EXECUTOR_CAP",
    "LOCKSTEP_PLANNERS",
    "LOCKSTEP_SITES",
    "RSS_GROWTH_TARGET_PCT",
    "WARM_UP_SHARE",
    "Growth",
    "Sample",
    "Summary",
    "Usage",
    "lockstep_soak",
    "lockstep_warm_up_s",
    "log_sample",
    "summarise",
    "summary_lines",
    "table",
    "usage",
    "write_section",
]
