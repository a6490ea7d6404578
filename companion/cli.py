"""``companion``: the companion-computer application.

Sub-commands that need the simulator (``demo``, ``plan``, ``train gate``,
``eval gate``) are not part of this package: they are plugins registered under
the ``companion.commands`` entry-point group (``simtools.cli``), so that the
runtime package never imports the mock. Each plugin is a callable
``(subparsers, groups) -> None`` where ``groups`` maps ``train``/``eval``/
``export`` to their sub-command groups; every leaf parser sets ``handler``.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import sys
import threading
import time
import traceback
from collections.abc import Coroutine, Sequence
from concurrent.futures import ThreadPoolExecutor
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, TypeVar

from companion.errors import CompanionError
from companion.exit_codes import EXIT_ABORTED
from companion.link import LinkConfig, VehicleLink, configure_logging
from companion.perception import cli as perception_cli
from companion.report import add_report_parser

T = TypeVar("T")

log = logging.getLogger("companion")

PLUGIN_GROUP = "companion.commands"


async def _link_check(url: str, timeout_s: float) -> int:
    async with VehicleLink(LinkConfig(url, discovery_timeout_s=timeout_s)) as link:
        status = await link.wait_for_telemetry(timeout_s)
    print(
        f"autopilot={status.autopilot} connected={status.connected} armed={status.armed} "
        f"mode={status.flight_mode} health_ok={status.health_ok} "
        f"ned=({status.north_m}, {status.east_m}, {status.down_m}) yaw_deg={status.yaw_deg} "
        f"battery_pct={status.battery_pct}"
    )
    return 0 if status.connected else 1


def _link_check_command(args: argparse.Namespace) -> int:
    return asyncio.run(_link_check(args.url, args.timeout_s))


async def _run_mission(args: argparse.Namespace) -> int:
    import dataclasses
    import signal

    from companion.entry import RunOptions, run, validate_inputs
    from companion.runtime.config import AppConfig
    from mission.model import MissionError, load_mission

    config = AppConfig.load(args.config) if args.config else AppConfig()
    # The broker from the command line; credentials only from the config or the
    # environment (a password on a command line is visible to every user).
    mqtt = dataclasses.replace(
        config.mqtt,
        broker_url=args.broker or config.mqtt.broker_url,
        vehicle_id=args.vehicle_id or config.mqtt.vehicle_id,
    ).with_environment(os.environ)
    config = dataclasses.replace(config, mqtt=mqtt)
    if args.mission is None and mqtt.broker_url is None:
        print("companion: --mission is required without --broker", file=sys.stderr)
        return 2
    mission = None
    if args.mission is not None:
        try:
            mission = load_mission(args.mission)
        except MissionError as exc:
            print(f"companion: mission {args.mission}: {exc}", file=sys.stderr)
            return 2
    options = RunOptions(
        args.connect,
        args.camera,
        mission,
        config,
        args.world,
        args.log,
        site_map=args.site_map,
        maps_dir=args.maps_dir,
    )
    validate_inputs(options)
    loop = asyncio.get_running_loop()
    shutdown: asyncio.Future[None] = loop.create_future()

    def stop() -> None:
        if not shutdown.done():
            shutdown.set_result(None)

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop)
    try:
        result = await run(options, shutdown)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
    print(result.line(), flush=True)
    if mqtt.broker_url is not None and shutdown.done():
        return 0  # a service stopped by SIGTERM/SIGINT: a clean stop, whatever it flew
    # 4: the mission ended early (a failsafe acted); a service must not restart and
    # fly it again from preflight (RestartPreventExitStatus in systemd/).
    return 0 if result.mission_state == "done" else EXIT_ABORTED


class _UnjoinedExecutor(ThreadPoolExecutor):
    """The event loop's default executor, whose shutdown does not wait for its workers.

    asyncio.run() ends by waiting for every ``to_thread`` call still running, with no
    time limit (Python 3.11): a MAVSDK call that never returns (``set_rate_position``
    at 50 % packet loss) kept a finished run from ever exiting. Such a worker is left
    to :func:`exit_with`, which reports it and exits with the run's code.
    """

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        super().shutdown(wait=False, cancel_futures=True)


def run_to_end(main: Coroutine[Any, Any, T]) -> T:
    """``asyncio.run(main)``, except that a worker thread stuck in a call does not
    keep it from returning (:class:`_UnjoinedExecutor`)."""
    with asyncio.Runner() as runner:
        runner.get_loop().set_default_executor(_UnjoinedExecutor())
        return runner.run(main)


def _run_command(args: argparse.Namespace) -> int:
    try:
        code = run_to_end(_run_mission(args))
    except CompanionError as exc:
        print(f"companion: {exc}", file=sys.stderr)
        code = 1
    except Exception:  # a bug: its traceback, then the documented code for other errors
        traceback.print_exc()
        code = 1
    return exit_with(code)


# How long the threads still running when a run has ended may take to finish.
THREAD_GRACE_S = 5.0


def leftover_threads(grace_s: float) -> list[threading.Thread]:
    """The threads, besides the main one, still running after waiting up to ``grace_s``
    seconds in all for them to finish. Threads the interpreter did not start (a
    native library's, seen once they called into Python) cannot be joined and are
    left out."""
    deadline_s = time.monotonic() + grace_s
    left = []
    for thread in threading.enumerate():
        if thread is threading.main_thread() or isinstance(thread, threading._DummyThread):
            continue
        thread.join(max(0.0, deadline_s - time.monotonic()))
        if thread.is_alive():
            left.append(thread)
    return left


def exit_with(code: int, grace_s: float = THREAD_GRACE_S) -> int:
    """``code``, once every thread of the run has finished.

    Should one still run after ``grace_s`` (a bug: every resource stops its
    threads on exit), the process ends here with ``code`` after flushing its
    output, without interpreter shutdown: that would end a daemon thread that
    returns from native code with pthread_exit, which a C++ ``catch (...)`` on its
    stack (OpenCV's, MAVSDK's) turns into SIGABRT ("FATAL: exception not rethrown",
    exit 134), and would wait forever for a non-daemon one. A supervisor must see
    the mission's outcome, not a crash.
    """
    left = leftover_threads(grace_s)
    if not left:
        return code
    names = ", ".join(f"{t.name!r}{' (daemon)' if t.daemon else ''}" for t in left)
    log.error("still running after the run: %s; exiting with %d at once", names, code)
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="companion", description="The companion-computer application (see the README)."
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="-v info, -vv debug")
    sub = parser.add_subparsers(dest="command", required=True)
    check = sub.add_parser("link-check", help="connect to the autopilot and print its state")
    check.add_argument("--url", required=True, help="MAVSDK URL, e.g. udpin://0.0.0.0:14540")
    check.add_argument("--timeout-s", type=float, default=10.0)
    check.set_defaults(handler=_link_check_command)
    run = sub.add_parser(
        "run", help="fly a mission: camera, gate, segmentation, cost map, planner, setpoints"
    )
    run.add_argument("--connect", required=True, help="MAVSDK URL, e.g. udpin://0.0.0.0:14540")
    run.add_argument(
        "--camera",
        required=True,
        help="what OpenCV opens (device index, file, RTSP) or an MJPEG URL",
    )
    run.add_argument(
        "--mission",
        type=Path,
        default=None,
        help="mission YAML (required without --broker; with it, flown first)",
    )
    run.add_argument(
        "--broker",
        default=None,
        help="mqtt://HOST[:PORT] or mqtts://HOST[:PORT]: missions and telemetry over MQTT "
        "(credentials: COMPANION_MQTT_USERNAME/_PASSWORD, e.g. from systemd's environment "
        "file; config mqtt.username/password only where that file is private)",
    )
    run.add_argument("--vehicle-id", default=None, help="the <id> of companion/<id>/... topics")
    run.add_argument("--config", type=Path, default=None, help="application settings YAML")
    run.add_argument("--world", type=Path, default=None, help="site map used as the prior")
    run.add_argument(
        "--log",
        type=Path,
        default=None,
        help="flight log (MCAP); each flight's map goes beside it (LOG-STEM.MISSION.map.npz)",
    )
    run.add_argument(
        "--site-map",
        type=Path,
        default=None,
        metavar="FILE",
        help="a saved map (.npz: a flight's, or a site's) to start from as the prior",
    )
    run.add_argument(
        "--maps-dir",
        type=Path,
        default=None,
        help="keep one map per site here (SITE.npz): each mission starts from its site's "
        "map and merges its own into it (the service: /var/lib/companion/maps)",
    )
    run.set_defaults(handler=_run_command)
    add_report_parser(sub)
    groups = perception_cli.add_parsers(sub)
    for plugin in entry_points(group=PLUGIN_GROUP):
        plugin.load()(sub, groups)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    configure_logging(args.verbose)
    try:
        return int(args.handler(args))
    except CompanionError as exc:
        print(f"companion: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
