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
import logging
import signal
import socket
import sys
import time
from collections.abc import AsyncIterator, Callable, Coroutine
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from companion.core.sitemap import World, load_world
from companion.runtime.app import RunOptions, RunResult, run
from companion.runtime.config import WEIGHTS_DIR, AppConfig
from mission.model import Mission, load_mission
from simtools.relays import RelayedSetpoint, TcpRelay, UdpRelay

log = logging.getLogger(__name__)

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_MISSION = ROOT / "mission" / "examples" / "baxall-crossing.yaml"
DEFAULT_WORLD = ROOT / "sitl_mock" / "worlds" / "baxall"
DEFAULT_WORLD_HOME_NE_M = (10.0, 10.0)


@dataclass(frozen=True)
class DemoResult:
    """What the demo flew. Distances in metres."""

    run: RunResult
    reached: bool
    flight_m: float
    unreliable_m: float
    truth_log: Path
    flight_log: Path
    setpoints_at_vehicle: tuple[RelayedSetpoint, ...] = ()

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
            sys.executable, *cmd, stdout=asyncio.subprocess.DEVNULL, stderr=stderr
        )
        try:
            await _wait_for_port(camera_port, proc, mock_log, 20.0)
            yield proc
        finally:
            if proc.returncode is None:
                proc.send_signal(signal.SIGINT)
                try:
                    async with asyncio.timeout(10.0):
                        await proc.wait()
                except TimeoutError:
                    proc.kill()
                    await proc.wait()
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


def demo_config() -> AppConfig:
    """The shipped network trained on renders of the default worlds (the mock's camera)."""
    return replace(AppConfig(), segmentation_weights=WEIGHTS_DIR / "canh-sim.onnx")


@dataclass(frozen=True)
class FlightHandles:
    """What a fault-injecting coroutine can reach while the flight runs."""

    truth_log: Path
    mavlink: UdpRelay
    camera: TcpRelay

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
) -> DemoResult:
    """Fly ``mission_path`` over ``world`` with the whole pipeline; write the logs
    and the report into ``out_dir``.

    MAVLink and the camera pass through relays (:mod:`simtools.relays`), so that
    ``during`` (a coroutine run beside the flight) can cut the link or kill the
    camera; the relays also see the setpoints as they reach the vehicle.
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
    camera_args = (
        "--camera-size",
        f"{cam.width_px}x{cam.height_px}",
        "--camera-hfov-deg",
        f"{cam.hfov_deg}",
        "--camera-pitch-deg",
        f"{cam.mount_pitch_deg}",
    )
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


__all__ = ["DEFAULT_MISSION", "DemoResult", "run_demo", "truth_distances"]
