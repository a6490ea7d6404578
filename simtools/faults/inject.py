"""``python -m simtools.faults.inject <companion args>``: the unchanged ``companion``
command with one fault planted inside its own process, named by the environment.

``COMPANION_FAULT`` (JSON) chooses it:

- ``{"raise_in": "perception_step" | "planner_step", "north_m": N}``: that step of
  :mod:`companion.runtime.steps` raises ``RuntimeError`` from the first call whose
  pose is north of ``N`` m (perception: the frame's pose; planner: the vehicle's);
- ``{"clock_jump_s": S, "north_m": N}``: the wall clock (``time.time``,
  ``time.time_ns``) jumps by ``S`` seconds once the planner first sees the vehicle
  north of ``N`` m, as an NTP step on a board without a real-time clock does;
- ``{"file_size_limit_bytes": B}``: RLIMIT_FSIZE set to ``B`` before the run, so a
  write past it fails with EFBIG (CPython ignores SIGXFSZ), as a full disk does.

The module patches only attributes it names and then calls :func:`companion.cli.main`.
"""

from __future__ import annotations

import faulthandler
import json
import os
import resource
import signal
import sys
import threading
import time
from typing import Any

import companion.runtime.steps as steps
from companion.cli import main

ENV = "COMPANION_FAULT"
# steps.plan_step calls the planner through this module attribute (patched here, as
# the flight tests patch it).
PLANNER = "planner_step"


class InjectedFault(RuntimeError):
    """The exception planted on purpose."""


def _north_of(step: str, args: tuple[Any, ...]) -> float:
    if step == "perception_step":
        return float(args[2].north_m)
    return float(args[1].vehicle.north_m)


def _raise_in(step: str, north_m: float) -> None:
    real = getattr(steps, step)

    def faulty(*args: Any, **kw: Any) -> Any:
        if _north_of(step, args) > north_m:
            raise InjectedFault(f"{step}: injected fault north of {north_m} m")
        return real(*args, **kw)

    setattr(steps, step, faulty)


def _clock_jump(jump_s: float, north_m: float) -> None:
    real_step = getattr(steps, PLANNER)
    real_time, real_time_ns = time.time, time.time_ns
    jumped = threading.Event()

    def step(*args: Any, **kw: Any) -> Any:
        if not jumped.is_set() and _north_of("planner_step", args) > north_m:
            jumped.set()
            print(f"inject: wall clock jumps by {jump_s:+.0f} s", file=sys.stderr, flush=True)
        return real_step(*args, **kw)

    def fake_time() -> float:
        return real_time() + (jump_s if jumped.is_set() else 0.0)

    def fake_time_ns() -> int:
        return real_time_ns() + (int(jump_s * 1e9) if jumped.is_set() else 0)

    setattr(steps, PLANNER, step)
    time.time = fake_time
    time.time_ns = fake_time_ns


def plant(spec: dict[str, Any]) -> None:
    """Apply the fault ``spec`` describes (see the module's docstring)."""
    if not spec:
        return
    if "raise_in" in spec:
        _raise_in(str(spec["raise_in"]), float(spec.get("north_m", 0.0)))
    elif "clock_jump_s" in spec:
        _clock_jump(float(spec["clock_jump_s"]), float(spec.get("north_m", 0.0)))
    elif "file_size_limit_bytes" in spec:
        limit = int(spec["file_size_limit_bytes"])
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    else:
        raise SystemExit(f"inject: unknown fault {spec!r}")


if __name__ == "__main__":
    # The matrix sends SIGUSR1 to a companion still running past its row's limit:
    # every thread's stack goes to the log, to say where it hangs.
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    plant(json.loads(os.environ.get(ENV, "{}")))
    sys.exit(main(sys.argv[1:]))
