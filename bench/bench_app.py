"""End-to-end figures of ``companion run``: the whole pipeline against the mock vehicle.

Starts the mock autopilot in its own process over the Baxall world with its
downward camera, as ``simtools.demo.run_demo`` does (``mock_process``,
``demo_config``, the mock's estimator ready after 2 s), and flies a short
mission (about 40 m at 15 m, ``end_action: hold``) with
``companion.runtime.app.run``, twice in this process: the shipped configuration
(the learned keyframe gate) and the baseline ``gate: always`` (every frame
segmented). Then reads each flight log and prints, beside the targets:

* frame capture -> first setpoint computed with a map containing that
  keyframe, p50 / p95, ms. Two ways:

  - ``instrumented``: exact. This process wraps ``app._perception_step``
    (which map each keyframe produced), ``app.planner_step`` (which map each
    planning cycle read; cycle k publishes command version k) and
    ``Application.setpoint_for`` (which command version each setpoint was
    computed from, at what vehicle time). Nothing of the application changes.
  - ``log rule``: from the flight log alone, as far as it allows. The map
    holding keyframe k is published right after its ``/keyframes`` record
    (``time_s``); the first ``/planner`` record whose ``time_s`` is later is
    taken as the first cycle that read it; its command is the first one seen
    in ``/setpoints`` (issued at ``time_s - command_age_s``) issued at or after
    that cycle's ``time_s + cycle_ms``; the first ``planner`` setpoint made
    from it ends the interval. Not exact: ``/planner.time_s`` is the pose's
    time, up to one telemetry period before the cycle began, so the rule may
    skip the cycle that really first read the map (an over-estimate by up to
    one planner period), and no record names the map a command was made from.

* setpoint interval p99 (``/setpoints`` during transit), ms;
* perception worker busy share: time in the perception worker / wall time
  over the span perception ran. ``step``: the whole worker call (gate,
  segmentation, fusion, planning map), timed in this process; ``gate+seg``:
  ``segment_ms`` from ``/keyframes`` plus the gate's own ``gate_ms`` (which the
  log does not carry; taken from the step's result in this process);
* peak RSS of this process during the flight (VmHWM, reset before each flight
  through ``/proc/self/clear_refs``; the mock vehicle is a separate process
  and not counted) and ``resource.getrusage`` ``ru_maxrss`` (the process's
  high-water mark so far, which cannot be reset: the baseline's figure covers
  both flights).

Targets (this 2-core machine): capture -> setpoint p95 <= 150 ms, setpoint
interval p99 <= 60 ms, RSS <= 400 MB. The machine is shared: compare the two
columns of one run only.

    .venv/bin/python bench/bench_app.py [--flavour px4] [--out runs/bench_app]
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import logging
import math
import resource
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import companion.runtime.app as app_module
from companion.runtime.app import Application, RunOptions, RunResult, run
from companion.runtime.config import AppConfig
from companion.runtime.flightlog import LogRecord, read_log
from mission.model import Mission, parse_mission
from simtools.demo import (
    DEFAULT_WORLD,
    DEFAULT_WORLD_HOME_NE_M,
    demo_config,
    free_port,
    mock_process,
)

MISSION_YAML = """
name: bench-app
altitude_m: 15.0
cruise_m_s: 3.0
planner: semantic-dwa
cost_profile: baxall
goal: {north_m: 28.0, east_m: 28.0}
goal_tolerance_m: 3.0
end_action: hold
"""

TARGET_LATENCY_P95_MS = 150.0
TARGET_SETPOINT_P99_MS = 60.0
TARGET_RSS_MB = 400.0


# ------------------------------------------------------------------ statistics


def percentile(values: list[float], q: float) -> float | None:
    """The ``q``-th percentile (0-100, linear between ranks); None for no values."""
    if not values:
        return None
    s = sorted(values)
    pos = (len(s) - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(s) - 1)
    return s[lo] + (s[hi] - s[lo]) * (pos - lo)


# ------------------------------------------------------------------ in-process probe


@dataclass
class Probe:
    """What the wrappers saw during one flight. Vehicle times in seconds.

    Attributes:
        map_capture_s: id of each keyframe's planning map -> that keyframe's capture time.
        cycle_map_capture_s: per planner cycle (index k-1 for command version k), the
            capture time of the newest keyframe in the map it read (None: the initial map).
        cycle_pose_s: per planner cycle, the vehicle time of its pose.
        setpoints: (vehicle time, command version or None, source) per setpoint computed.
        steps_s: (start, end) perf_counter seconds of each perception worker call.
        gate_seg_ms: gate_ms + segment_ms of each perception call, ms.
    """

    map_capture_s: dict[int, float] = field(default_factory=dict)
    cycle_map_capture_s: list[float | None] = field(default_factory=list)
    cycle_pose_s: list[float] = field(default_factory=list)
    setpoints: list[tuple[float, int | None, str]] = field(default_factory=list)
    steps_s: list[tuple[float, float]] = field(default_factory=list)
    gate_seg_ms: list[float] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)


@contextmanager
def instrumented(probe: Probe) -> Iterator[None]:
    """Wrap the three module-level callables the pipeline goes through; restore them."""
    perception_step: Callable[..., Any] = app_module._perception_step
    planner_step: Callable[..., Any] = app_module.planner_step  # type: ignore[attr-defined]
    setpoint_for: Callable[..., Any] = Application.setpoint_for

    def timed_perception(*args: Any) -> Any:
        t0 = time.perf_counter()
        out = perception_step(*args)
        t1 = time.perf_counter()
        _, result, fresh = out
        with probe.lock:
            probe.steps_s.append((t0, t1))
            probe.gate_seg_ms.append(result.gate_ms + (result.segment_ms or 0.0))
            if fresh is not None:
                probe.map_capture_s[id(fresh)] = float(args[3])  # time_s: the capture time
        return out

    def traced_planner(*args: Any, **kwargs: Any) -> Any:
        inputs = args[1]  # step(state, inputs, cfg, ...)
        with probe.lock:
            probe.cycle_map_capture_s.append(probe.map_capture_s.get(id(inputs.pmap)))
            probe.cycle_pose_s.append(float(inputs.time_s))
        return planner_step(*args, **kwargs)

    def traced_setpoint(self: Application, now_s: float) -> Any:
        out = setpoint_for(self, now_s)
        cmd = self.commands.peek()
        vehicle_s = self.clock.to_vehicle(now_s)
        if vehicle_s is not None:
            probe.setpoints.append((vehicle_s, None if cmd is None else cmd.version, out[1]))
        return out

    app_module._perception_step = timed_perception  # type: ignore[assignment]
    app_module.planner_step = traced_planner  # type: ignore[attr-defined]
    Application.setpoint_for = traced_setpoint  # type: ignore[method-assign]
    try:
        yield
    finally:
        app_module._perception_step = perception_step
        app_module.planner_step = planner_step  # type: ignore[attr-defined]
        Application.setpoint_for = setpoint_for  # type: ignore[method-assign]


def instrumented_latencies_ms(probe: Probe) -> tuple[list[float], int]:
    """Capture -> first planner setpoint made from a map holding that keyframe, ms, for
    keyframes captured while the planner ran; and how many never got there."""
    cycles = probe.cycle_map_capture_s
    if not cycles:
        return [], 0
    first_cycle_s, last_cycle_s = probe.cycle_pose_s[0], probe.cycle_pose_s[-1]
    captures = sorted(c for c in probe.map_capture_s.values() if first_cycle_s <= c <= last_cycle_s)
    out: list[float] = []
    missed = 0
    for capture_s in captures:
        # maps are cumulative: any map whose newest keyframe is this one or later holds it
        version = next(
            (k + 1 for k, m in enumerate(cycles) if m is not None and m >= capture_s), None
        )
        hit = (
            None
            if version is None
            else next(
                (
                    t
                    for t, v, source in probe.setpoints
                    if source == "planner" and v is not None and v >= version
                ),
                None,
            )
        )
        if hit is None:
            missed += 1
        else:
            out.append((hit - capture_s) * 1000.0)
    return out, missed


# ------------------------------------------------------------------ the flight log


def transit_window_s(records: list[LogRecord]) -> tuple[float, float] | None:
    """Vehicle times at which transit began and ended (from ``/mission``)."""
    start = end = None
    for r in records:
        if r.channel != "/mission":
            continue
        if r.payload["to_state"] == "transit":
            start = r.time_s
        elif start is not None and r.payload["from_state"] == "transit" and end is None:
            end = r.time_s
    if start is None:
        return None
    return start, end if end is not None else max(r.time_s for r in records)


def log_rule_latencies_ms(records: list[LogRecord], window: tuple[float, float]) -> list[float]:
    """Capture -> setpoint by the log-only rule in the module docstring, ms."""
    t0, t1 = window
    planners = sorted(
        (r.time_s, float(r.payload["cycle_ms"])) for r in records if r.channel == "/planner"
    )
    setpoints = [
        (r.time_s, r.time_s - float(r.payload["command_age_s"]))
        for r in records
        if r.channel == "/setpoints"
        and r.payload["source"] == "planner"
        and r.payload["command_age_s"] is not None
    ]
    setpoints.sort()
    keyframes = [
        (float(r.payload["capture_time_s"]), r.time_s)
        for r in records
        if r.channel == "/keyframes" and r.payload["keyframe"]
    ]
    out: list[float] = []
    for capture_s, published_s in keyframes:
        if not t0 <= capture_s <= t1:
            continue
        cycle = next(((t, ms) for t, ms in planners if t > published_s), None)
        if cycle is None:
            continue
        # issued after that cycle's pose time plus its compute; 2 ms for the clock mapping
        issued_after_s = cycle[0] + cycle[1] / 1000.0 - 0.002
        hit = next((t for t, issued in setpoints if issued >= issued_after_s), None)
        if hit is not None:
            out.append((hit - capture_s) * 1000.0)
    return out


def setpoint_intervals_ms(records: list[LogRecord], window: tuple[float, float]) -> list[float]:
    """Intervals between consecutive ``/setpoints`` during transit, ms."""
    times = sorted(
        r.time_s
        for r in records
        if r.channel == "/setpoints" and window[0] <= r.time_s <= window[1]
    )
    return [(b - a) * 1000.0 for a, b in itertools.pairwise(times)]


def log_segment_ms(records: list[LogRecord]) -> tuple[float, float]:
    """(sum of ``/keyframes`` segment_ms, ms; span of ``/keyframes`` records, s)."""
    kf = [r for r in records if r.channel == "/keyframes"]
    total = sum(float(r.payload["segment_ms"] or 0.0) for r in kf)
    span = kf[-1].time_s - kf[0].time_s if len(kf) > 1 else math.nan
    return total, span


# ------------------------------------------------------------------ memory


def reset_peak_rss() -> bool:
    """Reset this process's VmHWM to its current RSS (Linux >= 4.0); False if refused."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        return False
    return True


