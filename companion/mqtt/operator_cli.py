"""The ``mission`` console command: the document commands (``validate``, ``schema``:
:mod:`mission.cli`) and the operator's over MQTT (``upload``, ``start`` ... ``land``,
``status``: :mod:`companion.mqtt.operator`; ``watch``: :mod:`companion.mqtt.watch`).

It lives here, beside the MQTT code, so that the ``mission`` package stays a leaf
(the schema imports nothing of the companion but its core).
``python -m companion.mqtt.operator_cli`` is the same command.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from companion.mqtt.operator import add_operator_commands
from companion.mqtt.watch import add_watch_command
from mission.cli import add_document_commands


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mission",
        description="Check mission files, and fly them over MQTT (the operator's side).",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    add_document_commands(sub)
    add_operator_commands(sub)
    add_watch_command(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run one ``mission`` command; its exit code."""
    args = build_parser().parse_args(argv)
    return int(args.handler(args))


if __name__ == "__main__":
    sys.exit(main())
