"""``companion``: the companion-computer application."""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from companion.errors import CompanionError
from companion.link import LinkConfig, VehicleLink
from companion.perception import cli as perception_cli


async def _link_check(url: str, timeout_s: float) -> int:
    async with VehicleLink(LinkConfig(url, discovery_timeout_s=timeout_s)) as link:
        status = await link.status()
        # Telemetry follows the first heartbeat by a moment; give it until the deadline.
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while (status.north_m is None or not status.health_ok) and loop.time() < deadline:
            await asyncio.sleep(0.25)
            status = await link.status()
    print(
        f"autopilot={status.autopilot} connected={status.connected} armed={status.armed} "
        f"mode={status.flight_mode} health_ok={status.health_ok} "
        f"ned=({status.north_m}, {status.east_m}, {status.down_m}) yaw_deg={status.yaw_deg} "
        f"battery_pct={status.battery_pct}"
    )
    return 0 if status.connected else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="companion", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true")
    sub = parser.add_subparsers(dest="command", required=True)
    check = sub.add_parser("link-check", help="connect to the autopilot and print its state")
    check.add_argument("--url", required=True, help="MAVSDK URL, e.g. udpin://0.0.0.0:14540")
    check.add_argument("--timeout-s", type=float, default=10.0)
    demo = sub.add_parser("demo", help="fly a mission against the bundled mock vehicle")
    demo.add_argument("--mission", type=Path, default=None, help="mission YAML")
    demo.add_argument("--flavour", choices=["px4", "ardupilot"], default="px4")
    plan = sub.add_parser("plan", help="fly a planner over a site map (no camera, no sockets)")
    plan.add_argument("--world", type=Path, required=True)
    plan.add_argument("--start", type=_point, required=True, metavar="NORTH,EAST")
    plan.add_argument("--goal", type=_point, required=True, metavar="NORTH,EAST")
    plan.add_argument(
        "--planner", choices=["dwa", "semantic-dwa", "hierarchical"], default="hierarchical"
    )
    plan.add_argument("--cost-profile", default="default")
    plan.add_argument("--out", type=Path, required=True)
    plan.add_argument("--max-time-s", type=float, default=400.0)
    perception_cli.add_parsers(sub)
    return parser


def _point(text: str) -> tuple[float, float]:
    try:
        north, east = (float(x) for x in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: expected NORTH,EAST in metres") from exc
    return north, east


def _plan(args: argparse.Namespace) -> int:
    from companion.planning.offline import run_plan

    flight = run_plan(
        args.world,
        args.start,
        args.goal,
        args.planner,
        args.cost_profile,
        args.out,
        args.max_time_s,
    )
    print(f"wrote {args.out / 'trajectory.csv'} and {args.out / 'plan.png'}")
    print(
        f"flight_m={flight.flight_m:.1f} unreliable_m={flight.unreliable_m:.1f} "
        f"reached={str(flight.reached).lower()}"
    )
    return 0


async def _demo(mission: Path | None, flavour: str) -> int:
    from companion.demo import DEFAULT_MISSION, run_demo

    result = await run_demo(mission or DEFAULT_MISSION, flavour)
    print(
        f"flight_m={result.flight_m:.1f} duration_s={result.duration_s:.1f} "
        f"final_error_m={result.final_error_m:.2f} reached={str(result.reached).lower()}"
    )
    return 0 if result.reached else 1


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING)
    try:
        if args.command == "link-check":
            return asyncio.run(_link_check(args.url, args.timeout_s))
        if args.command == "plan":
            return _plan(args)
        if args.command == "demo":
            return asyncio.run(_demo(args.mission, args.flavour))
        if args.command in ("train", "eval", "export"):
            return perception_cli.run(args)
    except CompanionError as exc:
        print(f"companion: {exc}", file=sys.stderr)
        return 1
    return 2


if __name__ == "__main__":
    sys.exit(main())
