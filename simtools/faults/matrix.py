"""Run the fault matrix and write ``docs/faults.md``: ``companion faults run``.

Every row runs one at a time (each flight holds real-time deadlines on a small
machine), mock rows through :func:`simtools.faults.rig.fly_scenario`, ArduCopter
rows through :func:`simtools.faults.arducopter_rows.fly_arducopter`. A row that
raised or could not run on this machine is written as such, never left out.
"""

from __future__ import annotations

import asyncio
import datetime
import os
import platform
import subprocess
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

from simtools.faults.arducopter_rows import ARDUCOPTER_ROWS, fly_arducopter
from simtools.faults.mock_rows import ROWS
from simtools.faults.observe import Observation, summary
from simtools.faults.rig import NotRunnable, fly_scenario
from simtools.faults.scenario import Scenario, Verdict

ALL_ROWS: tuple[Scenario, ...] = (*ROWS, *ARDUCOPTER_ROWS)

# What no row injects (kept here, beside the rows, so that the page says it).
UNCOVERED = (
    "A frozen camera is not detected: a picture that stops changing while its stamps "
    "advance looks like a still scene (row camera-freeze-transit measures it).",
    "The vehicle's own clock jumping (an autopilot reboot resetting time_boot_ms, a "
    "TIMESYNC step) is not injected; only the companion's wall clock is.",
    "Corrupted MAVLink bytes and malformed MQTT payloads are the fuzzing's (issue 19 "
    "point 4), not rows here.",
    "The serial link (a UART at 57600/921600 baud: its bandwidth, framing errors) is "
    "not simulated; every row runs MAVLink over UDP or TCP on loopback.",
    "A power loss of the companion board (the log cut mid-chunk) is covered by the "
    "flight-log tests (a file cut short is read up to its last whole chunk), not here.",
    "GPS loss or EKF failure on the autopilot, wind and motor failures: the mock has "
    "no model of them and the ArduCopter rows run with default, calm parameters.",
    "systemd itself (the watchdog's WatchdogSec=10 firing on a hung event loop, the "
    "start limit of 5 in 120 s) is not run; crash-restart rows imitate Restart= only.",
)


def select(names: Sequence[str], autopilot: str) -> list[Scenario]:
    """The rows to run: ``names`` (all when empty) on ``autopilot`` (mock, arducopter,
    both). Unknown names raise ValueError listing the known ones."""
    known = {s.name for s in ALL_ROWS}
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"unknown scenarios {unknown}; known: {', '.join(sorted(known))}")
    return [
        s
        for s in ALL_ROWS
        if (not names or s.name in names) and (autopilot == "both" or s.autopilot == autopilot)
    ]


async def observe(scenario: Scenario, workdir: Path) -> Observation:
    if scenario.autopilot == "arducopter":
        return await fly_arducopter(scenario, workdir)
    return await fly_scenario(scenario.setup, workdir, scenario.trigger, scenario.action)


async def run_one(scenario: Scenario, workdir: Path) -> Verdict:
    """Fly one row and judge it."""
    started = time.monotonic()
    load = os.getloadavg()[0]
    try:
        obs = await observe(scenario, workdir / scenario.name)
    except NotRunnable as exc:
        return Verdict(scenario, False, f"not run here: {exc}", time.monotonic() - started)
    except Exception as exc:  # the harness failed: say so in the row
        tail = traceback.format_exc(limit=3).strip().splitlines()[-1]
        return Verdict(
            scenario, False, f"harness error: {exc!r} ({tail})", time.monotonic() - started
        )
    own = scenario.measure(obs)
    measured = summary(obs) + (f"; {own}" if own else "")
    if obs.notes.get("timeout"):
        measured += f"; {obs.notes['timeout']}"
    # The machine's 1-minute load when the row began: flights hold real-time deadlines.
    measured += f"; load {load:.1f}"
    return Verdict(scenario, scenario.check(obs), measured, time.monotonic() - started)


