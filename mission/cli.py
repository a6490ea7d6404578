"""``mission validate`` and ``mission schema``: check mission files before they are
uploaded or flown.

These two need nothing but the document schema; the ``mission`` console command
adds the operator's commands over MQTT (``companion.mqtt.operator_cli``, which
registers these with :func:`add_document_commands`). ``python -m mission`` runs
these two alone.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mission.model import MissionError, MissionRejected, load_mission, mission_schema


def add_document_commands(sub: Any) -> None:
    """Register ``validate`` and ``schema``; each sets ``handler`` (args -> exit code)."""
    validate = sub.add_parser("validate", help="validate mission YAML files")
    validate.add_argument("files", type=Path, nargs="+")
    validate.set_defaults(handler=_validate)
    schema = sub.add_parser("schema", help="print the JSON Schema of a mission document")
    schema.set_defaults(handler=_schema)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m mission``: ``validate`` and ``schema``."""
    parser = argparse.ArgumentParser(prog="mission", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    add_document_commands(sub)
    args = parser.parse_args(argv)
    return int(args.handler(args))


def _schema(args: argparse.Namespace) -> int:
    sys.stdout.write(schema_text())
    return 0


def _validate(args: argparse.Namespace) -> int:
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
