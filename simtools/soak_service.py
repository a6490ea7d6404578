"""The service soak: ``companion run --broker`` in its own process against the mock
vehicle and a real mosquitto, missions uploaded one after another, the companion's
``/proc/<pid>`` (resident memory, threads, descriptors) and its health line
(asyncio tasks: :mod:`companion.runtime.health`) sampled over time.

Every process is the one an operator would run: ``sitl-mock run`` (the ArduPilot
flavour, the Baxall world; :func:`simtools.demo.mock_process`), ``python -m companion
-v run`` with ``--broker``, and for each mission ``mission watch --until-end`` then
``mission upload --start`` (``python -m companion.mqtt.operator_cli``). The missions
alternate between home and a goal ``hop_m`` north-east (the 85 m crossing of the
flight tests by default, around its no-fly zone), each landing at its end, so that
every mission arms, takes off, flies, lands and disarms. A checkpoint is taken
between missions (idle): once the service has logged the mission over
(:data:`~companion.mqtt.service.MISSION_OVER`) and :data:`SETTLE_S` more, at the next
health line, with the threads and the executor's share from that line.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import socket
import sys
import threading
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field, replace
from pathlib import Path

from companion.mqtt.service import MISSION_OVER
from companion.runtime.config import CameraConfig
from companion.runtime.health import HEALTH_LOG_PERIOD_S, parse_health_line
from simtools.arducopter_flight import companion_config
from simtools.broker import Mosquitto, child_environment
from simtools.demo import (
    DEFAULT_WORLD,
    DEFAULT_WORLD_HOME_NE_M,
    free_port,
    mock_camera_args,
    mock_process,
)
from simtools.processes import stop_process
from simtools.soak import Log, Sample, log_sample, usage

VEHICLE = "soak"
FENCE = [[-8.0, -8.0], [-8.0, 75.0], [75.0, 75.0], [75.0, -8.0]]
NO_FLY = [[26.0, 24.0], [26.0, 36.0], [34.0, 36.0], [34.0, 24.0]]
SOAK_BATTERY_MAH = 100_000.0
"""The mock's battery capacity, mAh (``BATT_CAPACITY``)."""
MISSION_TIMEOUT_S = 300.0
"""A mission that has not ended this long after its upload ends the soak."""


def hop_yaml(mission_id: str, goal_ne_m: tuple[float, float], altitude_m: float = 15.0) -> str:
    """A mission to ``goal_ne_m`` (metres from home) at ``altitude_m`` and 4 m/s that
    lands there."""
    return f"""
name: soak
id: {mission_id}
altitude_m: {altitude_m}
cruise_m_s: 4
planner: hierarchical
cost_profile: baxall
goal: [{goal_ne_m[0]}, {goal_ne_m[1]}]
goal_tolerance_m: 3
geofence: {{polygon: {FENCE}, max_altitude_m: 40}}
no_fly: [{NO_FLY}]
end_action: land
"""


@dataclass(frozen=True)
class Outcome:
    """One mission: its id, the exit codes of ``mission upload --start`` and of
    ``mission watch --until-end`` (0 done, 4 aborted, ...), its wall seconds from the
    upload to its end."""

    mission_id: str
    upload_rc: int
    watch_rc: int
    duration_s: float


@dataclass
class _Progress:
    """What the sampler reads of the operator's progress (one event loop: no lock)."""

    missions: int = 0
    flown_s: float = 0.0
    flying_since: float | None = None
    note: str = "idle"

    def flight_s(self, now: float) -> float:
        return self.flown_s + (0.0 if self.flying_since is None else now - self.flying_since)


_PREFIX, _SUFFIX = MISSION_OVER.split("{mission_id}")

SETTLE_S = 2.0
"""Seconds a checkpoint waits after the service logged a mission over: the flight's
worker threads were told to stop (``shutdown(wait=False)``) and finish the job they
hold first (one segmentation or one planning cycle, well under a second here)."""


