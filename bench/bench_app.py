"""End-to-end figures of ``companion run``: the whole pipeline against the mock vehicle.

Starts the mock autopilot in its own process over the Baxall world with its
downward camera, as ``simtools.demo.run_demo`` does (``mock_process``,
``demo_config``, the mock's estimator ready after 2 s; without the demo's
fault-injection relays, which would add a hop to every message), and flies a short
mission (about 40 m at 15 m, ``end_action: hold``) with
``companion.entry.run``, twice in this process: the shipped configuration
(the learned keyframe gate) and the baseline ``gate: always`` (every frame
segmented). Then reads each flight log and prints, beside the targets:

* frame capture -> first setpoint computed with a map containing that
  keyframe, p50 / p95, ms. Two ways:

  - ``instrumented``: exact. This process wraps ``steps.perception_step``
    (which map each keyframe produced), ``steps.planner_step`` (which map each
    planning cycle read; cycle k publishes command version k) and
    ``Application.setpoint_for`` (which command version each setpoint was
    computed from, at what vehicle time). Nothing of the application changes.
    The p50 of each stage is printed below it: capture -> perception step
    begins (transport, waiting for the pose at capture time, worker busy), the
    step, map published -> first planning cycle reading it begins (the 10 Hz
    tick), cycle begins -> setpoint computed (the cycle, then the 20 Hz tick:
    both loops keep a fixed phase to each other, so this stage is nearly
    constant within a flight and changes from flight to flight).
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

import companion.runtime.steps as steps_module
from companion.entry import RunOptions, RunResult, run
from companion.runtime.app import Application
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
    """What the wrappers saw during one flight. ``_s``: vehicle seconds; ``_mono``:
    this computer's monotonic seconds (mapped to vehicle time with the app's clock).

    Attributes:
        keyframes: (capture_s, step start_mono, step end_mono) of each keyframe; its
            map is published right after the step ends.
        map_capture_s: id of each keyframe's planning map -> that keyframe's capture
            time (an id is reused once its map is gone: only a live map is looked up).
        cycles: per planner cycle (index k-1 made command version k): the capture time
            of the newest keyframe in the map it read (None: the initial, empty map),
            the vehicle time of its pose, and when the cycle's computation began (mono).
        setpoints: (mono, vehicle time, command version or None, source) per setpoint
            computed.
        steps_mono: (start, end) of each perception worker call.
        gate_seg_ms: gate_ms + segment_ms of each perception call, ms.
        app: the flight's Application (seen by the setpoint wrapper).
    """

    keyframes: list[tuple[float, float, float]] = field(default_factory=list)
    map_capture_s: dict[int, float] = field(default_factory=dict)
    cycles: list[tuple[float | None, float, float]] = field(default_factory=list)
    setpoints: list[tuple[float, float, int | None, str]] = field(default_factory=list)
    steps_mono: list[tuple[float, float]] = field(default_factory=list)
    gate_seg_ms: list[float] = field(default_factory=list)
    app: Application | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)


@contextmanager
def instrumented(probe: Probe) -> Iterator[None]:
    """Wrap the three callables the pipeline goes through (looked up at each call in
    companion/runtime/steps.py, so the wrappers see every call); restore them on exit."""
    perception_step: Callable[..., Any] = steps_module.perception_step
    planner_step: Callable[..., Any] = steps_module.planner_step  # type: ignore[attr-defined]
    setpoint_for: Callable[..., Any] = Application.setpoint_for

    def timed_perception(*args: Any) -> Any:
        # perception_step(state, frame_bgr, pose, time_s, gate, segmenter, config)
        t0 = time.monotonic()
        out = perception_step(*args)
        t1 = time.monotonic()
        _, result, fresh = out
        capture_s = float(args[3])
        with probe.lock:
            probe.steps_mono.append((t0, t1))
            probe.gate_seg_ms.append(result.gate_ms + (result.segment_ms or 0.0))
            if fresh is not None:
                probe.map_capture_s[id(fresh)] = capture_s
                probe.keyframes.append((capture_s, t0, t1))
        return out

    def traced_planner(*args: Any, **kwargs: Any) -> Any:
        inputs = args[1]  # step(state, inputs, cfg, ...)
        with probe.lock:
            probe.cycles.append(
                (probe.map_capture_s.get(id(inputs.pmap)), float(inputs.now_s), time.monotonic())
            )
        return planner_step(*args, **kwargs)

    def traced_setpoint(self: Application, now_s: float) -> Any:
        out = setpoint_for(self, now_s)
        probe.app = self
        cmd = self.commands.peek()
        vehicle_s = self.clock.to_vehicle(now_s)
        if vehicle_s is not None:
            version = None if cmd is None else cmd.version
            probe.setpoints.append((now_s, vehicle_s, version, out[1]))
        return out

    steps_module.perception_step = timed_perception  # type: ignore[assignment]
    steps_module.planner_step = traced_planner  # type: ignore[attr-defined]
    Application.setpoint_for = traced_setpoint  # type: ignore[method-assign]
    try:
        yield
    finally:
        steps_module.perception_step = perception_step
        steps_module.planner_step = planner_step  # type: ignore[attr-defined]
        Application.setpoint_for = setpoint_for  # type: ignore[method-assign]


@dataclass(frozen=True)
class Latency:
    """One keyframe's way to the vehicle, ms: capture -> perception step begins (frame
    transport, waiting for the pose at capture time, the worker busy), the step
    (gate, segmentation, fusion, planning map), map published -> the first planning
    cycle that reads it begins, that cycle begins -> the first setpoint made from its
    command (or a later one) is computed. ``total_ms`` is capture -> that setpoint."""

    total_ms: float
    to_step_ms: float
    step_ms: float
    to_cycle_ms: float
    to_setpoint_ms: float


def instrumented_latencies(probe: Probe) -> tuple[list[Latency], int]:
    """Capture -> first planner setpoint made from a map holding that keyframe, for the
    keyframes captured while the planner ran; and how many never got that far."""
    cycles, app = probe.cycles, probe.app
    if not cycles or app is None:
        return [], 0
    clock = app.clock
    first_s, last_s = cycles[0][1], cycles[-1][1]
    out: list[Latency] = []
    missed = 0
    for capture_s, step0, step1 in probe.keyframes:
        if not first_s <= capture_s <= last_s:
            continue
        # maps are cumulative: any map whose newest keyframe is this one or later holds it
        k = next((k for k, c in enumerate(cycles) if c[0] is not None and c[0] >= capture_s), None)
        hit = (
            None
            if k is None
            else next(
                (
                    (mono, vehicle_s)
                    for mono, vehicle_s, v, source in probe.setpoints
                    if source == "planner" and v is not None and v >= k + 1
                ),
                None,
            )
        )
        step0_s = clock.to_vehicle(step0)
        if hit is None or k is None or step0_s is None:
            missed += 1
            continue
        cycle0 = cycles[k][2]
        out.append(
            Latency(
                (hit[1] - capture_s) * 1000.0,
                (step0_s - capture_s) * 1000.0,
                (step1 - step0) * 1000.0,
                (cycle0 - step1) * 1000.0,
                (hit[0] - cycle0) * 1000.0,
            )
        )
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
    latency: list[Latency]
    latency_missed: int
    frames_without_pose: int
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
    latency, missed = instrumented_latencies(probe)
    busy_step = busy_gate_seg = busy_log = None
    if probe.steps_mono:
        span_s = probe.steps_mono[-1][1] - probe.steps_mono[0][0]
        busy_step = sum(b - a for a, b in probe.steps_mono) / span_s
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
        0 if probe.app is None else probe.app.frames_without_pose,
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

    def lat(f: Figures, q: float, part: str = "total_ms") -> float | None:
        return percentile([getattr(x, part) for x in f.latency], q)

    rows: list[tuple[str, str, Callable[[Figures], float | None], float | None, int]] = [
        ("capture->setpoint p50, ms (instrumented)", "", lambda f: lat(f, 50), None, 1),
        ("capture->setpoint p95, ms (instrumented)", f"<= {TARGET_LATENCY_P95_MS:.0f}",
         lambda f: lat(f, 95), TARGET_LATENCY_P95_MS, 1),
        ("  p50 capture -> step begins, ms", "", lambda f: lat(f, 50, "to_step_ms"), None, 1),
        ("  p50 perception step, ms", "", lambda f: lat(f, 50, "step_ms"), None, 1),
        ("  p50 map published -> cycle begins, ms", "", lambda f: lat(f, 50, "to_cycle_ms"),
         None, 1),
        ("  p50 cycle begins -> setpoint, ms", "", lambda f: lat(f, 50, "to_setpoint_ms"),
         None, 1),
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
            f"frames_without_pose={f.frames_without_pose} "
            f"latency_n={len(f.latency)} (never reached a setpoint: {f.latency_missed}) "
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