def peak_rss_mb() -> float | None:
    """VmHWM of this process, MB (10^6 bytes); None where /proc is missing."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024 / 1e6
    except OSError:
        return None
    return None


def maxrss_mb() -> float:
    """``ru_maxrss`` of this process (kB on Linux), MB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e6


# ------------------------------------------------------------------ one flight


@dataclass(frozen=True)
class Figures:
    """One flight's figures. Times in ms unless named otherwise; None: not measured."""

    name: str
    result: RunResult
    wall_s: float
    latency_ms: list[float]
    latency_missed: int
    log_latency_ms: list[float]
    intervals_ms: list[float]
    busy_step: float | None
    busy_gate_seg: float | None
    busy_log_seg: float | None
    peak_rss_mb: float | None
    maxrss_mb: float


async def fly(
    name: str, config: AppConfig, mission: Mission, flavour: str, out_dir: Path
) -> Figures:
    """Fly ``mission`` once with ``config``; the logs go to ``out_dir / name``."""
    folder = out_dir / name
    await asyncio.to_thread(folder.mkdir, parents=True, exist_ok=True)
    truth_log, flight_log = folder / "truth.csv", folder / "flight.mcap"
    mavlink_port, camera_port = free_port(), free_port(socket.SOCK_STREAM)
    probe = Probe()
    have_hwm = reset_peak_rss()
    t0 = time.monotonic()
    async with mock_process(
        flavour,
        mavlink_port,
        camera_port,
        truth_log,
        DEFAULT_WORLD,
        DEFAULT_WORLD_HOME_NE_M,
        ("--estimator-ready-s", "2"),
    ):
        options = RunOptions(
            f"udpin://127.0.0.1:{mavlink_port}",
            f"http://127.0.0.1:{camera_port}/stream.mjpg",
            mission,
            config,
            None,
            flight_log,
        )
        never: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        with instrumented(probe):
            result = await run(options, never)
    wall_s = time.monotonic() - t0
    peak = peak_rss_mb() if have_hwm else None
    records = await asyncio.to_thread(lambda: list(read_log(flight_log)))
    window = transit_window_s(records)
    latency, missed = instrumented_latencies_ms(probe)
    busy_step = busy_gate_seg = busy_log = None
    if probe.steps_s:
        span_s = probe.steps_s[-1][1] - probe.steps_s[0][0]
        busy_step = sum(b - a for a, b in probe.steps_s) / span_s
        busy_gate_seg = sum(probe.gate_seg_ms) / 1000.0 / span_s
    seg_ms, seg_span_s = log_segment_ms(records)
    if seg_span_s > 0:
        busy_log = seg_ms / 1000.0 / seg_span_s
    return Figures(
        name,
        result,
        wall_s,
        latency,
        missed,
        [] if window is None else log_rule_latencies_ms(records, window),
        [] if window is None else setpoint_intervals_ms(records, window),
        busy_step,
        busy_gate_seg,
        busy_log,
        peak,
        maxrss_mb(),
    )