@dataclass
class _HealthLog:
    """The companion's log file, read on from where it was left: its health lines and
    the missions it logged over."""

    path: Path
    offset: int = 0
    lines: int = 0
    tasks: int | None = None  # asyncio tasks in the newest health line
    pool: int | None = None  # the default executor's threads in it
    native: int | None = None  # all the process's threads, counted with the pool
    over: list[str] = field(default_factory=list)  # missions the service logged over
    _rest: bytes = field(default=b"", repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def read(self) -> None:
        """Read on from where the last call stopped (from any thread: one at a time)."""
        with self._lock:
            with self.path.open("rb") as f:
                f.seek(self.offset)
                data = f.read()
            self.offset += len(data)
            # Split as bytes: a character cut by the end of a read stays whole.
            *whole, self._rest = (self._rest + data).split(b"\n")
            for raw in whole:
                self._line(raw.decode(errors="replace"))

    def _line(self, line: str) -> None:
        start = line.find(_PREFIX)
        if start >= 0 and line.endswith(_SUFFIX):
            self.over.append(line[start + len(_PREFIX) : len(line) - len(_SUFFIX)])
        parsed = parse_health_line(line)
        if parsed is not None:
            self.lines += 1
            self.tasks, self.pool, self.native = (
                parsed.tasks,
                parsed.pool_threads,
                parsed.native_threads,
            )


@dataclass(frozen=True)
class ServiceSoak:
    """The samples, every mission's outcome, the companion's exit code (SIGTERM at the
    end: 0 expected) and its log."""

    samples: list[Sample]
    outcomes: list[Outcome]
    companion_rc: int
    companion_log: Path


async def _tool(*args: str, log_path: Path, timeout_s: float) -> int:
    """``python -m companion.mqtt.operator_cli ARGS``, its output appended to ``log_path``;
    its exit code (killed after ``timeout_s``: -9)."""
    with log_path.open("ab") as out:
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "companion.mqtt.operator_cli",
            *args,
            stdout=out,
            stderr=asyncio.subprocess.STDOUT,
            env=child_environment(),
        )
    try:
        async with asyncio.timeout(timeout_s):
            return await proc.wait()
    except TimeoutError:
        return await stop_process(proc, signal.SIGKILL)


@contextlib.asynccontextmanager
async def _companion(
    workdir: Path, connect: str, camera_url: str, broker_url: str
) -> AsyncIterator[asyncio.subprocess.Process]:
    """``python -m companion -v run --broker ...`` (a service); SIGTERM on exit."""
    config = companion_config(workdir / "companion.yaml", CameraConfig())
    with (workdir / "companion.log").open("wb") as out:
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "companion",
            "-v",
            "run",
            "--connect",
            connect,
            "--camera",
            camera_url,
            "--broker",
            broker_url,
            "--vehicle-id",
            VEHICLE,
            "--config",
            str(config),
            "--log",
            str(workdir / "flight.mcap"),
            stdout=out,
            stderr=asyncio.subprocess.STDOUT,
            env=child_environment(),
        )
    try:
        yield proc
    finally:
        await stop_process(proc, signal.SIGTERM, 30.0)


