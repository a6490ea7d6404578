"""``companion soak lockstep`` and ``companion soak service`` (:mod:`simtools.soak`):
run a soak, print its samples and its summary against the targets, write its
section of ``docs/soak.md``."""

from __future__ import annotations

import argparse
import asyncio
import os
import platform
import shlex
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

DEFAULT_OUT = Path("docs/soak.md")


def add_soak_commands(sub: Any) -> None:
    """Register ``soak lockstep`` and ``soak service``."""
    soak = sub.add_parser("soak", help="long runs: memory, threads, tasks, descriptors")
    kinds = soak.add_subparsers(dest="soak", required=True)
    lockstep = kinds.add_parser(
        "lockstep", help="lockstep flights back to back in one process (faster than real time)"
    )
    lockstep.add_argument("--flight-hours", type=float, default=2.0, help="simulated flight")
    lockstep.add_argument("--segmentation", choices=["learned", "oracle"], default="learned")
    lockstep.add_argument("--max-time-s", type=float, default=300.0, help="per flight")
    lockstep.add_argument("--out", type=Path, default=DEFAULT_OUT)
    lockstep.set_defaults(handler=_lockstep)
    service = kinds.add_parser(
        "service", help="companion run --broker against the mock: missions one after another"
    )
    service.add_argument("--minutes", type=float, default=10.0, help="wall time")
    service.add_argument("--hop-m", type=float, default=60.0, help="goal north and east of home")
    service.add_argument("--sample-period-s", type=float, default=5.0)
    service.add_argument("--workdir", type=Path, default=None, help="logs (default: a temp dir)")
    service.add_argument("--out", type=Path, default=DEFAULT_OUT)
    service.set_defaults(handler=_service)


def _header(title: str, wall_s: float) -> list[str]:
    command = "companion " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    return [
        f"## {title}",
        "",
        f"`{command}`, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
        f"{wall_s / 60:.1f} min wall; {platform.machine()}, {os.cpu_count()} CPUs, "
        f"load average at the end {load}; Python {platform.python_version()}.",
        "",
    ]


def _report(
    title: str,
    intro: Sequence[str],
    samples: Any,
    warm_up_s: float,
    clock: str,
    out: Path,
    wall_s: float,
    extra: Sequence[str] = (),
) -> bool:
    from simtools.soak import summarise, summary_lines, table, write_section

    summary = summarise(samples, warm_up_s, clock)
    body = [
        *_header(title, wall_s),
        *intro,
        "",
        *summary_lines(summary),
        *extra,
        "",
        "Samples (`*`: a checkpoint, between flights; the summary compares those):",
        "",
        *table(samples),
        "",
    ]
    print("\n".join(summary_lines(summary)))
    write_section(out, title.split(":")[0].lower().replace(" ", "-"), body)
    print(f"wrote {out}")
    return summary.passed


def _lockstep(args: argparse.Namespace) -> int:
    from simtools.soak import (
        LOCKSTEP_PLANNERS,
        LOCKSTEP_SITES,
        lockstep_soak,
        lockstep_warm_up_s,
    )

    t0 = time.monotonic()
    samples = lockstep_soak(args.flight_hours, args.segmentation, args.max_time_s)
    wall_s = time.monotonic() - t0
    flown_s = samples[-1].flight_s
    intro = [
        f"{samples[-1].missions} lockstep flights back to back in one process "
        f"(`simtools/evaluation/lockstep.py`: the app's perception and planning steps), "
        f"{flown_s / 3600:.2f} simulated flight-hours in {wall_s / 60:.1f} min wall "
        f"({flown_s / wall_s:.1f}x real time): sites {', '.join(LOCKSTEP_SITES)} in turn, "
        f"planners {', '.join(LOCKSTEP_PLANNERS)} in turn, a new drift seed each flight, "
        f"{args.segmentation} segmentation, learned gate, prior none, at most "
        f"{args.max_time_s:g} s a flight. One thread, no event loop (tasks: -). "
        f"Warm-up: the first {lockstep_warm_up_s(samples) / 60:.1f} min of flight "
        f"(10 % of it, and at least every site with every planner once).",
    ]
    ok = _report(
        "Lockstep: two flight-hours"
        if args.flight_hours == 2.0
        else f"Lockstep-{args.flight_hours:g}h: {args.flight_hours:g} flight-hours",
        intro,
        samples,
        lockstep_warm_up_s(samples),
        "flight",
        args.out,
        wall_s,
    )
    return 0 if ok else 1


def _service(args: argparse.Namespace) -> int:
    from simtools.soak import WARM_UP_SHARE
    from simtools.soak_service import service_soak

    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="companion-soak-"))
    t0 = time.monotonic()
    result = asyncio.run(service_soak(args.minutes, workdir, args.hop_m, args.sample_period_s))
    wall_s = time.monotonic() - t0
    done = sum(o.watch_rc == 0 for o in result.outcomes)
    durations = [o.duration_s for o in result.outcomes]
    intro = [
        f"`companion -v run --broker` (service mode) in its own process against `sitl-mock "
        f"run` (ArduPilot flavour, Baxall) and a local mosquitto, {len(result.outcomes)} "
        f"missions in a row uploaded with `mission upload --start` and followed with "
        f"`mission watch --until-end` (alternately {args.hop_m:g} m north and east of home "
        f"and back, around a no-fly zone, landing at the end): {done} ended done, "
        f"{len(result.outcomes) - done} not; {min(durations):.0f}-{max(durations):.0f} s "
        f"each. Sampled every {args.sample_period_s:g} s from `/proc/<pid>` and the "
        f"companion's health line (asyncio tasks, every 10 s). The companion's exit code "
        f"after SIGTERM: {result.companion_rc}. Warm-up: the first "
        f"{100 * WARM_UP_SHARE:g} % of the wall time.",
    ]
    ok = _report(
        "Service: ten minutes"
        if args.minutes == 10.0
        else f"Service-{args.minutes:g}min: {args.minutes:g} minutes",
        intro,
        result.samples,
        WARM_UP_SHARE * 60.0 * args.minutes,
        "wall",
        args.out,
        wall_s,
    )
    return 0 if ok and result.companion_rc == 0 and done == len(result.outcomes) else 1
