"""The fault matrix's rows flown against the real ArduCopter SITL (default parameters).

The rig of :mod:`simtools.arducopter_flight` (ArduCopter, the tap on SERIAL0, the
following camera on SERIAL1); the unchanged ``companion run`` as a process. The
vehicle's side is the autopilot's own LOCAL_POSITION_NED (positions, velocities) and
HEARTBEAT (mode, armed) as the tap saw them, which go on after the companion's
process has ended (the tap keeps SERIAL0 open and the stream rates stay set).
Each row boots the autopilot afresh (~43 s before it can arm), so they are few.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import signal
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from simtools.arducopter import BINARY
from simtools.arducopter_flight import Rig, rig, start_companion
from simtools.faults.actions import RESTART_SEC_S
from simtools.faults.observe import Observation, TruthRow, fmt_s
from simtools.faults.rig import GOAL_NE_M, MISSION_YAML, MockSetup, NotRunnable, in_transit
from simtools.faults.scenario import Scenario
from simtools.processes import stop_process

COPTER_MODES = {
    0: "STABILIZE",
    2: "ALT_HOLD",
    3: "AUTO",
    4: "GUIDED",
    5: "LOITER",
    6: "RTL",
    9: "LAND",
    16: "POSHOLD",
    17: "BRAKE",
}
LIMIT_S = 200.0


def track(r: Rig) -> list[TruthRow]:
    """LOCAL_POSITION_NED from the autopilot, each with the mode and arming of the
    HEARTBEAT before it. Times: local monotonic seconds."""
    rows: list[TruthRow] = []
    mode, armed = "?", False
    for m in list(r.tap.messages):
        if m.to_vehicle or m.msg.get_srcSystem() != 1 or m.msg.get_srcComponent() != 1:
            continue
        if m.kind == "HEARTBEAT":
            mode = COPTER_MODES.get(int(m.msg.custom_mode), str(m.msg.custom_mode))
            armed = bool(m.msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        elif m.kind == "LOCAL_POSITION_NED":
            x = m.msg
            rows.append(TruthRow(m.time_s, x.x, x.y, x.z, x.vx, x.vy, mode, armed))
    return rows


async def fly_arducopter(scenario: Scenario, workdir: Path) -> Observation:
    """One ArduCopter row: fly the mission, inject at the trigger, watch afterwards.
    The row's ``setup.inject`` names the action: ``{"signal": N}`` (the companion
    gets signal N) and ``{"restart": true}`` (systemd's RestartSec later it runs
    again with the same command line)."""
    if not BINARY.exists():
        raise NotRunnable(f"no ArduCopter SITL at {BINARY}")
    await asyncio.to_thread(workdir.mkdir, parents=True, exist_ok=True)
    mission = workdir / "mission.yaml"
    mission.write_text(MISSION_YAML, encoding="utf-8")
    trigger = scenario.trigger or in_transit()
    sig = int(scenario.setup.inject.get("signal", signal.SIGKILL))
    restart = bool(scenario.setup.inject.get("restart", False))
    procs: list[asyncio.subprocess.Process] = []
    fault_s: float | None = None
    notes: dict[str, str] = {}
    async with rig(workdir / "rig") as r:
        procs.append(await start_companion(r, "--mission", str(mission)))
        deadline = time.monotonic() + LIMIT_S
        while time.monotonic() < deadline and procs[-1].returncode is None:
            rows = track(r)
            if fault_s is None and rows and trigger(rows[-1]):
                fault_s = time.monotonic()
                notes["signals_sent"] = str(sig)
                procs[-1].send_signal(sig)
                if restart:
                    await procs[-1].wait()
                    _keep_log(r, 0)
                    await asyncio.sleep(RESTART_SEC_S)
                    procs.append(await start_companion(r, "--mission", str(mission)))
                    notes["restarted"] = "yes"
                continue
            await asyncio.sleep(0.2)
        if procs[-1].returncode is None and fault_s is None:
            notes["timeout"] = f"no fault injected within {LIMIT_S:.0f} s"
        # Watch what the autopilot does on its own (or the restarted companion).
        await asyncio.sleep(scenario.setup.after_s)
        codes: list[int | None] = [p.returncode for p in procs]
        for p in procs:
            with contextlib.suppress(ProcessLookupError):
                await stop_process(p, signal.SIGTERM, 30.0)
        rows = track(r)
        logs = [_log(r, k) for k in range(len(procs))]
        setpoints = [
            (m.time_s, math.hypot(m.msg.vx, m.msg.vy))
            for m in r.tap.sent("SET_POSITION_TARGET_LOCAL_NED")
        ]
    return Observation(
        rows=tuple(rows),
        exit_codes=tuple(codes),
        result_lines=tuple(_result(log) for log in logs),
        logs=tuple(logs),
        goal_ne_m=GOAL_NE_M,
        fault_s=fault_s,
        fault_mono_s=fault_s,
        setpoint_times_s=tuple(t for t, _ in setpoints),
        setpoint_speeds_m_s=tuple(v for _, v in setpoints),
        notes=notes,
    )


def _keep_log(r: Rig, k: int) -> None:
    """start_companion writes companion.log each time: keep run ``k``'s aside."""
    src = r.workdir / "companion.log"
    if src.exists():
        src.rename(r.workdir / f"companion-{k}.log")


