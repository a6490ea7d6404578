"""The soak (issue 19, soak): its measures against hand-worked figures, and a short
run of each soak, lockstep and service, that holds its threads, tasks and file
descriptors (the full runs: ``companion soak lockstep|service``, docs/soak.md)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from companion.mqtt.service import MISSION_OVER
from companion.runtime.health import parse_health_line
from simtools.soak import (
    EXECUTOR_CAP,
    Sample,
    Usage,
    lockstep_soak,
    summarise,
    summary_lines,
    table,
    write_section,
)
from simtools.soak_service import _HealthLog, service_soak

_USAGE_PROBE = """
import json, sys, tempfile, threading
from pathlib import Path
from simtools.soak import usage
before = usage()
tmp = Path(tempfile.mkdtemp())
files = [(tmp / f"f{k}").open("w") for k in range(3)]
stop = threading.Event()
threads = [threading.Thread(target=stop.wait) for _ in range(5)]
for t in threads:
    t.start()
block = bytearray(64 * 1024 * 1024)  # zero pages: touched below, so resident
block[::4096] = b"x" * len(block[::4096])
during = usage()
stop.set()
for t in threads:
    t.join()
print(json.dumps([before.fds, before.threads, before.rss_kib,
                  during.fds, during.threads, during.rss_kib]))
