"""``sitl-mock``: run the mock vehicle from the command line."""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.core.camera_model import DEFAULT_MOUNT_PITCH_DEG, CameraModel
from sitl_mock.camera_server import CameraServer, CameraServerConfig
from sitl_mock.faults import FaultPlan, TimeWindow
from sitl_mock.follow import FollowConfig, serve_camera
from sitl_mock.links import LinkSpec
from sitl_mock.modes import Flavour
from sitl_mock.vehicle import MockVehicle, VehicleConfig

log = logging.getLogger("sitl_mock")


def _command_id(text: str) -> int:
    """A MAV_CMD by number or by name (``MAV_CMD_`` may be left off)."""
    if text.isdigit():
        return int(text)
    name = text.upper()
    name = name if name.startswith("MAV_CMD_") else f"MAV_CMD_{name}"
    value = getattr(mavlink, name, None)
    if not isinstance(value, int):
        raise argparse.ArgumentTypeError(f"unknown command {text!r}")
    return value


def _message_id(text: str) -> int:
    """A MAVLink message by id or by name (``MAVLINK_MSG_ID_`` may be left off)."""
    if text.isdigit():
        return int(text)
    name = text.upper().removeprefix("MAVLINK_MSG_ID_")
    value = getattr(mavlink, f"MAVLINK_MSG_ID_{name}", None)
    if not isinstance(value, int):
        raise argparse.ArgumentTypeError(f"unknown message {text!r}")
    return value


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"--param {text!r}: expected NAME=VALUE")
    try:
        return name, float(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--param {text!r}: value is not a number") from exc


def _home(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError("--home: expected LAT,LON,ALT (degrees, degrees, m AMSL)")
    lat, lon, alt = (float(p) for p in parts)
    return lat, lon, alt


def _pair(text: str) -> tuple[float, float]:
    try:
        a, b = (float(p) for p in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: expected two numbers, A,B") from exc
    return a, b


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(p) for p in text.lower().split("x"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: expected WIDTHxHEIGHT") from exc
    return w, h


def _link(text: str) -> LinkSpec:
    try:
        return LinkSpec.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def _window(text: str) -> TimeWindow:
    try:
        return TimeWindow.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sitl-mock", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run a simulated autopilot")
    run.add_argument("--flavour", type=Flavour, choices=list(Flavour), default=Flavour.PX4)
    run.add_argument(
        "--link",
        type=_link,
        action="append",
        required=True,
        help="udpout:HOST:PORT, udpin:HOST:PORT, tcpin:HOST:PORT or tcpout:HOST:PORT; repeatable",
    )
    run.add_argument(
        "--home", type=_home, default=(47.397742, 8.545594, 488.0), metavar="LAT,LON,ALT"
    )
    run.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE")
    run.add_argument(
        "--estimator-ready-s",
        type=float,
        default=None,
        help="seconds until the position estimate is valid and arming is allowed "
        "(default: the flavour's, PX4 2 s, ArduPilot 35 s as a real EKF)",
    )
    run.add_argument("--truth-log", type=Path, help="CSV of truth beside estimate")
    scene = run.add_argument_group("world, camera and drift")
    scene.add_argument("--world", type=Path, help="world folder (see README: world format)")
    scene.add_argument(
        "--world-home",
        type=_pair,
        metavar="NORTH,EAST",
        help="home in world metres (default: centre)",
    )
    scene.add_argument("--camera-port", type=int, help="serve the camera over HTTP (0 = free port)")
    scene.add_argument("--camera-host", default="127.0.0.1")
    scene.add_argument("--camera-rate-hz", type=float, default=15.0)
    scene.add_argument("--camera-size", type=_size, default=(640, 480), metavar="WIDTHxHEIGHT")
    scene.add_argument("--camera-hfov-deg", type=float, default=70.0)
    scene.add_argument(
        "--camera-pitch-deg",
        type=float,
        default=DEFAULT_MOUNT_PITCH_DEG,
        help="mount tilt from nadir",
    )
    scene.add_argument("--no-drift", action="store_true", help="publish the truth (zero drift)")
    scene.add_argument("--drift-seed", type=int, default=0)
    faults = run.add_argument_group("fault injection")
    faults.add_argument("--packet-loss", type=float, default=0.0, help="probability 0..1")
    faults.add_argument("--latency-ms", type=float, default=0.0)
    faults.add_argument(
        "--jitter-ms",
        type=float,
        default=0.0,
        help="a further delay per packet, uniform in [0, JITTER_MS)",
    )
    faults.add_argument(
        "--cut",
        type=_window,
        action="append",
        default=[],
        metavar="START:DURATION",
        help="link cut, seconds after start",
    )
    faults.add_argument(
        "--heartbeat-stop", type=_window, action="append", default=[], metavar="START:DURATION"
    )
    faults.add_argument(
        "--refuse",
        type=_command_id,
        action="append",
        default=[],
        metavar="CMD",
        help="answer this MAV_CMD with DENIED",
    )
    faults.add_argument(
        "--ignore",
        type=_command_id,
        action="append",
        default=[],
        metavar="CMD",
        help="never answer this MAV_CMD",
    )
    faults.add_argument(
        "--silence",
        type=_message_id,
        action="append",
        default=[],
        metavar="MSG",
        help="never send this message (id or name, e.g. 32 or LOCAL_POSITION_NED), "
        "even when asked for it; repeatable",
    )
    faults.add_argument("--seed", type=int, default=0)

    camera = sub.add_parser(
        "camera",
        help="serve the mock's camera, posed by any autopilot's LOCAL_POSITION_NED/ATTITUDE",
    )
    camera.add_argument("--world", type=Path, required=True, help="world folder")
    camera.add_argument(
        "--connect",
        required=True,
        help="the autopilot, on a link of its own: tcpout://HOST:PORT (ArduCopter SITL's "
        "SERIAL1 is 5762 + 10*I), udpin://HOST:PORT, udpout://HOST:PORT",
    )
    camera.add_argument("--port", type=int, default=0, help="HTTP port (0 = a free one)")
    camera.add_argument("--host", default="127.0.0.1")
    camera.add_argument("--rate-hz", type=float, default=15.0, help="frames per second")
    camera.add_argument(
        "--world-home",
        type=_pair,
        metavar="NORTH,EAST",
        help="the autopilot's local NED origin in world metres (default: centre)",
    )
    camera.add_argument("--camera-size", type=_size, default=(640, 480), metavar="WIDTHxHEIGHT")
    camera.add_argument("--camera-hfov-deg", type=float, default=70.0)
    camera.add_argument(
        "--camera-pitch-deg",
        type=float,
        default=DEFAULT_MOUNT_PITCH_DEG,
        help="mount tilt from nadir",
    )
    camera.add_argument("--stream-hz", type=float, default=25.0, help="pose rate asked for")
    camera.add_argument("--seed", type=int, default=0)

    dataset = sub.add_parser("dataset", help="render image/mask pairs from a world for training")
    dataset.add_argument("--world", type=Path, required=True)
    dataset.add_argument("--frames", type=int, required=True)
    dataset.add_argument("--out", type=Path, required=True)
    dataset.add_argument("--seed", type=int, default=0)
    dataset.add_argument("--camera-size", type=_size, default=(768, 512), metavar="WIDTHxHEIGHT")
    dataset.add_argument("--camera-hfov-deg", type=float, default=70.0)
    dataset.add_argument(
        "--camera-pitch-deg",
        type=float,
        default=DEFAULT_MOUNT_PITCH_DEG,
        help="mount tilt from nadir, degrees (recorded in dataset.json)",
    )
    dataset.add_argument("--altitude-m", type=_pair, default=(20.0, 40.0), metavar="MIN,MAX")
    dataset.add_argument("--max-tilt-deg", type=float, default=8.0)

    world = sub.add_parser("world", help="generate or show worlds")
    wsub = world.add_subparsers(dest="world_command", required=True)
    gen = wsub.add_parser("generate", help="seeded procedural world")
    gen.add_argument("--preset", choices=["baxall", "singapore", "random"], required=True)
    gen.add_argument("--seed", type=int, default=1)
    gen.add_argument("--size-m", type=float, default=160.0)
    gen.add_argument("--mpp", type=float, default=None, help="metres per pixel")
    gen.add_argument("--out", type=Path, required=True)
    show = wsub.add_parser("show", help="orthophoto beside labels, legend and scale bar")
    show.add_argument("world_dir", type=Path)
    show.add_argument("--out", type=Path, required=True)
    return parser


def _world(args: argparse.Namespace) -> int:
    from companion.core.sitemap import load_world, save_world
    from sitl_mock.worldgen import generate
    from sitl_mock.worldshow import show

    if args.world_command == "generate":
        world = generate(args.preset, args.seed, args.size_m, args.mpp)
        save_world(world, args.out)
        print(
            f"wrote {args.out}: {world.labels.shape[1]}x{world.labels.shape[0]} px at "
            f"{world.metres_per_pixel} m/px"
        )
    else:
        show(load_world(args.world_dir), args.out)
        print(f"wrote {args.out}")
    return 0


def config_from_args(args: argparse.Namespace) -> VehicleConfig:
    lat, lon, alt = args.home
    plan = FaultPlan(
        packet_loss=args.packet_loss,
        latency_s=args.latency_ms / 1000.0,
        jitter_s=args.jitter_ms / 1000.0,
        link_cuts=tuple(args.cut),
        heartbeat_outages=tuple(args.heartbeat_stop),
        refused_commands=frozenset(args.refuse),
        ignored_commands=frozenset(args.ignore),
        silenced_messages=tuple(args.silence),
        seed=args.seed,
    )
    camera = None
    if args.camera_port is not None:
        camera = CameraServerConfig(
            host=args.camera_host,
            port=args.camera_port,
            rate_hz=args.camera_rate_hz,
            camera=_camera_model(args),
            seed=args.seed,
        )
    return VehicleConfig(
        world=args.world,
        world_home_ne_m=args.world_home,
        camera=camera,
        drift=not args.no_drift,
        drift_seed=args.drift_seed,
        flavour=args.flavour,
        links=tuple(args.link),
        home_lat_deg=lat,
        home_lon_deg=lon,
        home_alt_m=alt,
        estimator_ready_s=args.estimator_ready_s,
        param_overrides=dict(args.param),
        truth_log=args.truth_log,
        faults=plan,
    )


def _camera_model(args: argparse.Namespace) -> CameraModel:
    """The camera the ``--camera-size``, ``--camera-hfov-deg`` and ``--camera-pitch-deg``
    options describe (``run`` and ``camera`` share them)."""
    width, height = args.camera_size
    return CameraModel(
        width, height, math.radians(args.camera_hfov_deg), math.radians(args.camera_pitch_deg)
    )


def follow_config_from_args(args: argparse.Namespace) -> FollowConfig:
    return FollowConfig(
        world=args.world,
        connect=args.connect,
        camera=CameraServerConfig(
            host=args.host,
            port=args.port,
            rate_hz=args.rate_hz,
            camera=_camera_model(args),
            seed=args.seed,
        ),
        world_home_ne_m=args.world_home,
        stream_hz=args.stream_hz,
    )


def _until_signalled() -> asyncio.Future[None]:
    """A future that SIGINT or SIGTERM completes."""
    loop = asyncio.get_running_loop()
    stop: asyncio.Future[None] = loop.create_future()

    def on_signal(signame: str) -> None:
        log.info("%s: shutting down", signame)
        if not stop.done():
            stop.set_result(None)

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, on_signal, sig.name)
    return stop


async def follow_until_signalled(config: FollowConfig) -> int:
    """Serve the following camera until SIGINT or SIGTERM."""

    def ready(server: CameraServer) -> None:
        print(f"camera: http://{server.config.host}:{server.port}/stream.mjpg", flush=True)

    await serve_camera(config, _until_signalled(), ready)
    return 0


async def run_until_signalled(config: VehicleConfig) -> int:
    """Run the vehicle until SIGINT or SIGTERM."""
    stop = _until_signalled()
    vehicle = MockVehicle(config)
    run = asyncio.create_task(vehicle.run(stop), name="vehicle")
    await vehicle.ready.wait()
    ports = ", ".join(
        f"{spec} (port {port})" if port else str(spec)
        for spec, port in zip(config.links, vehicle.bound_ports, strict=True)
    )
    print(f"sitl-mock {config.flavour.value} ready: {ports}", flush=True)
    if vehicle.camera_server is not None:
        server = vehicle.camera_server
        print(f"camera: http://{server.config.host}:{server.port}/stream.mjpg", flush=True)
    await run
    # A handler that raised kept the link up, but it is a bug in the mock: say so
    # on the way out, so that a flight against this process cannot hide it.
    for err in vehicle.handler_errors:
        print(
            f"sitl-mock: handling {err.message_type} on {err.channel} at {err.time_s:.2f} s "
            f"raised {err.error}\n{err.traceback}",
            file=sys.stderr,
        )
    return 3 if vehicle.handler_errors else 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    if args.command == "dataset":
        from sitl_mock.dataset import DatasetConfig, write_dataset

        try:
            cfg = DatasetConfig(
                frames=args.frames,
                seed=args.seed,
                camera=_camera_model(args),
                altitude_m=args.altitude_m,
                max_tilt_rad=math.radians(args.max_tilt_deg),
            )
            count = write_dataset(args.world, args.out, cfg)
        except ValueError as exc:
            print(f"sitl-mock: {exc}", file=sys.stderr)
            return 2
        print(f"wrote {count} image/mask pairs to {args.out}")
        return 0
    if args.command == "world":
        try:
            return _world(args)
        except ValueError as exc:
            print(f"sitl-mock: {exc}", file=sys.stderr)
            return 2
    if args.command == "camera":
        try:
            follow = follow_config_from_args(args)
            return asyncio.run(follow_until_signalled(follow))
        except ValueError as exc:  # a bad URL or camera setting, a world that cannot load
            print(f"sitl-mock: {exc}", file=sys.stderr)
            return 2
    if args.command == "run":
        try:
            config = config_from_args(args)
        except ValueError as exc:
            print(f"sitl-mock: {exc}", file=sys.stderr)
            return 2
        try:
            return asyncio.run(run_until_signalled(config))
        except ValueError as exc:  # a world that cannot be loaded or a home outside it
            print(f"sitl-mock: {exc}", file=sys.stderr)
            return 2
    return 2


if __name__ == "__main__":
    sys.exit(main())