def _log(r: Rig, k: int) -> str:
    kept = r.workdir / f"companion-{k}.log"
    path = kept if kept.exists() else r.workdir / "companion.log"
    return path.read_text(errors="replace") if path.exists() else ""


def _result(log: str) -> str:
    return next((line for line in reversed(log.splitlines()) if line.startswith("mission=")), "")


def _figures(obs: Observation) -> str:
    return (
        f"mode changed {fmt_s(obs.mode_change_s())} after the fault, stopped "
        f"{fmt_s(obs.stopped_s())} after, last setpoint at the autopilot "
        f"{_last_setpoint(obs)} after the fault"
    )


def _last_setpoint(obs: Observation) -> str:
    if obs.fault_mono_s is None:
        return "-"
    before = [t for t in obs.setpoint_times_s if t <= obs.fault_mono_s + 5.0]
    return fmt_s(before[-1] - obs.fault_mono_s) if before else "never"


def _restart_figures(obs: Observation) -> str:
    second = obs.logs[1].splitlines() if len(obs.logs) > 1 else []
    text = next(
        (line for line in reversed(second) if "mission:" in line or "companion:" in line), ""
    )
    return _figures(obs) + f"; restarted companion's last word: {text[-160:] or 'none'}"


def _kill_check(obs: Observation) -> bool:
    after = obs.after_fault()
    return (
        obs.exit_codes[:1] == (-9,)
        and (obs.stopped_s() or 99.0) < 6.0
        and bool(after)
        and after[-1].armed
        and after[-1].altitude_m > 5.0
    )


def _term_check(obs: Observation) -> bool:
    return (
        obs.exit_codes[:1] == (4,)
        and obs.outcome() == "aborted"
        and (obs.stopped_s() or 99.0) < 3.0
        and not obs.crashed()
    )


def _restart_check(obs: Observation) -> bool:
    return (
        len(obs.exit_codes) == 2
        and obs.exit_codes[1] is not None
        and obs.exit_codes[1] >= 0
        and not obs.reached_goal()
    )


ARDUCOPTER_ROWS: tuple[Scenario, ...] = (
    Scenario(
        "arducopter-sigkill-transit",
        "the companion killed with SIGKILL in the transit (GUIDED, 4 m/s north)",
        "ArduCopter's GUID_TIMEOUT (3 s) stops the vehicle, which then hovers in GUIDED; "
        "no failsafe acts (FS_GCS_ENABLE 0 by default): stopped within 6 s, still armed "
        "in the air 20 s later",
        _kill_check,
        autopilot="arducopter",
        setup=MockSetup(inject={"signal": int(signal.SIGKILL)}, after_s=20.0),
        measure=_figures,
    ),
    Scenario(
        "arducopter-sigterm-transit",
        "SIGTERM (systemd stop) in the transit",
        "the failsafe path: BRAKE then LOITER, stopped within 3 s, exit 4",
        _term_check,
        autopilot="arducopter",
        setup=MockSetup(inject={"signal": int(signal.SIGTERM)}, after_s=5.0),
        measure=_figures,
    ),
    Scenario(
        "arducopter-crash-restart-armed",
        "SIGKILL in the transit, the same command line again 3 s later (systemd "
        "Restart=on-failure, RestartSec=3), the vehicle armed in the air",
        "the restarted companion does not fly the mission again from preflight: it "
        "leaves the vehicle holding (or lands it) and exits without a crash",
        _restart_check,
        autopilot="arducopter",
        setup=MockSetup(inject={"signal": int(signal.SIGKILL), "restart": True}, after_s=25.0),
        measure=_restart_figures,
    ),
)
