"""One fault scenario flown against the mock: the mock in its own process, relays for
MAVLink and the camera, the unchanged ``companion run`` as a process (as systemd
starts it), the fault injected when the vehicle's own state says so.

The mock (``sitl-mock run``, Baxall world, PX4 unless the row says otherwise) sends
MAVLink through a :class:`~simtools.relays.UdpRelay` (cuts, held-back heartbeats,
the setpoints as they reach the vehicle) and its camera through a
:class:`~simtools.faults.camera.MjpegFaultProxy`. The companion runs as
``python -m simtools.faults.inject -v run ...`` (``companion`` itself with a planted
fault where the row names one). The trigger is read from the mock's truth log.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Awaitable, Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from companion.runtime.config import WEIGHTS_DIR, CameraConfig
from simtools.broker import Mosquitto, child_environment
from simtools.demo import DEFAULT_WORLD, DEFAULT_WORLD_HOME_NE_M, free_port, mock_camera_args
from simtools.demo import mock_process as _mock_process
from simtools.faults.camera import MjpegFaultProxy
from simtools.faults.inject import ENV
from simtools.faults.observe import Observation, TruthRow, read_truth
from simtools.relays import UdpRelay

GOAL_NE_M = (40.0, 0.0)
# 40 m north at 10 m and 4 m/s: ~10 s of transit after ~8 s of take-off.
MISSION_YAML = f"""
name: fault-matrix
altitude_m: 10
cruise_m_s: 4
planner: hierarchical
cost_profile: baxall
goal: [{GOAL_NE_M[0]}, {GOAL_NE_M[1]}]
goal_tolerance_m: 2
geofence: {{polygon: [[-10, -15], [-10, 15], [55, 15], [55, -15]], max_altitude_m: 30}}
end_action: land
"""
VEHICLE_ID = "uav-faults"
OFFBOARD_MODES = ("OFFBOARD", "GUIDED")
TAKEOFF_MODES = ("AUTO.TAKEOFF", "GUIDED")


@dataclass(frozen=True)
class MockSetup:
    """How the run is set up: the mock's flavour and options, the companion's planted
    fault (``inject``, see :mod:`simtools.faults.inject`), service mode (a broker and
    the mission over MQTT), the file-size limit of its process, its log path."""

    flavour: str = "px4"
    mock_args: tuple[str, ...] = ()
    inject: dict[str, Any] = field(default_factory=dict)
    service: bool = False
    log_path: str | None = None
    tmpfs_bytes: int | None = None  # the flight log on a tmpfs this small (root only)
    limit_s: float = 95.0
    after_s: float = 3.0  # the vehicle watched this long after the companion ended


Trigger = Callable[[TruthRow], bool]


def in_transit(north_m: float = 12.0) -> Trigger:
    """Flying the transit, north of ``north_m``."""
    return lambda r: r.armed and r.mode in OFFBOARD_MODES and r.north_m > north_m


def in_takeoff(altitude_m: float = 3.0) -> Trigger:
    """Climbing in the take-off, above ``altitude_m`` and under the mission's 10 m."""
    return lambda r: r.armed and r.mode in TAKEOFF_MODES and altitude_m < r.altitude_m < 8.0


class NotRunnable(RuntimeError):
    """The scenario cannot run on this machine (``reason`` says why)."""


@contextlib.contextmanager
def _tmpfs(folder: Path, size_bytes: int) -> Iterator[Path]:
    """A tmpfs of ``size_bytes`` mounted on ``folder`` (needs CAP_SYS_ADMIN)."""
    folder.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size_bytes}", "tmpfs", str(folder)],
        capture_output=True,
        text=True,
        check=False,
    )
    if done.returncode != 0:
        raise NotRunnable(f"mount -t tmpfs refused: {done.stderr.strip()}")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], check=False)


