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
    return parser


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
        if args.command == "demo":
            return asyncio.run(_demo(args.mission, args.flavour))
    except CompanionError as exc:
        print(f"companion: {exc}", file=sys.stderr)
        return 1
    return 2


if __name__ == "__main__":
    sys.exit(main())