"""


def test_usage_sees_what_this_process_opens_starts_and_touches() -> None:
    # In a process of its own: in the test run's, other tests' threads come and go.
    out = subprocess.run(
        [sys.executable, "-c", _USAGE_PROBE], capture_output=True, text=True, check=True
    )
    fds0, threads0, rss0, fds1, threads1, rss1 = json.loads(out.stdout)
    assert fds1 == fds0 + 3
    assert threads1 == threads0 + 5
    assert rss1 - rss0 > 60 * 1024


def _s(wall_s: float, rss: int, threads: int, fds: int, tasks: int | None, cp: bool) -> Sample:
    return Sample(wall_s, wall_s, 0, Usage(rss, threads, fds), tasks, cp)


def test_the_summary_compares_the_checkpoints_after_the_warm_up() -> None:
    samples = [
        _s(0, 50_000, 5, 9, 10, True),  # in the warm-up: not compared
        _s(5, 90_000, 9, 20, 30, False),  # not a checkpoint: not compared
        _s(10, 100_000, 7, 12, 20, True),  # the baseline
        _s(20, 104_000, 7, 12, 21, True),
        _s(30, 104_900, 7, 12, 20, True),  # +4.9 %: met; tasks back to 20
    ]
    summary = summarise(samples, warm_up_s=10.0, clock="wall")
    assert summary.baseline is samples[2] and summary.end is samples[4]
    assert summary.checkpoints == 3
    assert summary.rss.change_pct == pytest.approx(4.9)
    assert summary.rss.peak == 104_900
    assert summary.tasks is not None and summary.tasks.peak == 21
    assert summary.rss_ok and summary.counts_ok and summary.passed
    lines = summary_lines(summary)
    assert any("+4.90 %" in line and ": met" in line for line in lines), lines

    grown = [*samples, _s(40, 105_000, 7, 13, 20, True)]  # +5.0 % and one more fd
    summary = summarise(grown, warm_up_s=10.0, clock="wall")
    assert not summary.rss_ok and summary.fds.change == 1 and not summary.counts_ok
    assert sum("NOT met" in line for line in summary_lines(summary)) == 3  # rss, fds, verdict
    assert len(table(grown)) == 2 + len(grown)

    with pytest.raises(ValueError, match="1 checkpoint"):
        summarise(samples, warm_up_s=30.0, clock="wall")

    # Threads judged less the default executor's pool, which may fill up to its cap.
    def pooled(wall_s: float, threads: int, pool: int) -> Sample:
        return Sample(wall_s, wall_s, 0, Usage(100, threads, 9), 5, True, "", pool)

    filling = summarise([pooled(0, 10, 1), pooled(1, 12, 3)], warm_up_s=0.0, clock="wall")
    assert filling.threads.change == 0 and filling.pool is not None and filling.pool.end == 3
    assert filling.counts_ok
    leaking = summarise([pooled(0, 10, 1), pooled(1, 12, 2)], warm_up_s=0.0, clock="wall")
    assert leaking.threads.change == 1 and not leaking.counts_ok
    over = summarise([pooled(0, 10, 1), pooled(1, 9 + EXECUTOR_CAP + 1, EXECUTOR_CAP + 1)], 0.0)
    assert over.threads.change == 0 and not over.counts_ok


def test_a_section_is_replaced_and_the_rest_of_the_file_kept(tmp_path: Path) -> None:
    path = tmp_path / "soak.md"
    write_section(path, "lockstep", ["one"])
    write_section(path, "service", ["two"])
    write_section(path, "lockstep", ["three", "four"])
    text = path.read_text()
    assert text.startswith("# Soak runs\n")
    assert "one" not in text and text.count("<!-- soak:lockstep -->") == 1
    assert text.index("three\nfour") < text.index("two")


@pytest.mark.slow
def test_lockstep_flights_back_to_back_hold_threads_and_descriptors() -> None:
    lines: list[str] = []
    samples = lockstep_soak(0.02, log=lines.append)  # Baxall, then Singapore to 72 s
    assert [s.missions for s in samples] == [0, 1, 2] and len(lines) == 3
    assert samples[-1].flight_s == pytest.approx(72.0, abs=0.2)
    summary = summarise(samples, warm_up_s=samples[1].flight_s)
    assert summary.threads.change == 0 and summary.fds.change == 0, lines
    assert summary.tasks is None  # no event loop


@pytest.mark.slow
@pytest.mark.integration
@pytest.mark.timeout(420)
async def test_the_service_flies_missions_in_a_row_holding_threads_tasks_and_fds(
    tmp_path: Path,
) -> None:
    lines: list[str] = []
    # Short hops low down (a landing from 15 m takes 33 s): the second one arms after
    # the first one's landing, which ArduCopter refused through MAVSDK (LAND -> BRAKE).
    result = await service_soak(
        5.0, tmp_path, hop_m=12.0, altitude_m=5.0, max_missions=3, log=lines.append
    )
    assert [(o.upload_rc, o.watch_rc) for o in result.outcomes] == [(0, 0)] * 3, lines
    assert result.companion_rc == 0, result.companion_log.read_text()[-3000:]
    checkpoints = [s for s in result.samples if s.checkpoint]
    assert [s.missions for s in checkpoints] == [0, 1, 2, 3]
    assert all(s.tasks is not None and s.tasks > 0 for s in checkpoints), lines
    # After the first two missions (the warm-up) nothing more is held: the threads less
    # the default executor's (which may fill up to its cap), the tasks, the descriptors.
    # The first missions start threads that stay (one Python thread and one or two
    # native ones, the second of which came during the second mission in one CI run and
    # one run here out of five: 12 -> 13); a leak grows with every mission.
    summary = summarise(result.samples, warm_up_s=checkpoints[2].wall_s, clock="wall")
    assert summary.tasks is not None and summary.tasks.change == 0, lines
    assert summary.threads.change == 0 and summary.fds.change == 0, lines
    assert summary.pool is not None and summary.pool.peak <= EXECUTOR_CAP, lines
    # The checkpoints took their threads from the health line (counted with the pool),
    # not from /proc a moment later: every line carries them on Linux.
    text = result.companion_log.read_text()
    healths = [h for h in map(parse_health_line, text.splitlines()) if h is not None]
    assert len(healths) >= 4 and all(h.native_threads is not None for h in healths)


def test_the_log_reader_finds_health_lines_and_missions_over_across_reads(
    tmp_path: Path,
) -> None:
    log = tmp_path / "companion.log"
    over = MISSION_OVER.format(mission_id="survey 2 (north)").encode()
    health = b"health: asyncio_tasks=15 python_threads=6 pool_threads=2 native_threads=13"
    whole = b"2026 INFO x: " + over + b"\n2026 INFO y: " + health + b"\n\xc3\xa9 tail"
    reader = _HealthLog(log)
    cut = whole.index(b"native_threads") + 3
    log.write_bytes(whole[:cut])
    reader.read()
    assert reader.over == ["survey 2 (north)"] and reader.lines == 0  # the line is cut
    log.write_bytes(whole[: whole.index(b"\xa9")])  # a character cut in two
    reader.read()
    assert (reader.lines, reader.tasks, reader.pool, reader.native) == (1, 15, 2, 13)
    log.write_bytes(whole + b"\n")
    reader.read()
    assert reader.lines == 1 and reader.over == ["survey 2 (north)"]
    assert reader.offset == len(whole) + 1
