"""``companion report LOG --out DIR``: write ``report.png`` and ``summary.md``."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2

from companion.core.sitemap import World, WorldError, load_world
from companion.errors import ConfigError
from companion.report.drawing import render_report
from companion.report.summary import FlightSummary, fmt_opt, format_summary, summarise
from companion.runtime.flightlog import LogRecord, read_log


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
        f"flight_m={summary.flight_m:.2f} unreliable_m={fmt_opt(summary.unreliable_m, 2)} "
        f"duration_s={summary.duration_s:.1f} keyframe_ratio={fmt_opt(summary.keyframe_ratio, 3)} "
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
