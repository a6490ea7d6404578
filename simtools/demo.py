"""``companion demo``: the whole pipeline flown against the mock vehicle.

Starts the mock autopilot as its own process (as a real one would be) over
the Baxall world with its downward camera served over HTTP, on free local
ports; then runs exactly the code of ``companion run`` against it: MAVSDK
over UDP, the MJPEG camera, the keyframe gate, segmentation with ONNX
Runtime, the cost map, the mission's planner, velocity setpoints in OFFBOARD
(PX4) or GUIDED (ArduPilot). The unreliable distance is scored afterwards
from the mock's truth log against the world's true labels, which the
companion never sees.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import shutil
import signal
import socket
import sys
import tempfile
import time
from collections.abc import AsyncIterator, Callable, Coroutine
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from companion.core.sitemap import World, load_world
from companion.entry import RunOptions, RunResult, run
from companion.runtime.config import WEIGHTS_DIR, AppConfig, CameraConfig, MqttConfig
from mission.model import Mission, load_mission
from simtools.broker import Mosquitto, child_environment
from simtools.processes import stop_process
from simtools.relays import RelayedSetpoint, TcpRelay, UdpRelay

log = logging.getLogger(__name__)

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_MISSION = ROOT / "mission" / "examples" / "baxall-crossing.yaml"
DEFAULT_WORLD = ROOT / "sitl_mock" / "worlds" / "baxall"
DEFAULT_WORLD_HOME_NE_M = (10.0, 10.0)


@dataclass(frozen=True)
class DemoResult:
    """What the demo flew. Distances in metres. ``setpoints_at_vehicle``: every
    setpoint the relay passed on to the vehicle, stamped with the kernel's receive
    time at the relay (local monotonic seconds; over loopback, when the companion's
    MAVLink library sent it). ``broker_url``: the MQTT broker of the flight (the one
    given, or the local one the demo started)."""

    run: RunResult
    reached: bool
    flight_m: float
    unreliable_m: float
    truth_log: Path
    flight_log: Path
    setpoints_at_vehicle: tuple[RelayedSetpoint, ...] = ()
    broker_url: str | None = None

    def line(self) -> str:
        return (
            f"reached={str(self.reached).lower()} flight_m={self.flight_m:.1f} "
            f"unreliable_m={self.unreliable_m:.1f} "
            f"keyframes={self.run.keyframes}/{self.run.frames}"
        )


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def truth_distances(
    truth_csv: Path, world: World, world_home_ne_m: tuple[float, float]
) -> tuple[float, float]:
    """(flight m, unreliable m) of the true track while armed and airborne (> 1 m up).

    A segment counts as unreliable when its end point lies on the world's
    unreliable ground (its classes plus the GPS shadow), by the world's own labels.
    """
    import csv

    with truth_csv.open(newline="") as f:
        rows = [
            r for r in csv.DictReader(f) if r["armed"] == "1" and -float(r["true_down_m"]) > 1.0
        ]
    if len(rows) < 2:
        return 0.0, 0.0
    ne = np.array([[float(r["true_north_m"]), float(r["true_east_m"])] for r in rows])
    row, col, inside = world.pixel_of(ne[:, 0] + world_home_ne_m[0], ne[:, 1] + world_home_ne_m[1])
    bad = np.zeros(len(ne), np.bool_)
    bad[inside] = world.unreliable_mask()[row[inside], col[inside]]  # off the map: unknown
    seg = np.hypot(np.diff(ne[:, 0]), np.diff(ne[:, 1]))
    return float(seg.sum()), float(seg[bad[1:]].sum())


@contextlib.asynccontextmanager
async def mock_process(
    flavour: str,
    mavlink_port: int,
    camera_port: int,
    truth_log: Path,
    world: Path,
    world_home_ne_m: tuple[float, float],
    extra: tuple[str, ...] = (),
) -> AsyncIterator[asyncio.subprocess.Process]:
    """``sitl-mock run`` in its own process (its log beside the truth log); stopped
    with SIGINT on exit, which closes the truth log cleanly."""
    cmd = [
        "-m",
        "sitl_mock",
        "run",
        "--flavour",
        flavour,
        "--link",
        f"udpout:127.0.0.1:{mavlink_port}",
        "--world",
        str(world),
        "--world-home",
        f"{world_home_ne_m[0]},{world_home_ne_m[1]}",
        "--camera-port",
        str(camera_port),
        "--truth-log",
        str(truth_log),
        *extra,
    ]
    mock_log = truth_log.with_name("mock.log")
    with mock_log.open("wb") as stderr:
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            *cmd,
            stdout=asyncio.subprocess.DEVNULL,
            stderr=stderr,
            env=child_environment(),  # only the companion talks to systemd
        )
        try:
            await _wait_for_port(camera_port, proc, mock_log, 20.0)
            yield proc
        finally:
            await stop_process(proc)
    if proc.returncode not in (0, -signal.SIGINT):
        tail = (await asyncio.to_thread(mock_log.read_text, errors="replace"))[-3000:]
        raise RuntimeError(f"sitl-mock exited with {proc.returncode} (a mock bug?): {tail}")


async def _wait_for_port(
    port: int, proc: asyncio.subprocess.Process, mock_log: Path, timeout_s: float
) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.returncode is not None:
            tail = (await asyncio.to_thread(mock_log.read_text, errors="replace"))[-2000:]
            raise RuntimeError(f"sitl-mock exited with {proc.returncode}: {tail}")
        try:
            _, writer = await asyncio.open_connection("127.0.0.1", port)
        except OSError:
            await asyncio.sleep(0.1)
            continue
        writer.close()
        with contextlib.suppress(OSError):
            await writer.wait_closed()
        return
    raise RuntimeError(f"sitl-mock camera port {port} not open within {timeout_s} s")


@contextlib.asynccontextmanager
async def demo_broker(broker_url: str | None) -> AsyncIterator[tuple[str, Mosquitto | None]]:
    """(URL, broker) of the MQTT broker the demo's companion talks to: ``broker_url``
    as given (broker None), or a plain local mosquitto on a free port, its files in a
    temporary folder removed afterwards (see :mod:`simtools.broker`)."""
    if broker_url is not None:
        yield broker_url, None
        return
    workdir = Path(await asyncio.to_thread(tempfile.mkdtemp, prefix="companion-demo-broker-"))
    try:
        async with Mosquitto(workdir) as broker:
            yield broker.url, broker
    finally:
        await asyncio.to_thread(shutil.rmtree, workdir, True)


def demo_config() -> AppConfig:
    """The shipped network trained on renders of the default worlds (the mock's camera).

    One segmentation thread: the mock vehicle and its camera share this machine, as
    the autopilot would not, and a second ONNX Runtime thread buys nothing for this
    network once spinning is off (two threads 14.0 ms, one 13.9 ms a 256x384 frame,
    measured on 2 cores).
    """
    return replace(
        AppConfig(),
        segmentation_weights=WEIGHTS_DIR / "canh-sim.onnx",
        segmentation_threads=1,
    )


@dataclass(frozen=True)
class FlightHandles:
    """What a fault-injecting coroutine can reach while the flight runs."""

    truth_log: Path
    mavlink: UdpRelay
    camera: TcpRelay
    broker_url: str | None = None
    # The broker the demo started (kill() / start() it mid-flight); None when given one.
    broker: Mosquitto | None = None

    def truth_rows(self) -> list[dict[str, str]]:
        """The truth log so far (the mock flushes every row)."""
        import csv

        if not self.truth_log.exists():
            return []
        with self.truth_log.open(newline="") as f:
            return list(csv.DictReader(f))

    def mode(self) -> str | None:
        rows = self.truth_rows()
        return rows[-1]["mode"] if rows else None


During = Callable[[FlightHandles], Coroutine[Any, Any, None]]


def mock_camera_args(cam: CameraConfig) -> tuple[str, ...]:
    """``sitl-mock`` options that make it render the camera the companion is set for."""
    return (
        "--camera-size",
        f"{cam.width_px}x{cam.height_px}",
        "--camera-hfov-deg",
        f"{cam.hfov_deg}",
        "--camera-pitch-deg",
        f"{cam.mount_pitch_deg}",
    )


async def run_demo(
    mission_path: Path,
    flavour: str,
    out_dir: Path,
    world: Path = DEFAULT_WORLD,
    world_home_ne_m: tuple[float, float] = DEFAULT_WORLD_HOME_NE_M,
    prior: bool = False,
    config: AppConfig | None = None,
    mock_args: tuple[str, ...] = (),
    mission: Mission | None = None,
    during: During | None = None,
    maps_dir: Path | None = None,
) -> DemoResult:
    """Fly ``mission_path`` over ``world`` with the whole pipeline; write the logs
    and the report into ``out_dir``.

    MAVLink and the camera pass through relays (:mod:`simtools.relays`), so that
    ``during`` (a coroutine run beside the flight) can cut the link or kill the
    camera; the relays also note the setpoints on their way to the vehicle (stamped
    when the kernel received them, :class:`simtools.relays.UdpRelay`). One
    mission, no broker (:func:`run_mqtt_demo` flies it through a service instead).
    ``maps_dir``: the companion's ``--maps-dir`` (None: no site maps).
    """
    mission = mission or load_mission(mission_path)
    await asyncio.to_thread(out_dir.mkdir, parents=True, exist_ok=True)
    truth_log = out_dir / "truth.csv"
    flight_log = out_dir / "flight.mcap"
    vehicle_port, companion_port = free_port(), free_port()
    camera_port = free_port(socket.SOCK_STREAM)
    # The mock's readiness is shortened (a real ArduCopter takes 30-40 s): the
    # demo is about the companion, not about waiting for an EKF.
    ready = ("--estimator-ready-s", "2")
    # The mock renders the camera the companion is configured for.
    cam = (config or demo_config()).camera
    camera_args = mock_camera_args(cam)
    with UdpRelay(vehicle_port, companion_port) as mavlink_relay:
        async with mock_process(
            flavour,
            vehicle_port,
            camera_port,
            truth_log,
            world,
            world_home_ne_m,
            (*ready, *camera_args, *mock_args),
        ):
            with TcpRelay(camera_port) as camera_relay:
                print(
                    f"mock {flavour} vehicle over {world.name} (camera :{camera_port}); "
                    f"companion flying {mission.name} ({mission.planner})",
                    flush=True,
                )
                options = RunOptions(
                    f"udpin://127.0.0.1:{companion_port}",
                    f"http://127.0.0.1:{camera_relay.port}/stream.mjpg",
                    mission,
                    config or demo_config(),
                    world if prior else None,
                    flight_log,
                    maps_dir=maps_dir,
                )
                never: asyncio.Future[None] = asyncio.get_running_loop().create_future()
                handles = FlightHandles(truth_log, mavlink_relay, camera_relay)
                async with asyncio.TaskGroup() as tg:
                    flight = tg.create_task(run(options, never), name="companion")
                    if during is not None:
                        injector = tg.create_task(during(handles), name="during")
                        flight.add_done_callback(lambda _: injector.cancel())
                result = flight.result()
                # The vehicle lives on after the companion exits: let the truth log
                # (a row every 0.1 s) record what the last command made of it.
                await asyncio.sleep(1.5)
    site = load_world(world)
    flight_m, unreliable_m = truth_distances(truth_log, site, world_home_ne_m)
    from companion.report import write_report
    from companion.runtime.flightlog import read_log

    records = list(read_log(flight_log))
    write_report(records, out_dir, site, world_home_ne_m, title=f"companion demo: {mission.name}")
    return DemoResult(
        result,
        result.reached,
        flight_m,
        unreliable_m,
        truth_log,
        flight_log,
        tuple(mavlink_relay.setpoints),
    )


@dataclass(frozen=True)
class ServiceResult:
    """What ``companion run`` did as a service: the last mission's result, the logs,
    and every setpoint on its way to the vehicle (local monotonic seconds, the kernel's
    receive stamp at the relay)."""

    run: RunResult
    truth_log: Path
    flight_log: Path
    setpoints_at_vehicle: tuple[RelayedSetpoint, ...]


async def run_service(
    flavour: str,
    out_dir: Path,
    mqtt: MqttConfig,
    operator: During,
    config: AppConfig | None = None,
    world: Path = DEFAULT_WORLD,
    world_home_ne_m: tuple[float, float] = DEFAULT_WORLD_HOME_NE_M,
    mock_args: tuple[str, ...] = (),
    prior: bool = False,
) -> ServiceResult:
    """``companion run`` without a mission file against the mock: missions come over
    MQTT (``mqtt``: the broker and vehicle id). ``operator`` runs beside it (upload,
    start, watch, break the broker); when it returns the service is shut down as
    SIGTERM would (the mission, if one flies, leaves through its failsafe path).
    """
    await asyncio.to_thread(out_dir.mkdir, parents=True, exist_ok=True)
    truth_log = out_dir / "truth.csv"
    flight_log = out_dir / "flight.mcap"
    vehicle_port, companion_port = free_port(), free_port()
    camera_port = free_port(socket.SOCK_STREAM)
    base = config or demo_config()
    cam = base.camera
    mock_extra = ("--estimator-ready-s", "2", *mock_camera_args(cam), *mock_args)
    loop = asyncio.get_running_loop()
    with UdpRelay(vehicle_port, companion_port) as mavlink_relay:
        async with mock_process(
            flavour, vehicle_port, camera_port, truth_log, world, world_home_ne_m, mock_extra
        ):
            with TcpRelay(camera_port) as camera_relay:
                options = RunOptions(
                    f"udpin://127.0.0.1:{companion_port}",
                    f"http://127.0.0.1:{camera_relay.port}/stream.mjpg",
                    None,
                    replace(base, mqtt=mqtt),
                    world if prior else None,
                    flight_log,
                )
                shutdown: asyncio.Future[None] = loop.create_future()
                handles = FlightHandles(truth_log, mavlink_relay, camera_relay)

                async def operate() -> None:
                    try:
                        await operator(handles)
                    finally:
                        if not shutdown.done():
                            shutdown.set_result(None)

                async with asyncio.TaskGroup() as tg:
                    service = tg.create_task(run(options, shutdown), name="companion")
                    tg.create_task(operate(), name="operator")
                result = service.result()
                await asyncio.sleep(1.0)  # the truth log records what the vehicle did next
    return ServiceResult(result, truth_log, flight_log, tuple(mavlink_relay.setpoints))


@dataclass(frozen=True)
class OperatorLog:
    """What the demo's operator saw over MQTT. Times local monotonic seconds."""

    ack: dict[str, Any]
    start_ack: dict[str, Any]
    telemetry_times_s: tuple[float, ...]
    transitions: tuple[str, ...]

    def line(self) -> str:
        t = self.telemetry_times_s
        span_s = t[-1] - t[0] if len(t) > 1 else 0.0
        rate_hz = (len(t) - 1) / span_s if span_s > 0 else 0.0
        gap_s = max((b - a for a, b in itertools.pairwise(t)), default=0.0)
        return (
            f"mqtt: upload accepted={str(self.ack.get('accepted')).lower()} "
            f"start accepted={str(self.start_ack.get('accepted')).lower()} "
            f"telemetry={len(t)} msgs {rate_hz:.1f} Hz max_gap_s={gap_s:.2f}"
        )


TERMINAL_STATES = ("done", "aborted")


async def operate_mission(
    broker_url: str, vehicle_id: str, payload: bytes, timeout_s: float = 600.0
) -> OperatorLog:
    """The operator's side of one mission, as ``mission upload --start`` and
    ``mission watch`` do it: upload (response topic + correlation data), start, then
    follow telemetry and events until the mission ends (``done`` or ``aborted``).

    Raises:
        CompanionError: the upload or the start was refused (the ack's errors).
        TimeoutError: the mission did not end within ``timeout_s``.
    """
    import json

    import aiomqtt

    from companion.errors import CompanionError
    from companion.mqtt.bridge import client_options
    from companion.mqtt.messages import Topics
    from companion.mqtt.operator import request
    from mission.model import parse_mission_payload

    topics = Topics(vehicle_id)
    mission = parse_mission_payload(payload)
    config = MqttConfig(broker_url=broker_url, vehicle_id=vehicle_id)
    telemetry: list[float] = []
    transitions: list[str] = []
    async with aiomqtt.Client(
        identifier=f"demo-operator-{vehicle_id}",
        **client_options(config),  # type: ignore[arg-type]
    ) as client:
        # Wait for the companion's retained status: it is up and subscribed.
        await client.subscribe(topics.status, qos=1)
        async with asyncio.timeout(120.0):
            async for message in client.messages:
                if json.loads(message.payload).get("state") in ("idle", "loaded"):
                    break
        ack = await request(client, topics.upload, payload, 10.0)
        if not ack.get("accepted"):
            raise CompanionError(f"upload refused: {ack.get('errors')}")
        await client.subscribe(topics.telemetry, qos=0)
        await client.subscribe(topics.events, qos=1)
        body = json.dumps({"command": "start", "mission_id": str(mission.mission_id)}).encode()
        start_ack = await request(client, topics.command, body, 10.0)
        if not start_ack.get("accepted"):
            raise CompanionError(f"start refused: {start_ack.get('reason')}")
        async with asyncio.timeout(timeout_s):
            async for message in client.messages:
                topic = str(message.topic)
                if topic == topics.telemetry:
                    telemetry.append(time.monotonic())
                elif topic == topics.events:
                    event = json.loads(message.payload)
                    if event.get("kind") == "transition":
                        to_state = str(event["data"]["to_state"])
                        transitions.append(to_state)
                        if to_state in TERMINAL_STATES:
                            break
    return OperatorLog(ack, start_ack, tuple(telemetry), tuple(transitions))


async def run_mqtt_demo(
    mission_path: Path,
    flavour: str,
    out_dir: Path,
    broker_url: str | None = None,
    prior: bool = False,
    vehicle_id: str = "demo",
) -> tuple[DemoResult, OperatorLog]:
    """``companion demo``: the companion as a service (no mission file), the mission
    uploaded and started over MQTT by an operator client, flown by the whole
    pipeline against the mock; scored from the mock's truth like :func:`run_demo`.
    ``broker_url`` None starts a local mosquitto (:func:`demo_broker`)."""
    payload = await asyncio.to_thread(mission_path.read_bytes)
    mission = load_mission(mission_path)
    logs: list[OperatorLog] = []
    async with demo_broker(broker_url) as (mqtt_url, _broker):
        print(
            f"mock {flavour} vehicle over {DEFAULT_WORLD.name}; companion serving "
            f"vehicle {vehicle_id!r} on {mqtt_url}; operator uploading {mission.name} "
            f"({mission.planner})",
            flush=True,
        )

        async def operator(_handles: FlightHandles) -> None:
            logs.append(await operate_mission(mqtt_url, vehicle_id, payload))

        service = await run_service(
            flavour,
            out_dir,
            MqttConfig(broker_url=mqtt_url, vehicle_id=vehicle_id),
            operator,
            prior=prior,
        )
    site = load_world(DEFAULT_WORLD)
    flight_m, unreliable_m = truth_distances(service.truth_log, site, DEFAULT_WORLD_HOME_NE_M)
    from companion.report import write_report
    from companion.runtime.flightlog import read_log

    records = list(read_log(service.flight_log))
    write_report(
        records, out_dir, site, DEFAULT_WORLD_HOME_NE_M, title=f"companion demo: {mission.name}"
    )
    result = DemoResult(
        service.run,
        service.run.reached,
        flight_m,
        unreliable_m,
        service.truth_log,
        service.flight_log,
        service.setpoints_at_vehicle,
        mqtt_url,
    )
    return result, logs[0]


__all__ = [
    "DEFAULT_MISSION",
    "DemoResult",
    "OperatorLog",
    "ServiceResult",
    "operate_mission",
    "run_demo",
    "run_mqtt_demo",
    "run_service",
    "truth_distances",
]
