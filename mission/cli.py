"""``mission``: check mission files before they are uploaded or flown."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from mission.model import MissionError, MissionRejected, load_mission, mission_schema
from mission.operator import add_operator_commands


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="mission", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    validate = sub.add_parser("validate", help="validate mission YAML files")
    validate.add_argument("files", type=Path, nargs="+")
    sub.add_parser("schema", help="print the JSON Schema of a mission document")
    add_operator_commands(sub)  # upload, start ... land, status, watch (mission/operator.py)
    args = parser.parse_args(argv)
    if getattr(args, "handler", None) is not None:
        return int(args.handler(args))
    if args.command == "schema":
        sys.stdout.write(schema_text())
        return 0
    failed = 0
    for path in args.files:
        try:
            m = load_mission(path)
        except MissionRejected as exc:
            print(f"{path}: INVALID: {len(exc.errors)} error(s)", file=sys.stderr)
            for error in exc.errors:
                print(f"  {error.path}: {error.reason}", file=sys.stderr)
            failed += 1
            continue
        except (MissionError, OSError) as exc:
            print(f"{path}: INVALID: {exc}", file=sys.stderr)
            failed += 1
            continue
        if m.frame == "global":
            print(
                f"{path}: OK: {m.name!r} (global frame), {len(m.targets)} target(s), "
                f"{m.altitude_m:.0f} m altitude, planner {m.planner}"
            )
            continue
        legs, here = 0.0, (0.0, 0.0)
        for p in m.targets:
            legs += math.hypot(p.north_m - here[0], p.east_m - here[1])
            here = (p.north_m, p.east_m)
        print(
            f"{path}: OK: {m.name!r}, {len(m.targets)} target(s), {legs:.0f} m of legs, "
            f"{m.altitude_m:.0f} m altitude, planner {m.planner}"
        )
    return 1 if failed else 0


def schema_text() -> str:
    """What ``mission schema`` prints (and ``mission/mission.schema.json`` holds)."""
    return json.dumps(mission_schema(), indent=2, sort_keys=True) + "\n"


if __name__ == "__main__":
    sys.exit(main())
