"""The fault matrix's CI subset: a few rows flown through the same code as
``companion faults run`` (the mock, the relays, the companion as a process), each
judged by its own expected outcome; and the page's shape.

The subset (rows with ``ci=True``): a pilot switching the vehicle out of offboard in
the transit (the companion must let go: the bug the matrix found), arming refused (a
command the autopilot denies), SIGTERM in the transit (the failsafe path and its exit
code). About 75 s of flights; the whole matrix, with the ArduCopter rows, is
``companion faults run --out docs/faults.md``.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from simtools.faults.matrix import ALL_ROWS, UNCOVERED, render, run_one, select
from simtools.faults.scenario import Scenario, Verdict

CI_ROWS = [s for s in ALL_ROWS if s.ci]


def test_the_matrix_has_the_rows_the_issue_asks_for() -> None:
    names = {s.name for s in ALL_ROWS}
    assert len(ALL_ROWS) >= 25 and len(names) == len(ALL_ROWS)
    for wanted in (
        "loss-5",
        "loss-20",
        "loss-50",
        "latency-100-jitter-50",
        "latency-500-jitter-200",
        "cut-2s-takeoff",
        "cut-10s-takeoff",
        "cut-2s-transit",
        "cut-10s-transit",
        "heartbeat-loss-transit",
        "pilot-takeover-transit",
        "arm-refused",
        "sigkill-transit",
        "sigterm-transit",
        "crash-restart-armed",
        "camera-freeze-transit",
        "camera-black-transit",
        "camera-garbage-transit",
        "camera-restart-transit",
        "exception-in-perception",
        "exception-in-planner",
        "broker-restart-transit",
        "broker-loss-transit",
        "log-disk-full-enospc",
        "clock-jump-forward",
        "low-battery-transit",
        "arducopter-sigkill-transit",
    ):
        assert wanted in names, wanted
    assert [s.name for s in select(["sigterm-transit"], "both")] == ["sigterm-transit"]
    assert all(s.autopilot == "arducopter" for s in select([], "arducopter"))
    with pytest.raises(ValueError, match="unknown scenarios"):
        select(["no-such-row"], "both")


def test_the_page_has_one_row_per_verdict_and_what_nothing_covers() -> None:
    verdicts = [
        Verdict(ALL_ROWS[0], True, "exit 0 | done", 1.0),
        Verdict(ALL_ROWS[1], False, "exit 4", 1.0),
    ]
    page = render(verdicts, "companion faults run")
    table = [line for line in page.splitlines() if line.startswith("| ") and "`" in line]
    assert len(table) == 2
    assert "exit 0 \\| done" in table[0] and table[0].endswith("| pass |")
    assert table[1].endswith("| **FAIL** |")
    assert "2 scenarios run, 1 pass" in page
    assert all(u in page for u in UNCOVERED)


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.timeout(180)
@pytest.mark.parametrize("scenario", CI_ROWS, ids=[s.name for s in CI_ROWS])
async def test_a_ci_row_meets_its_expected_outcome(scenario: Scenario, tmp_path: Path) -> None:
    verdict = await run_one(scenario, tmp_path)
    print(f"{scenario.name} ({verdict.wall_s:.0f} s): {verdict.measured}")
    assert verdict.passed, (
        f"{scenario.name}: expected {scenario.expected}; measured {verdict.measured}"
    )