# ------------------------------------------------------------------ report


def _fmt(x: float | None, digits: int = 1) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _check(x: float | None, target: float) -> str:
    if x is None:
        return "    "
    return "ok  " if x <= target else "OVER"


def report(candidate: Figures, baseline: Figures) -> str:
    """A fixed-width table: figure, target, candidate (with its verdict), baseline."""
    rows: list[tuple[str, str, Callable[[Figures], float | None], float | None, int]] = [
        ("capture->setpoint p50, ms (instrumented)", "", lambda f: percentile(f.latency_ms, 50),
         None, 1),
        ("capture->setpoint p95, ms (instrumented)", f"<= {TARGET_LATENCY_P95_MS:.0f}",
         lambda f: percentile(f.latency_ms, 95), TARGET_LATENCY_P95_MS, 1),
        ("capture->setpoint p50, ms (log rule)", "", lambda f: percentile(f.log_latency_ms, 50),
         None, 1),
        ("capture->setpoint p95, ms (log rule)", f"<= {TARGET_LATENCY_P95_MS:.0f}",
         lambda f: percentile(f.log_latency_ms, 95), TARGET_LATENCY_P95_MS, 1),
        ("setpoint interval p99, ms", f"<= {TARGET_SETPOINT_P99_MS:.0f}",
         lambda f: percentile(f.intervals_ms, 99), TARGET_SETPOINT_P99_MS, 1),
        ("setpoint interval max, ms", "", lambda f: max(f.intervals_ms, default=None), None, 1),
        ("perception busy share (step)", "", lambda f: f.busy_step, None, 3),
        ("perception busy share (gate+seg)", "", lambda f: f.busy_gate_seg, None, 3),
        ("perception busy share (log segment_ms)", "", lambda f: f.busy_log_seg, None, 3),
        ("peak RSS this flight, MB (VmHWM)", f"<= {TARGET_RSS_MB:.0f}",
         lambda f: f.peak_rss_mb, TARGET_RSS_MB, 0),
        ("ru_maxrss so far, MB", f"<= {TARGET_RSS_MB:.0f}", lambda f: f.maxrss_mb,
         TARGET_RSS_MB, 0),
    ]  # fmt: skip
    width = max(len(r[0]) for r in rows)
    head = f"{'figure':<{width}}  {'target':>8}  {candidate.name:>14}       {baseline.name:>14}"
    lines = [head, "-" * len(head)]
    for label, target_text, get, target, digits in rows:
        c, b = get(candidate), get(baseline)
        verdict = _check(c, target) if target is not None else "    "
        lines.append(
            f"{label:<{width}}  {target_text:>8}  {_fmt(c, digits):>14} {verdict}  "
            f"{_fmt(b, digits):>14}"
        )
    lines.append("")
    for f in (candidate, baseline):
        r = f.result
        lines.append(
            f"{f.name}: {r.line()} frames_dropped={r.frames_dropped} wall_s={f.wall_s:.1f} "
            f"latency_n={len(f.latency_ms)} (never reached a setpoint: {f.latency_missed}) "
            f"log_rule_n={len(f.log_latency_ms)} setpoints_n={len(f.intervals_ms) + 1}"
        )
    return "\n".join(lines)


async def main_async(flavour: str, out_dir: Path) -> None:
    mission = parse_mission(MISSION_YAML)
    learned = demo_config()
    always = replace(learned, gate="always")
    print(
        f"bench_app: {mission.name}, {flavour} mock over {DEFAULT_WORLD.name}, "
        f"altitude {mission.altitude_m:.0f} m, logs in {out_dir}",
        flush=True,
    )
    candidate = await fly("gate=learned", learned, mission, flavour, out_dir)
    print(f"  gate=learned flown in {candidate.wall_s:.0f} s", flush=True)
    baseline = await fly("gate=always", always, mission, flavour, out_dir)
    print(f"  gate=always flown in {baseline.wall_s:.0f} s", flush=True)
    print()
    print(report(candidate, baseline))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--flavour", choices=("px4", "ardupilot"), default="px4")
    parser.add_argument("--out", type=Path, default=Path("runs/bench_app"))
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    asyncio.run(main_async(args.flavour, args.out))


if __name__ == "__main__":
    main()