async def service_soak(
    minutes: float,
    workdir: Path,
    hop_m: float = 60.0,
    altitude_m: float = 15.0,
    sample_period_s: float = 5.0,
    max_missions: int | None = None,
    log: Log = print,
) -> ServiceSoak:
    """Upload missions one after another for ``minutes`` (no new one after that, or
    after ``max_missions``), each ``hop_m`` north and east of home or back at
    ``altitude_m``, sampling the companion every ``sample_period_s``; files in
    ``workdir``.

    Raises:
        RuntimeError: the service did not come up, or a mission did not end within
            :data:`MISSION_TIMEOUT_S`.
    """
    await asyncio.to_thread(workdir.mkdir, parents=True, exist_ok=True)
    broker_args = ("--vehicle", VEHICLE)
    tools_log = workdir / "operator.log"
    vehicle_port, camera_port = free_port(), free_port(socket.SOCK_STREAM)
    # A battery 20 times the default: with 5000 mAh the start is refused (battery too
    # low) after about 16 missions, 14 min of flight (a 20 min soak saw it).
    battery = ("--param", f"BATT_CAPACITY={SOAK_BATTERY_MAH:g}")
    mock_extra = ("--estimator-ready-s", "2", *battery, *mock_camera_args(CameraConfig()))
    samples: list[Sample] = []
    outcomes: list[Outcome] = []
    progress = _Progress()
    async with (
        Mosquitto(workdir / "broker") as broker,
        mock_process(
            "ardupilot",
            vehicle_port,
            camera_port,
            workdir / "truth.csv",
            DEFAULT_WORLD,
            DEFAULT_WORLD_HOME_NE_M,
            mock_extra,
        ),
        _companion(
            workdir,
            f"udpin://127.0.0.1:{vehicle_port}",
            f"http://127.0.0.1:{camera_port}/stream.mjpg",
            broker.url,
        ) as companion,
    ):
        connection = (*broker_args, "--broker", broker.url)
        health = _HealthLog(workdir / "companion.log")
        wall0 = time.monotonic()

        async def sample(checkpoint: bool) -> None:
            await asyncio.to_thread(health.read)
            now = time.monotonic()
            got = await asyncio.to_thread(usage, companion.pid)
            if checkpoint and health.native is not None:
                # The threads counted in the same instant as the pool: the pool grows on
                # demand, and one started between the line and /proc is no leak.
                got = replace(got, threads=health.native)
            s = Sample(
                now - wall0,
                progress.flight_s(now),
                progress.missions,
                got,
                health.tasks,
                checkpoint,
                progress.note,
                health.pool,
            )
            samples.append(s)
            log_sample(s, log)

        async def checkpoint(mission_id: str | None) -> None:
            """At the first health line after now (the service idle), a checkpoint; after
            the service logged ``mission_id`` over and :data:`SETTLE_S` more (None: no
            mission yet)."""
            if mission_id is not None:
                async with asyncio.timeout(60.0):
                    while mission_id not in health.over:
                        await asyncio.sleep(0.2)
                        await asyncio.to_thread(health.read)
                await asyncio.sleep(SETTLE_S)
            await asyncio.to_thread(health.read)
            before = health.lines
            async with asyncio.timeout(3.0 * HEALTH_LOG_PERIOD_S):
                while health.lines == before:
                    await asyncio.sleep(0.2)
                    await asyncio.to_thread(health.read)
            await sample(True)

        async def sampler() -> None:
            while True:
                await asyncio.sleep(sample_period_s)
                await sample(False)

        # Up: one telemetry message through the broker (the operator's own command).
        up = await _tool("watch", *connection, "--count", "1", log_path=tools_log, timeout_s=120.0)
        if up != 0:
            raise RuntimeError(f"soak: the service sent no telemetry (watch exit {up})")
        progress.note = "up, idle"
        await checkpoint(None)
        async with asyncio.TaskGroup() as tg:
            ticks = tg.create_task(sampler(), name="soak-sampler")
            deadline = wall0 + 60.0 * minutes
            k = 0
            while time.monotonic() < deadline and (max_missions is None or k < max_missions):
                mission_id = f"soak-{k}"
                goal = (hop_m, hop_m) if k % 2 == 0 else (0.0, 0.0)
                path = workdir / f"{mission_id}.yaml"
                await asyncio.to_thread(path.write_text, hop_yaml(mission_id, goal, altitude_m))
                watch = tg.create_task(
                    _tool(
                        "watch",
                        *connection,
                        "--until-end",
                        "--mission-id",
                        mission_id,
                        log_path=workdir / f"{mission_id}.watch.log",
                        timeout_s=MISSION_TIMEOUT_S,
                    ),
                    name=f"watch-{mission_id}",
                )
                await asyncio.sleep(1.0)  # subscribed before the mission starts
                started = time.monotonic()
                progress.flying_since, progress.note = started, f"{mission_id} flying"
                upload_rc = await _tool(
                    "upload", str(path), "--start", *connection, log_path=tools_log, timeout_s=30.0
                )
                watch_rc = await watch if upload_rc == 0 else -1
                if upload_rc != 0:
                    watch.cancel()
                ended = time.monotonic()
                progress.flown_s += ended - started
                progress.flying_since = None
                progress.missions += 1
                outcome = Outcome(mission_id, upload_rc, watch_rc, ended - started)
                outcomes.append(outcome)
                progress.note = f"{mission_id} ended: upload {upload_rc} watch {watch_rc}"
                log(f"soak: {progress.note} after {outcome.duration_s:.1f} s")
                if watch_rc not in (0, 4):
                    raise RuntimeError(f"soak: {progress.note} (see {workdir})")
                await checkpoint(mission_id)
                k += 1
            ticks.cancel()
    assert companion.returncode is not None
    return ServiceSoak(samples, outcomes, companion.returncode, workdir / "companion.log")


__all__ = ["VEHICLE", "Outcome", "ServiceSoak", "hop_yaml", "service_soak"]