class MockRig:
    """The running pieces of one scenario (see the module)."""

    def __init__(self, setup: MockSetup, workdir: Path) -> None:
        self.setup = setup
        self.workdir = workdir
        self.truth_log = workdir / "truth.csv"
        self.mission_path = workdir / "mission.yaml"
        self.companion_port = free_port()
        self.relay = UdpRelay(free_port(), self.companion_port)
        self.camera_port = free_port(socket.SOCK_STREAM)
        self.camera: MjpegFaultProxy | None = None
        self.broker: Mosquitto | None = None
        self.companions: list[asyncio.subprocess.Process] = []
        self.signals_sent: list[int] = []
        self.notes: dict[str, str] = {}
        self.background: list[asyncio.Task[None]] = []
        self.log_path = setup.log_path

    def rows(self) -> list[TruthRow]:
        return read_truth(self.truth_log)

    def last_row(self) -> TruthRow | None:
        rows = self.rows()
        return rows[-1] if rows else None

    def config_path(self) -> Path:
        path = self.workdir / "companion.yaml"
        cam = CameraConfig()
        data = {
            "segmentation_weights": str(WEIGHTS_DIR / "canh-sim.onnx"),
            "segmentation_threads": 1,
            "camera": {
                "width_px": cam.width_px,
                "height_px": cam.height_px,
                "hfov_deg": cam.hfov_deg,
                "mount_pitch_deg": cam.mount_pitch_deg,
            },
        }
        path.write_text(yaml.safe_dump(data), encoding="utf-8")
        return path

    async def start_companion(self) -> asyncio.subprocess.Process:
        """``companion -v run`` (through the injector) as systemd's ExecStart would."""
        assert self.camera is not None
        k = len(self.companions)
        log = self.log_path or str(self.workdir / f"flight-{k}.mcap")
        args = [
            "-m",
            "simtools.faults.inject",
            "-v",
            "run",
            "--connect",
            f"udpin://127.0.0.1:{self.companion_port}",
            "--camera",
            f"http://127.0.0.1:{self.camera.port}/stream.mjpg",
            "--config",
            str(self.config_path()),
            "--log",
            log,
        ]
        if self.broker is not None:
            args += ["--broker", self.broker.url, "--vehicle-id", VEHICLE_ID]
        else:
            args += ["--mission", str(self.mission_path)]
        env = child_environment()
        env[ENV] = json.dumps(self.setup.inject if k == 0 else {})
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(_ROOT), env.get("PYTHONPATH")) if p)
        out = (self.workdir / f"companion-{k}.log").open("wb")
        try:
            proc = await asyncio.create_subprocess_exec(
                sys.executable, *args, stdout=out, stderr=asyncio.subprocess.STDOUT, env=env
            )
        finally:
            out.close()
        self.companions.append(proc)
        return proc

    def signal_companion(self, sig: int) -> None:
        proc = self.companions[-1]
        if proc.returncode is None:
            self.signals_sent.append(sig)
            proc.send_signal(sig)

    def spawn(self, coro: Awaitable[None], name: str) -> None:
        """An action that goes on beside the flight (a broker that comes back later)."""

        async def wrapped() -> None:
            await coro

        self.background.append(asyncio.create_task(wrapped(), name=name))

    def companion_log(self, k: int) -> str:
        path = self.workdir / f"companion-{k}.log"
        return path.read_text(errors="replace") if path.exists() else ""


_ROOT = Path(__file__).resolve().parents[2]
Action = Callable[[MockRig], Awaitable[None]]


async def _start_over_mqtt(rig: MockRig) -> None:
    """Upload and start the mission as the operator does (``mission upload --start``)."""
    from simtools.demo import operate_mission

    assert rig.broker is not None
    payload = rig.mission_path.read_bytes()
    task = asyncio.create_task(
        operate_mission(rig.broker.url, VEHICLE_ID, payload, 200.0), name="operator"
    )

    async def keep() -> None:
        with contextlib.suppress(Exception):  # the broker's outage ends the watch
            log = await task
            rig.notes["operator_transitions"] = ",".join(log.transitions)

    rig.spawn(keep(), "operator-watch")


def _finished(rig: MockRig, rows: list[TruthRow]) -> bool:
    """The service flew and landed: disarmed after it had been armed."""
    armed = [r.armed for r in rows]
    return True in armed and not armed[-1]


