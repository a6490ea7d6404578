"""The simulator-backed sub-commands of ``companion`` (an entry-point plugin).

This module is imported whenever the ``companion`` parser is built, including
on a companion board: it must not import ``sitl_mock`` at module level, only
inside the handlers.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import shlex
import sys
from importlib.util import find_spec
from pathlib import Path
from typing import Any

from companion.core.choices import COST_PROFILES, PLANNER_KINDS
from companion.perception.cli import WEIGHTS_DIR
from mission.model import MISSION_ALTITUDE_M
from simtools.evaluation.choices import GATES, PRIORS, SEGMENTATIONS
from simtools.soak_cli import add_soak_commands


def default_worlds() -> list[Path]:
    """The checked-in worlds (``sitl_mock/worlds/{baxall,singapore}``), found without
    importing the simulator."""
    spec = find_spec("sitl_mock")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("sitl_mock is not installed")
    root = Path(next(iter(spec.submodule_search_locations))) / "worlds"
    return [root / "baxall", root / "singapore"]


def _point(text: str) -> tuple[float, float]:
    try:
        north, east = (float(x) for x in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: expected NORTH,EAST in metres") from exc
    return north, east


def add_commands(sub: Any, groups: dict[str, Any]) -> None:
    """Register ``demo``, ``plan``, ``faults run``, ``train gate``, ``eval gate`` and ``soak``."""
    demo = sub.add_parser("demo", help="fly a mission against the bundled mock vehicle")
    demo.add_argument("--mission", type=Path, default=None, help="mission YAML")
    demo.add_argument("--flavour", choices=["px4", "ardupilot"], default="px4")
    demo.add_argument(
        "--out", type=Path, default=Path("runs/demo"), help="flight log, truth log, report"
    )
    demo.add_argument(
        "--prior", action="store_true", help="give the companion the site map as its prior"
    )
    demo.add_argument(
        "--broker",
        default=None,
        metavar="URL",
        help="MQTT broker (mqtt://HOST:PORT, mqtts://...); default: start a local mosquitto",
    )
    demo.set_defaults(handler=_demo)

    plan = sub.add_parser("plan", help="fly a planner over a site map (no camera, no sockets)")
    plan.add_argument("--world", type=Path, required=True)
    plan.add_argument("--start", type=_point, required=True, metavar="NORTH,EAST")
    plan.add_argument("--goal", type=_point, required=True, metavar="NORTH,EAST")
    plan.add_argument("--planner", choices=PLANNER_KINDS, default="hierarchical")
    plan.add_argument("--cost-profile", choices=COST_PROFILES, default="default")
    plan.add_argument("--out", type=Path, required=True)
    plan.add_argument("--max-time-s", type=float, default=400.0)
    plan.add_argument(
        "--altitude-m",
        type=float,
        default=MISSION_ALTITUDE_M,
        help="flight altitude above ground; taller structures (less a margin) are obstacles",
    )
    plan.add_argument(
        "--mission", type=Path, default=None, help="mission YAML: its geofence and no-fly zones"
    )
    plan.add_argument(
        "--home",
        type=_point,
        default=None,
        metavar="NORTH,EAST",
        help="world metres of the mission's home (default: the start)",
    )
    plan.add_argument(
        "--objective",
        choices=["progress", "paper"],
        default="progress",
        help="local planner objective: the critics (default) or the paper's literal G",
    )
    plan.add_argument(
        "--local-recovery",
        action="store_true",
        help="semantic-dwa recovers without a global path (commits straight to the goal)",
    )
    plan.set_defaults(handler=_plan)

    faults = sub.add_parser("faults", help="the fault matrix (docs/faults.md)")
    faults_sub = faults.add_subparsers(dest="faults_command", required=True)
    frun = faults_sub.add_parser("run", help="fly the fault scenarios and measure each")
    frun.add_argument("--only", nargs="+", default=[], metavar="NAME", help="these rows only")
    frun.add_argument("--autopilot", choices=["mock", "arducopter", "both"], default="both")
    frun.add_argument("--out", type=Path, default=None, help="write the table (docs/faults.md)")
    frun.add_argument(
        "--workdir", type=Path, default=Path("runs/faults"), help="each row's logs go here"
    )
    frun.set_defaults(handler=_faults_run)

    gate = groups["train"].add_parser("gate", help="train the keyframe gate on flights over worlds")
    gate.add_argument(
        "--world", type=Path, action="append", default=None, help="world folder; repeatable"
    )
    gate.add_argument("--out", type=Path, default=WEIGHTS_DIR / "gate.json")
    gate.add_argument("--flights-per-world", type=int, default=48)
    gate.add_argument("--frames-per-flight", type=int, default=40)
    gate.add_argument("--seed", type=int, default=0)
    gate.set_defaults(handler=_train_gate)

    egate = groups["eval"].add_parser(
        "gate", help="accuracy and TPR of the gate on held-out flights"
    )
    egate.add_argument("--weights", type=Path, default=WEIGHTS_DIR / "gate.json")
    egate.add_argument("--world", type=Path, action="append", default=None)
    egate.set_defaults(handler=_eval_gate)
    _add_eval_commands(groups["eval"])
    add_soak_commands(sub)


def _plan(args: argparse.Namespace) -> int:
    from mission.model import load_mission
    from simtools.offline import run_plan

    mission = load_mission(args.mission) if args.mission is not None else None
    report = run_plan(
        args.world,
        args.start,
        args.goal,
        args.planner,
        args.cost_profile,
        args.out,
        args.max_time_s,
        args.altitude_m,
        mission,
        args.home,
        args.objective,
        args.local_recovery,
    )
    flight, bound, dwa = report.flight, report.bound, report.dwa
    print(f"wrote {args.out / 'trajectory.csv'} and {args.out / 'plan.png'}")
    print(
        f"straight_m={report.straight_m:.1f} recoveries={flight.recoveries} "
        f"recovery_s={flight.recovery_s:.1f} longest_hover_s={flight.longest_hover_s:.1f}"
    )
    print(
        f"bound: flight_m={bound.flight_m:.1f} unreliable_m={bound.unreliable_m:.1f} "
        f"(minimum-cost path over the true labels, 8-connected, k={bound.k:g})"
    )
    at_k = report.bound_at_k
    if at_k is not None and at_k.k != bound.k:
        print(
            f"bound at the planner's k={at_k.k:g}: flight_m={at_k.flight_m:.1f} "
            f"unreliable_m={at_k.unreliable_m:.1f} avoided_at_k={report.avoided_at_k:.2f}"
        )
    print(
        f"dwa: flight_m={dwa.flight_m:.1f} unreliable_m={dwa.unreliable_m:.1f} "
        f"reached={str(dwa.reached).lower()} "
        + ("(this flight)" if args.planner == "dwa" else "(flown in this run, same start/goal)")
    )
    print(f"avoided={report.avoided:.2f} ((dwa - this) / (dwa - bound), unreliable metres)")
    print(
        f"flight_m={flight.flight_m:.1f} unreliable_m={flight.unreliable_m:.1f} "
        f"reached={str(flight.reached).lower()}"
    )
    return 0


def _demo(args: argparse.Namespace) -> int:
    from simtools.demo import DEFAULT_MISSION, run_mqtt_demo

    result, operator = asyncio.run(
        run_mqtt_demo(
            args.mission or DEFAULT_MISSION,
            args.flavour,
            args.out,
            broker_url=args.broker,
            prior=args.prior,
        )
    )
    print(f"wrote {result.flight_log}, {result.truth_log} and the report in {args.out}")
    print(operator.line())
    print(result.run.line())
    print(result.line(), flush=True)
    return 0 if result.reached else 1


def _train_gate(args: argparse.Namespace) -> int:
    from simtools.gate_train import GateDataConfig
    from simtools.gate_train import run as train_gate

    worlds = args.world or default_worlds()
    data = GateDataConfig(args.flights_per_world, args.frames_per_flight, seed=args.seed)
    command = "companion " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    train_gate(worlds, args.out, data, command=command)
    return 0


def _eval_gate(args: argparse.Namespace) -> int:
    from companion.perception.gate import GateWeights
    from simtools.evaluation.run import gate_data_config
    from simtools.gate_train import GateDataConfig, evaluate, gate_latency_ms

    weights = GateWeights.load(args.weights)
    worlds = args.world or default_worlds()
    raw = json.loads(args.weights.read_text()).get("meta", {}).get("data_config", {})
    # Every saved field, so that the held-out flights are the ones it was scored on
    # (weights saved without a data configuration: the defaults of `train gate`).
    data = gate_data_config(raw) if raw else GateDataConfig()
    result = evaluate(weights, worlds, data)
    print(
        f"{result.frames} held-out frames (yes share {result.yes_share:.2f}): "
        f"TNR={result.true_negative_rate:.3f} latency_ms={gate_latency_ms(weights):.4f}"
    )
    print(f"accuracy={result.accuracy:.3f} TPR={result.true_positive_rate:.3f}")
    return 0


def _add_eval_commands(group: Any) -> None:
    """``eval flights`` and ``eval all`` (:mod:`simtools.evaluation`)."""
    flights = group.add_parser(
        "flights", help="lockstep flights with perception in the loop; CSV, tables, figures"
    )
    flights.add_argument("--worlds", nargs="*", default=["baxall", "singapore"])
    flights.add_argument("--random", type=int, default=0, metavar="N", help="random worlds")
    flights.add_argument("--random-size-m", type=float, default=80.0)
    flights.add_argument(
        "--planners",
        nargs="+",
        default=list(PLANNER_KINDS),
        choices=PLANNER_KINDS,
    )
    flights.add_argument("--seeds", type=int, default=1, metavar="K", help="seeds 0..K-1")
    flights.add_argument("--segmentation", choices=SEGMENTATIONS, default="learned")
    flights.add_argument("--gate", choices=GATES, default="learned")
    flights.add_argument("--every-k", type=int, default=25, help="for --gate every-k")
    flights.add_argument(
        "--moved-share", type=float, default=0.5, help="for --gate overlap: footprint share"
    )
    flights.add_argument(
        "--prior",
        choices=PRIORS,
        default="site",
        help="site: the world's TRUE labels seeded into the map; none: keyframes only; "
        "saved: each flown twice, the second from the first one's saved map",
    )
    flights.add_argument("--max-time-s", type=float, default=300.0)
    flights.add_argument(
        "--no-online-reference",
        action="store_true",
        help="skip the online reference (oracle, gate always, prior none) beside the planners",
    )
    flights.add_argument("--out", type=Path, required=True)
    flights.set_defaults(handler=_eval_flights)

    every = group.add_parser("all", help="every evaluation table: docs/results.md")
    every.add_argument("--out", type=Path, default=Path("docs/results.md"))
    every.add_argument("--runs", type=Path, default=Path("docs/results"), help="CSVs and figures")
    every.add_argument("--seeds", type=int, default=2)
    every.add_argument("--random", type=int, default=30)
    every.add_argument("--random-size-m", type=float, default=80.0)
    every.set_defaults(handler=_eval_all)


def _eval_flights(args: argparse.Namespace) -> int:
    from simtools.evaluation.lockstep import GatePolicy
    from simtools.evaluation.run import FlightsOptions, run_flights

    options = FlightsOptions(
        worlds=tuple(args.worlds),
        random=args.random,
        random_size_m=args.random_size_m,
        planners=tuple(args.planners),
        seeds=args.seeds,
        segmentation=args.segmentation,
        gate=GatePolicy(args.gate, args.every_k, args.moved_share),
        prior=args.prior,
        max_time_s=args.max_time_s,
        online_reference=not args.no_online_reference,
    )
    rows = run_flights(options, args.out)
    reached = sum(r.result.reached for r in rows)
    reached_true = sum(r.result.reached_true for r in rows)
    print(f"wrote {args.out / 'flights.csv'}, flights.md, timings.csv and the figures")
    # reached: the planner's verdict on its estimate; reached_true: judged on the truth.
    print(
        f"flights={len(rows)} reached={reached}/{len(rows)} reached_true={reached_true}/{len(rows)}"
    )
    return 0


def _faults_run(args: argparse.Namespace) -> int:
    from simtools.faults.matrix import main

    return main(args.only, args.autopilot, args.out, args.workdir)


def _eval_all(args: argparse.Namespace) -> int:
    from simtools.evaluation.run import AllOptions, run_all

    command = "companion " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    options = AllOptions(seeds=args.seeds, random=args.random, random_size_m=args.random_size_m)
    run_all(options, args.out, args.runs, command)
    return 0