async def run_matrix(
    scenarios: Iterable[Scenario],
    workdir: Path,
    after_each: Callable[[list[Verdict]], None] | None = None,
) -> list[Verdict]:
    """Every scenario in turn; ``after_each`` gets the verdicts so far after each."""
    verdicts: list[Verdict] = []
    for scenario in scenarios:
        verdict = await run_one(scenario, workdir)
        mark = "pass" if verdict.passed else "FAIL"
        print(f"{mark} {scenario.name} ({verdict.wall_s:.0f} s): {verdict.measured}", flush=True)
        verdicts.append(verdict)
        if after_each is not None:
            after_each(verdicts)
    return verdicts


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def render(verdicts: Sequence[Verdict], command: str, pending: Sequence[Scenario] = ()) -> str:
    """docs/faults.md: one table, then what nothing covers. ``pending``: rows not run
    yet (the page is rewritten after every row), listed as such."""
    passed = sum(v.passed for v in verdicts)
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False
    ).stdout.strip()
    lines = [
        "# The fault matrix",
        "",
        f"Measured by `{command}` on {datetime.date.today().isoformat()} (commit "
        f"{commit or 'unknown'}, {platform.machine()}, {platform.python_version()}): "
        f"{len(verdicts)} scenarios run, {passed} pass. Each row is one flight; the "
        "mock rows fly 40 m north at 10 m and 4 m/s and land at the goal "
        "(`simtools/faults/rig.py`), the ArduCopter rows fly the real SITL "
        "(`../shared/sitl/arducopter`, default parameters). Measured from the vehicle's "
        "side (the mock's truth log; the autopilot's own HEARTBEAT and LOCAL_POSITION_NED "
        "through the tap), the setpoints as they reached the vehicle, and the "
        "companion's exit code and log. Times after the fault are from the injection; "
        "'stopped' is the first moment the horizontal speed stayed under 0.3 m/s. "
        "'load' is the machine's 1-minute load average when the row began (the mock, "
        "the companion and the autopilot hold real-time deadlines; a load well above the "
        f"{os.cpu_count()} cores starves them).",
        "",
        "A mock row run under a load far above the cores can fail for the mock's sake: "
        "a starved mock process reads the setpoints queued in its socket late and calls "
        "an offboard loss that an autopilot on its own CPU would not; since the companion "
        "lets go of a vehicle the autopilot took out of offboard, such a row ends aborted "
        "in POSCTL. The companion's own log says which it was ('autopilot took over').",
        "",
        "Exit codes: 0 done, 4 aborted by a failsafe, 2 refused, 1 other errors; a "
        "negative code is the signal that ended the process (-9 SIGKILL, sent by the row). "
        "Where a row restarts the companion, the codes of both runs are given.",
        "",
        "| # | scenario | autopilot | injected | expected | measured | result |",
        "|---|---|---|---|---|---|---|",
    ]
    for k, v in enumerate(verdicts, 1):
        s = v.scenario
        lines.append(
            f"| {k} | `{s.name}` | {s.autopilot} | {_cell(s.injected)} | {_cell(s.expected)} "
            f"| {_cell(v.measured)} | {'pass' if v.passed else '**FAIL**'} |"
        )
    for k, s in enumerate(pending, len(verdicts) + 1):
        lines.append(
            f"| {k} | `{s.name}` | {s.autopilot} | {_cell(s.injected)} | {_cell(s.expected)} "
            "| not run yet | - |"
        )
    lines += ["", "## What nothing covers", ""]
    lines += [f"- {u}" for u in UNCOVERED]
    return "\n".join(lines) + "\n"


def main(names: Sequence[str], autopilot: str, out: Path | None, workdir: Path) -> int:
    """``companion faults run``: 0 when every row passed, 1 otherwise. The page is
    rewritten after every row (rows still to run listed as such)."""
    scenarios = select(names, autopilot)
    command = "companion faults run --autopilot " + autopilot
    if names:
        command += " --only " + " ".join(names)
    if out is not None:
        command += f" --out {out}"

    def write(verdicts: list[Verdict]) -> None:
        if out is not None:
            page = render(verdicts, command, scenarios[len(verdicts) :])
            out.write_text(page, encoding="utf-8")

    verdicts = asyncio.run(run_matrix(scenarios, workdir, write))
    if out is not None:
        print(f"wrote {out}")
    return 0 if all(v.passed for v in verdicts) else 1


__all__ = ["ALL_ROWS", "UNCOVERED", "main", "render", "run_matrix", "run_one", "select"]
