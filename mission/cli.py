"""``mission``: check mission files before they are uploaded or flown."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from mission.model import MissionError, load_mission


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="mission", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    validate = sub.add_parser("validate", help="validate mission YAML files")
    validate.add_argument("files", type=Path, nargs="+")
    args = parser.parse_args(argv)
    failed = 0
    for path in args.files:
        try:
            m = load_mission(path)
        except (MissionError, OSError) as exc:
            print(f"{path}: INVALID: {exc}", file=sys.stderr)
            failed += 1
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


if __name__ == "__main__":
    sys.exit(main())