async def fly_scenario(
    setup: MockSetup, workdir: Path, trigger: Trigger | None, action: Action | None
) -> Observation:
    """Fly one scenario; the vehicle's and the companion's sides as an Observation."""
    await asyncio.to_thread(workdir.mkdir, parents=True, exist_ok=True)
    rig = MockRig(setup, workdir)
    rig.mission_path.write_text(MISSION_YAML, encoding="utf-8")
    with contextlib.ExitStack() as mounts:
        if setup.tmpfs_bytes is not None:
            folder = mounts.enter_context(_tmpfs(workdir / "tmpfs", setup.tmpfs_bytes))
            rig.log_path = str(folder / "flight.mcap")
        return await _fly(rig, trigger, action)


async def _fly(rig: MockRig, trigger: Trigger | None, action: Action | None) -> Observation:
    setup, workdir = rig.setup, rig.workdir
    extra = ("--estimator-ready-s", "2", *mock_camera_args(CameraConfig()), *setup.mock_args)
    fault_s = fault_mono_s = None
    with rig.relay:
        async with _mock_process(
            setup.flavour,
            rig.relay.vehicle_port,
            rig.camera_port,
            rig.truth_log,
            DEFAULT_WORLD,
            DEFAULT_WORLD_HOME_NE_M,
            extra,
        ):
            with MjpegFaultProxy(rig.camera_port) as camera:
                rig.camera = camera
                async with contextlib.AsyncExitStack() as stack:
                    if setup.service:
                        rig.broker = await stack.enter_async_context(Mosquitto(workdir / "broker"))
                    await rig.start_companion()
                    if setup.service:
                        await _start_over_mqtt(rig)
                    if trigger is None and action is not None:
                        fault_mono_s = time.monotonic()
                        await action(rig)
                    deadline = time.monotonic() + setup.limit_s
                    while time.monotonic() < deadline:
                        proc = rig.companions[-1]
                        rows = rig.rows()
                        if trigger is not None and fault_s is None and rows and trigger(rows[-1]):
                            fault_s, fault_mono_s = rows[-1].time_s, time.monotonic()
                            assert action is not None
                            await action(rig)
                            continue
                        if proc.returncode is not None and len(rig.companions) == len(
                            [p for p in rig.companions if p.returncode is not None]
                        ):
                            break
                        if setup.service and _finished(rig, rows):
                            await asyncio.sleep(2.0)
                            rig.signal_companion(signal.SIGTERM)
                            await asyncio.wait_for(proc.wait(), 40.0)
                            break
                        await asyncio.sleep(0.1)
                    else:
                        rig.notes["timeout"] = f"still running after {setup.limit_s:.0f} s"
                        for proc in rig.companions:
                            if proc.returncode is None:  # its stacks into its log
                                proc.send_signal(signal.SIGUSR1)
                    await asyncio.sleep(setup.after_s)
                    codes: list[int | None] = []
                    for proc in rig.companions:
                        codes.append(proc.returncode)
                        if proc.returncode is None:
                            proc.send_signal(signal.SIGTERM)
                            with contextlib.suppress(TimeoutError):
                                await asyncio.wait_for(proc.wait(), 40.0)
                            if proc.returncode is None:
                                proc.kill()
                                await proc.wait()
                    for task in rig.background:
                        task.cancel()
                    await asyncio.gather(*rig.background, return_exceptions=True)
    logs = tuple(rig.companion_log(k) for k in range(len(rig.companions)))
    rig.notes["signals_sent"] = ",".join(str(int(s)) for s in rig.signals_sent)
    return Observation(
        rows=tuple(rig.rows()),
        exit_codes=tuple(codes),
        result_lines=tuple(_result_line(log) for log in logs),
        logs=logs,
        goal_ne_m=GOAL_NE_M,
        fault_s=fault_s,
        fault_mono_s=fault_mono_s,
        setpoint_times_s=tuple(s.time_s for s in rig.relay.setpoints),
        setpoint_speeds_m_s=tuple(s.horizontal_m_s for s in rig.relay.setpoints),
        notes=rig.notes,
    )


def _result_line(log: str) -> str:
    return next((line for line in reversed(log.splitlines()) if line.startswith("mission=")), "")


__all__ = [
    "GOAL_NE_M",
    "MISSION_YAML",
    "Action",
    "MockRig",
    "MockSetup",
    "NotRunnable",
    "Trigger",
    "fly_scenario",
    "in_takeoff",
    "in_transit",
]
