"""``companion eval flights`` and ``companion eval all`` (which writes docs/results.md)."""

from __future__ import annotations

import json
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from companion.core.choices import PLANNER_KINDS
from companion.runtime.config import WEIGHTS_DIR
from simtools.evaluation import online
from simtools.evaluation.lockstep import REACHED_TRUE_MARGIN_M, FlightSetup, GatePolicy, Models
from simtools.evaluation.metrics import pareto_front
from simtools.evaluation.second_flight import (
    FIRST_GROUP,
    PRIOR_SAVED,
    SECOND_TARGET,
    save_maps,
    second_flight_section,
    second_flights,
)
from simtools.evaluation.suite import (
    Log,
    Row,
    Site,
    draw_trajectories,
    dwa_flights,
    fly_group,
    load_models,
    named_site,
    planner_table,
    random_site,
    random_table,
    spread,
    timing,
    write_csv,
    write_timings,
)


@dataclass(frozen=True)
class FlightsOptions:
    """``eval flights``: worlds by name or folder, ``random`` random worlds of
    ``random_size_m`` metres, planners, seeds 0..``seeds``-1 (drift and camera noise);
    ``online_reference``: also fly :mod:`simtools.evaluation.online`'s reference (the
    planners of ``online.PLANNERS`` among ``planners``, the same seeds)."""

    worlds: tuple[str, ...] = ("baxall", "singapore")
    random: int = 0
    random_size_m: float = 80.0
    planners: tuple[str, ...] = PLANNER_KINDS
    seeds: int = 1
    segmentation: str = "learned"
    gate: GatePolicy = field(default_factory=GatePolicy)
    prior: str = "site"
    max_time_s: float = 300.0
    online_reference: bool = True


def sites_for(worlds: Sequence[str], random: int, random_size_m: float) -> list[Site]:
    return [named_site(w) for w in worlds] + [random_site(i, random_size_m) for i in range(random)]


def setups_for(o: FlightsOptions) -> list[FlightSetup]:
    # dwa first: the semantic planners' avoided share is against it.
    planners = sorted(o.planners, key=lambda p: p != "dwa")
    return [
        FlightSetup(
            (0.0, 0.0),
            (0.0, 0.0),
            planner=p,
            seed=k,
            segmentation=o.segmentation,
            gate=o.gate,
            prior=o.prior,
            max_time_s=o.max_time_s,
        )
        for p in planners
        for k in range(o.seeds)
    ]


def run_flights(
    o: FlightsOptions, out: Path, models: Models | None = None, log: Log = print
) -> list[Row]:
    """Fly, then write flights.csv, timings.csv, flights.md, trajectories-WORLD.png and
    every flight's final map (``maps/GROUP-WORLD-PLANNER-seedK.npz``). Prior ``saved``:
    each setup is flown first with prior none, its map saved, then again from it; the
    tables are the second flights'."""
    models = models or load_models()
    sites = sites_for(o.worlds, o.random, o.random_size_m)
    if o.prior == "saved":
        first = fly_group(FIRST_GROUP, sites, setups_for(replace(o, prior="none")), models, log)
        every = [*first, *second_flights(first, models, log, out / "maps")]
    else:
        every = fly_group("flights", sites, setups_for(o), models, log)
    rows = [r for r in every if r.group != FIRST_GROUP]
    ref = online_reference_flights(o, sites, rows, models, log)
    out.mkdir(parents=True, exist_ok=True)
    write_csv([*every, *ref], out / "flights.csv")
    write_timings([*every, *ref], out / "timings.csv")
    save_maps(every, out / "maps")
    prior = {"site": PRIOR_SITE, "none": PRIOR_NONE, "saved": PRIOR_SAVED}[o.prior]
    lines = [
        f"Prior {prior}; segmentation {o.segmentation}; gate {o.gate.label}; drift and "
        f"camera-noise seeds 0..{o.seeds - 1}.",
        "",
    ]
    if ref:
        lines += [f"Beside the planners: the {online.DESCRIPTION}, same seeds.", ""]
    for name in o.worlds:
        site = named_site(name).name
        lines += [f"### {site}", "", *planner_table(rows, site, online.table_rows(ref, site)), ""]
    if o.random:
        lines += [
            f"### {o.random} random worlds ({o.random_size_m:g} m)",
            "",
            *random_table(rows),
            "",
        ]
    (out / "flights.md").write_text("\n".join(lines))
    draw_trajectories([r for r in rows if not r.site.random], out)
    return [*rows, *ref]


def online_reference_flights(
    o: FlightsOptions, sites: Sequence[Site], rows: Sequence[Row], models: Models, log: Log
) -> list[Row]:
    """The online reference of ``eval flights`` (none where it is switched off, where no
    reference planner is flown, or where the flights themselves are the reference)."""
    planners = [p for p in online.PLANNERS if p in o.planners]
    base = FlightSetup((0.0, 0.0), (0.0, 0.0), max_time_s=o.max_time_s)
    same = (o.segmentation, o.gate, o.prior) == ("oracle", GatePolicy("always"), "none")
    if not o.online_reference or not planners or same:
        return []
    named = [s for s in sites if not s.random]
    return online.fly_reference(
        named, base, range(o.seeds), models, log, dwa_flights(rows), planners
    )


# ------------------------------------------------------------------ eval all


@dataclass(frozen=True)
class AllOptions:
    """``eval all``: ``seeds`` seeds on the default worlds, ``random`` random worlds of
    ``random_size_m`` metres, flights capped at ``max_time_s`` simulated seconds."""

    seeds: int = 2
    random: int = 30
    random_size_m: float = 80.0
    max_time_s: float = 300.0
    random_none: int = 20


PRIOR_SITE = (
    "site: the world's TRUE labels seeded into the map before take-off (`seed_with_world`, "
    "worth one observation), a map no vehicle has in the field"
)
PRIOR_NONE = "none: the map only from the keyframes the camera segmented in this flight"
DEFAULT_WORLDS = ("baxall", "singapore")
PLANNERS = PLANNER_KINDS  # every planner kind, compared side by side


def _fmt(x: float, digits: int = 2) -> str:
    return "nan" if math.isnan(x) else f"{x:.{digits}f}"


def machine() -> str:
    """This machine as ``platform`` and ``os.cpu_count()`` describe it."""
    return (
        f"{platform.platform()}, {os.cpu_count()} CPUs (`os.cpu_count()`), "
        f"Python {platform.python_version()}"
    )


@dataclass(frozen=True)
class Provenance:
    """What every table states beside it: the command that wrote it and the machine."""

    command: str
    machine: str

    def line(self, seeds: str, prior: str, more: str = "") -> str:
        """One italic line under a table: command, machine, seeds, prior (and ``more``)."""
        extra = f"; {more}" if more else ""
        return (
            f"*Command `{self.command}`; machine {self.machine}; drift and camera-noise "
            f"seed(s) {seeds}; prior {prior}{extra}.*"
        )


def trained_on_flown(data: Sequence[str], flown: Sequence[str]) -> list[str]:
    """The flown world names that a weights file's training data names mention."""
    return [w for w in flown if any(w in d for d in data)]


def segmentation_section(flown: Sequence[str]) -> list[str]:
    """The shipped segmentation weights' own validation figures (their metadata JSON)."""
    lines = [
        "## Segmentation (from the shipped weights' metadata)",
        "",
        "| weights | trained on | val mIoU at input size | unreliable-group IoU | reference |",
        "|---|---|---|---|---|",
    ]
    notes = []
    for name in ("canh-sim", "canh-sdd"):
        path = WEIGHTS_DIR / f"{name}.json"
        if not path.exists():
            continue
        meta = json.loads(path.read_text())
        data = [str(d) for d in meta.get("data", [])]
        miou = meta.get("val_miou_at_input_size")
        group = meta.get("val_group_iou", {}).get("unreliable")
        lines.append(
            f"| `{name}` | {', '.join(data)} "
            f"| {_fmt(float(miou), 3) if miou is not None else 'n/a'} "
            f"| {_fmt(float(group), 3) if group is not None else 'n/a'} "
            "| paper Table 1, theirs: mIoU 0.65 on its own data set |"
        )
        same = trained_on_flown(data, flown)
        if name == "canh-sim" and same:
            notes.append(
                f"`canh-sim` was trained on renders of {', '.join(same)} (its metadata: "
                f"`data` {data}; {meta.get('split', 'split not recorded')}; "
                f"{meta.get('note', 'no note')}): the same worlds the default-world flights "
                "below fly, other poses and camera noise. Its figures there are on its "
                "training worlds, not on unseen ground; the random worlds are new layouts "
                "from the same generator."
            )
    lines += [
        "",
        "*Copied from each weights file's metadata JSON in `companion/data/weights/` (its "
        "own validation split, at training time); not measured by this run.*",
        "",
        *notes,
        "",
        "The flights below use `canh-sim` (ONNX Runtime, one thread), as `companion demo` does.",
        "",
    ]
    return lines


def gate_data_config(raw: dict[str, Any]) -> Any:
    """The gate's training data configuration rebuilt from EVERY field saved in its
    metadata (``meta.data_config``), so that its held-out flights are the ones it was
    scored on; a missing or unknown field is an error, not a default."""
    from companion.mapping.keyframe_label import LabelRule
    from simtools.gate_train import GateDataConfig

    names = {f.name for f in fields(GateDataConfig)}
    missing, unknown = names - set(raw), set(raw) - names
    if missing or unknown:
        raise ValueError(
            f"gate.json meta.data_config: missing {sorted(missing)}, unknown {sorted(unknown)}"
        )
    kw: dict[str, Any] = {}
    for name, value in raw.items():
        if name == "rule":
            kw[name] = LabelRule(**value)
        elif isinstance(value, list):
            kw[name] = tuple(float(v) for v in value)
        else:
            kw[name] = value
    return GateDataConfig(**kw)


def gate_accuracy_section(log: Log, flown: Sequence[str], prov: Provenance) -> list[str]:
    """The learned gate's accuracy on its held-out flights, made afresh from its saved
    data configuration, beside the never- and always-a-keyframe baselines."""
    from companion.perception.gate import GateWeights
    from simtools.cli import default_worlds
    from simtools.gate_train import evaluate

    path = WEIGHTS_DIR / "gate.json"
    weights = GateWeights.load(path)
    meta = json.loads(path.read_text()).get("meta", {})
    data = gate_data_config(meta.get("data_config", {}))
    s = evaluate(weights, default_worlds(), data)
    log(f"gate held out: accuracy={s.accuracy:.3f} TPR={s.true_positive_rate:.3f}")
    never, always = 1.0 - s.yes_share, s.yes_share
    majority = "never a keyframe" if never >= always else "always a keyframe"
    best = max(never, always)
    same = trained_on_flown([str(d) for d in meta.get("data", [])], flown)
    trained = (
        f"The gate was trained on flights over {', '.join(same)} (its metadata `data`), the "
        "worlds flown below; its held-out flights are other flights over the same worlds."
        if same
        else ""
    )
    return [
        "## Keyframe gate",
        "",
        f"Held-out flights of `companion eval gate` ({s.frames} frames, keyframe share "
        f"{s.yes_share:.2f}), rebuilt from every field of `gate.json`'s `meta.data_config`. "
        + trained,
        "",
        "| gate | accuracy | TPR | TNR |",
        "|---|---|---|---|",
        f"| learned (`gate.json`) | {s.accuracy:.3f} | {s.true_positive_rate:.3f} "
        f"| {s.true_negative_rate:.3f} |",
        f"| never a keyframe{' (the majority class here)' if never >= always else ''} "
        f"| {never:.3f} | 0 | 1 |",
        f"| always a keyframe{' (the majority class here)' if always > never else ''} "
        f"| {always:.3f} | 1 | 0 |",
        "| paper (its 200 frames, 137 yes / 63 no) | 0.72 | 0.83 | |",
        "",
        f"*Command `{prov.command}`; machine {prov.machine}; the gate's data seed "
        f"{data.seed} (its saved `data_config`); held-out flights: index % 4 == 3; no "
        "map prior involved.*",
        "",
        f"The learned gate is {'below' if s.accuracy < best else 'at or above'} the "
        f"majority-class baseline ({majority}) in accuracy. What it is for is judged in "
        "flight below. The gate was not retrained in this round (a retrain with a "
        "map-error label was not attempted).",
        "",
    ]


def gate_flight_section(rows: Sequence[Row], prov: Provenance) -> list[str]:
    """Gates compared in flight, with no prior (the map only from keyframes), so that
    the map error and the unreliable distance depend on which frames were segmented."""
    lines = [
        "Judged by what it is for: hierarchical, learned segmentation, prior NONE (the map "
        "only from the keyframes, so that what the gate keeps is all the planner knows); "
        "frames segmented, the final cost map's mean absolute error against the true "
        "costs within 15 m of the true track, the unreliable distance flown:",
        "",
        "| world | gate | frames segmented | of frames | map error | unreliable m "
        "| RMS loc. error m | true goal error m | Pareto (frames, map error) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    verdicts = []
    for world in dict.fromkeys(r.site.name for r in rows):
        mine = [r for r in rows if r.site.name == world]
        front = pareto_front([(float(r.result.keyframes), r.result.map_error) for r in mine])
        for r, on in zip(mine, front, strict=True):
            x = r.result
            lines.append(
                f"| {world} | {x.setup.gate.label} | {x.keyframes} | {x.frames} "
                f"| {x.map_error:.4f} | {x.score.unreliable_m:.1f} | {x.score.rms_error_m:.2f} "
                f"| {x.goal_error_m:.1f} | {'on the front' if on else 'dominated'} |"
            )
            if x.setup.gate.kind == "learned":
                verdicts.append(f"{world}: {'on' if on else 'NOT on'} the Pareto front")
    lines += [
        "",
        prov.line("0", PRIOR_NONE, "planner hierarchical"),
        "",
        "Learned gate: " + "; ".join(verdicts) + ".",
        "",
    ]
    return lines


def pooled_share(rows: Sequence[Row]) -> float:
    """(sum dwa - sum planner) / (sum dwa - sum bound) over unreliable metres: the avoided
    share of the rows taken together (a world with little avoidable distance cannot swing
    it as it swings the mean of the shares)."""
    pairs = [r for r in rows if r.dwa is not None]
    d = sum(r.dwa.score.unreliable_m for r in pairs if r.dwa is not None)
    p = sum(r.result.score.unreliable_m for r in pairs)
    b = sum(r.site.bound.unreliable_m for r in pairs)
    return (d - p) / (d - b) if d - b > 1e-9 else math.nan


def relative(value: float, reference: float) -> str:
    """``value`` against ``reference`` in words: ``x % below``/``x % above`` from the sign."""
    if reference <= 0 or math.isnan(value) or math.isnan(reference):
        return "n/a"
    change = (value - reference) / reference * 100.0
    return f"{abs(change):.0f} % {'below' if change < 0 else 'above'}"


def benchmarks(
    main: Sequence[Row],
    rnd: Sequence[Row],
    prov: Provenance,
    seeds: str,
    more: Sequence[str] = (),
    title: str = "learned segmentation and gate, site prior = the world's true labels",
    min_random: int = 30,
    prior: str = PRIOR_SITE,
) -> list[str]:
    """The issue's benchmarks, seed-determined ones only (speed is in the wall-clock part);
    ``more``: further rows of the table (e.g. :func:`online.benchmark_lines`); ``title``
    says what the flights had; ``min_random``: the random worlds the mean needs."""

    def of(world: str, planner: str) -> list[Row]:
        return [r for r in main if r.site.name == world and r.result.setup.planner == planner]

    lines = [
        f"## Benchmarks ({title})",
        "",
        "| benchmark | target | measured (mean [min, max] over seeds) | reference | met |",
        "|---|---|---|---|---|",
    ]
    worlds = list(dict.fromkeys(r.site.name for r in main))
    for w in worlds:
        hier, dwa = of(w, "hierarchical"), of(w, "dwa")
        av = statistics.fmean(r.avoided for r in hier) if hier else math.nan
        d = statistics.fmean(r.result.score.unreliable_m for r in dwa) if dwa else math.nan
        b = hier[0].site.bound.unreliable_m if hier else math.nan
        lines.append(
            f"| hierarchical avoided share, {w} | >= 0.60 | {spread((r.avoided for r in hier), 2)} "
            f"| dwa {d:.1f} m, bound {b:.1f} m | {'yes' if av >= 0.6 else 'no'} |"
        )
    hr = [r for r in rnd if r.result.setup.planner == "hierarchical" and r.dwa is not None]
    rh = [r.avoided for r in hr if not math.isnan(r.avoided)]
    mean_r = statistics.fmean(rh) if rh else math.nan
    dwa_r = statistics.fmean(r.dwa.score.unreliable_m for r in hr if r.dwa) if hr else math.nan
    bound_r = statistics.fmean(r.site.bound.unreliable_m for r in hr) if hr else math.nan
    lines.append(
        f"| hierarchical avoided share, mean over the {len(rh)} of {len(hr)} random worlds "
        f"with something avoidable | >= 0.50 over >= {min_random} | {_fmt(mean_r)} "
        f"(pooled over all: {_fmt(pooled_share(hr))}) | dwa {_fmt(dwa_r, 1)} m, bound "
        f"{_fmt(bound_r, 1)} m (means over the worlds) "
        f"| {'yes' if mean_r >= 0.5 and len(rh) >= min_random else 'no'} |"
    )
    every = [*main, *rnd]
    n = len(every)
    reached = sum(r.result.reached for r in every)
    true = sum(r.result.reached_true for r in every)
    worst = max((r.result.goal_error_m for r in every), default=math.nan)
    tol = every[0].result.setup.goal_tolerance_m if every else math.nan
    lines += [
        f"| every flight reaches its goal, judged by the planner on its ESTIMATED pose "
        f"| {n}/{n} | {reached}/{n} | | {'yes' if reached == n else 'no'} |",
        f"| every flight ends within the goal tolerance ({tol:g} m + {REACHED_TRUE_MARGIN_M:g} m "
        f"margin) of the TRUE goal | {n}/{n} | {true}/{n} (worst true goal error "
        f"{_fmt(worst, 1)} m) | | {'yes' if true == n else 'no'} |",
    ]
    for w in worlds:
        hier, dwa = of(w, "hierarchical"), of(w, "dwa")
        h = statistics.fmean(r.result.score.rms_error_m for r in hier) if hier else math.nan
        d = statistics.fmean(r.result.score.rms_error_m for r in dwa) if dwa else math.nan
        met = d > 0 and h <= 0.7 * d
        lines.append(
            f"| RMS localisation error, hierarchical vs dwa, {w} | >= 30 % below dwa "
            f"| {spread((r.result.score.rms_error_m for r in hier), 2)} m "
            f"({relative(h, d)} dwa, means) "
            f"| dwa {spread((r.result.score.rms_error_m for r in dwa), 2)} m "
            f"| {'yes' if met else 'no'} |"
        )
    lines += [
        *more,
        "| lockstep speed, learned segmentation | >= 10x real time | in the wall-clock "
        "section at the end (not seed-determined) | | |",
        "",
        prov.line(seeds, prior, "random worlds seed 0"),
        "",
    ]
    return lines


def second_benchmark_lines(second: Sequence[Row]) -> list[str]:
    """The camera-only benchmarks' rows for the second flight from the first one's saved
    map: hierarchical's avoided share per world, against the issue's 0.8."""
    lines = []
    for world in dict.fromkeys(r.site.name for r in second):
        hier = [
            r.avoided
            for r in second
            if r.site.name == world and r.result.setup.planner == "hierarchical"
        ]
        if not hier:
            continue
        met = statistics.fmean(hier) >= SECOND_TARGET
        lines.append(
            f"| hierarchical avoided share, second flight from the first one's saved map, "
            f"{world} | >= {SECOND_TARGET:g} | {spread(hier, 2)} | against the second dwa flight "
            f"| {'yes' if met else 'no'} |"
        )
    return lines


@dataclass(frozen=True)
class AllFlights:
    """Every group of flights of ``eval all``."""

    main: list[Row]
    no_prior: list[Row]
    gate: list[Row]
    ablations: list[Row]
    random: list[Row]
    second: list[Row] = field(default_factory=list)
    online: list[Row] = field(default_factory=list)
    random_none: list[Row] = field(default_factory=list)

    @property
    def every(self) -> list[Row]:
        return [
            *self.main,
            *self.no_prior,
            *self.gate,
            *self.ablations,
            *self.random,
            *self.second,
            *self.online,
            *self.random_none,
        ]

    @property
    def gate_rows(self) -> list[Row]:
        """The gate comparison: the learned gate's no-prior flight (hierarchical, seed 0)
        and the other gates' flights, all with prior none."""
        learned = [
            r
            for r in self.no_prior
            if r.result.setup.planner == "hierarchical" and r.result.setup.seed == 0
        ]
        return [*learned, *self.gate]


GATES = (
    GatePolicy("always"),
    *(GatePolicy("every-k", every_k=k) for k in (10, 25, 50)),
    *(GatePolicy("overlap", moved_share=m) for m in (0.25, 0.5, 0.75)),
)


def fly_all(o: AllOptions, models: Models, log: Log = print) -> AllFlights:
    """Fly every group of ``eval all``."""
    default = [named_site(w) for w in DEFAULT_WORLDS]
    base = FlightSetup((0.0, 0.0), (0.0, 0.0), prior="site", max_time_s=o.max_time_s)

    def setups(**kw: Any) -> list[FlightSetup]:
        return [replace(base, **kw)]

    main = fly_group(
        "main",
        default,
        [s for p in PLANNERS for k in range(o.seeds) for s in setups(planner=p, seed=k)],
        models,
        log,
    )
    ref = dwa_flights(main)
    no_prior = fly_group(
        "no-prior",
        default,
        [s for p in PLANNERS for s in setups(planner=p, prior="none")],
        models,
        log,
    )
    ref_none = dwa_flights(no_prior)
    second = second_flights(no_prior, models, log)  # from each no-prior flight's saved map
    reference = online.fly_reference(default, base, [0], models, log, ref_none)
    gate = fly_group(
        "gate",
        default,
        [s for g in GATES for s in setups(gate=g, prior="none")],
        models,
        log,
        ref_none,
    )
    ablations = fly_group(
        "ablation",
        default,
        [
            *setups(planner="dwa", segmentation="oracle"),
            *setups(segmentation="oracle"),
            *setups(profile="paper-literal"),
            *setups(planner="semantic-dwa", objective="paper"),
            *setups(planner="semantic-dwa", discount_per_s=0.0),
            *setups(prior_weight=5.0),
        ],
        models,
        log,
        ref,
    )
    rnd_sites = [random_site(i, o.random_size_m) for i in range(o.random)]
    rnd = fly_group("random", rnd_sites, [*setups(planner="dwa"), *setups()], models, log)
    # Camera only: the same random worlds, the first ``random_none`` of them, no prior.
    none = [*setups(planner="dwa", prior="none"), *setups(prior="none")]
    rnd_none = fly_group("random-none", rnd_sites[: o.random_none], none, models, log)
    return AllFlights(main, no_prior, gate, ablations, rnd, second, reference, rnd_none)


AVOIDED_NOTE = (
    "`avoided` = (dwa − planner) / (dwa − bound) over unreliable metres, against the dwa "
    "flight of the same world, seed and prior. The bound is the path minimising length + "
    "10 × unreliable metres over the true labels, not the least unreliable distance alone: "
    "a planner that flies farther can cross less unreliable ground than the bound's path, "
    "and its share is then above 1; a share below 0 crossed more than dwa."
)


def seeded_markdown(
    f: AllFlights,
    o: AllOptions,
    prov: Provenance,
    md_path: Path,
    runs: Path,
    figures: Sequence[Path],
    gate_section: Sequence[str],
) -> list[str]:
    """Every table that the seeds (and the checked-in worlds and weights) determine: the
    same command on the same machine and software writes these lines byte for byte."""
    seeds = ", ".join(str(k) for k in range(o.seeds))
    cpus = os.cpu_count()
    md: list[str] = [
        "# Results",
        "",
        f"Written by `{prov.command}` (do not edit by hand; run it again). Everything above "
        'the section "Wall clock (not reproducible)" is determined by the seeds, the '
        "checked-in worlds and weights: the same command on the same machine and software "
        "writes it byte for byte. That last section holds the wall-clock figures.",
        "",
        f"Machine: {prov.machine}.",
        f"Seeds: drift and camera noise {seeds} on the default worlds (0 for the no-prior, "
        "gate, ablation and random flights); random worlds "
        f"`sitl-mock world generate --preset random --seed N --size-m {o.random_size_m:g}` for "
        f"N = 1000..{1000 + o.random - 1}; bootstrap seed 0. The CSVs are in `{runs}` "
        "(`flights.csv` repeats byte for byte; `timings.csv` is wall time).",
        "",
        "What a flight is: `companion eval flights` (`simtools/evaluation/lockstep.py`): the "
        "app's own perception (`perceive`: gate, ONNX segmentation, fusion), mapping "
        "(`to_planning_map`; for the site prior `seed_with_world`, which writes the world's "
        "TRUE labels into the map before take-off) and planning (`planner_config`, `step`) "
        "against the mock's dynamics, renderer and drift model, in lockstep. Cameras render "
        "from the true pose; frames are placed and the planner acts on the estimated pose; "
        "distances are scored on the truth against the world's true labels. Camera 10 Hz, "
        "planner 10 Hz, physics 50 Hz, altitude 25 m, cruise 4 m/s, goal tolerance 3 m. "
        "`reached (planner)` is the planner's verdict on its estimated pose; `reached (true)` "
        f"is the true end point within the tolerance + {REACHED_TRUE_MARGIN_M:g} m of the "
        "goal. Perception and planning take no simulated time; the planner's compute-budget "
        "controller is off (repeatable flights). In every flight the site map's building "
        "heights make static obstacles of the structures within 5 m of the altitude "
        "(Singapore's towers; no Baxall building is that tall), and the bound avoids them too.",
        "",
        f"Sizes chosen to fit about 15 minutes on this machine ({cpus} CPUs): "
        f"seeds 0..{o.seeds - 1} on the default worlds, seed 0 elsewhere, {o.random} random worlds "
        f"of {o.random_size_m:g} m (about {o.random_size_m * 1.41 - 28:.0f} m flights). Where "
        "there are several seeds, default-world figures are shown as mean [min, max] over "
        "them.",
        "",
        *segmentation_section(DEFAULT_WORLDS),
        *gate_section,
        *gate_flight_section(f.gate_rows, prov),
        *benchmarks(f.main, f.random, prov, seeds),
        *benchmarks(
            f.no_prior,
            f.random_none,
            prov,
            "0",
            [*online.benchmark_lines(f.no_prior, f.online), *second_benchmark_lines(f.second)],
            "camera only: learned segmentation and gate, no prior, the app's settings",
            20,
            PRIOR_NONE,
        ),
        "## Flights on the default worlds (site prior: the world's true labels)",
        "",
        AVOIDED_NOTE + " The paper's Table 2 rows are its own shorter flights in Unity.",
        "",
    ]
    md += [
        f"Each table also shows the {online.DESCRIPTION}, seed 0: what this camera allows, "
        "beside the lower bound (a map of the whole site no vehicle has).",
        "",
    ]
    for w in DEFAULT_WORLDS:
        extra = online.table_rows(f.online, w)
        md += [
            f"### {w}",
            "",
            *planner_table(f.main, w, extra),
            "",
            prov.line(seeds, PRIOR_SITE),
            "",
        ]
    md += [
        "Trajectories (seed 0): true track cyan, estimate yellow, the lower bound's path white, "
        "unreliable ground tinted red.",
        "",
    ]
    md += [f"![trajectories]({os.path.relpath(p, md_path.parent)})" for p in figures] + [""]
    md += ["## Without the site prior (the map only from what the camera has seen)", ""]
    for w in DEFAULT_WORLDS:
        extra = online.table_rows(f.online, w)
        md += [
            f"### {w}",
            "",
            *planner_table(f.no_prior, w, extra),
            "",
            prov.line("0", PRIOR_NONE),
            "",
        ]
    md += second_flight_section(f.second, prov.line("0", PRIOR_SAVED))
    md += [
        f"## {o.random} random worlds ({o.random_size_m:g} m, site prior)",
        "",
        *random_table(f.random),
        "",
        prov.line("0", PRIOR_SITE, "bootstrap seed 0"),
        "",
    ]
    if f.random_none:
        n_none = len(dict.fromkeys(r.site.name for r in f.random_none))
        md += [
            f"## The first {n_none} of those random worlds, camera only (no prior)",
            "",
            *random_table(f.random_none),
            "",
            prov.line("0", PRIOR_NONE, "bootstrap seed 0"),
            "",
        ]
    md += [
        "## Ablations (dwa reference: the main dwa flight of seed 0)",
        "",
        "| world | variant | flight m | unreliable m | avoided | reached (planner) "
        "| reached (true) | true goal error m | RMS loc. error m | map error |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    base_rows = {
        (r.site.name, r.result.setup.planner): r for r in f.main if r.result.setup.seed == 0
    }
    variants = [(r, _variant(r)) for r in f.ablations]
    for w in DEFAULT_WORLDS:
        for planner in PLANNERS:
            r0 = base_rows.get((w, planner))
            if r0 is not None:
                md.append(
                    _ablation_line(
                        r0,
                        f"{planner}: as shipped (learned segmentation, "
                        "site profile, progress objective, discount 0.2)",
                    )
                )
        for r, name in variants:
            if r.site.name == w:
                md.append(_ablation_line(r, name))
    md += ["", prov.line("0", PRIOR_SITE), ""]
    return md


def wall_clock_markdown(f: AllFlights, wall_s: float, prov: Provenance, seeds: str) -> list[str]:
    """The figures that vary from run to run (wall time on a shared machine)."""
    t_main, t_all = timing(f.main), timing(f.every)
    ratio = t_main.realtime_ratio
    return [
        "## Wall clock (not reproducible)",
        "",
        f"These figures are wall time on this machine and vary from run to run; the run took "
        f"{wall_s / 60:.1f} min. Measured by this run's own flights (the timers in "
        "`simtools/evaluation/lockstep.py`); `bench/bench_eval.py` measures one Baxall flight "
        "the same way, against oracle segmentation in the same run.",
        "",
        "| figure | main flights | all flights | reference |",
        "|---|---|---|---|",
        f"| simulated s per wall s (lockstep speed, learned segmentation) | {ratio:.1f} "
        f"| {t_all.realtime_ratio:.1f} | target >= 10 ({'met' if ratio >= 10 else 'NOT met'} "
        "on the main flights) |",
        f"| segmentation ms per keyframe, p50 | {t_main.segment_ms_p50:.1f} "
        f"| {t_all.segment_ms_p50:.1f} | paper Table 1 AET 91 ms (its own machine, not this one) |",
        f"| planner local cycle ms, p50 / p95 "
        f"| {t_main.cycle_ms_p50:.2f} / {t_main.cycle_ms_p95:.2f} "
        f"| {t_all.cycle_ms_p50:.2f} / {t_all.cycle_ms_p95:.2f} | 100 ms period (10 Hz) |",
        "",
        prov.line(seeds, PRIOR_SITE, "main flights; all flights: every group above"),
        "",
    ]


def run_all(o: AllOptions, md_path: Path, runs: Path, command: str, log: Log = print) -> None:
    """Every table of docs/results.md, from one command; CSVs and figures under ``runs``."""
    t0 = time.monotonic()
    models = load_models()
    prov = Provenance(command, machine())
    f = fly_all(o, models, log)
    runs.mkdir(parents=True, exist_ok=True)
    write_csv(f.every, runs / "flights.csv")
    write_timings(f.every, runs / "timings.csv")
    figures = draw_trajectories(f.main, runs)
    gate_section = gate_accuracy_section(log, DEFAULT_WORLDS, prov)
    md = seeded_markdown(f, o, prov, md_path, runs, figures, gate_section)
    seeds = ", ".join(str(k) for k in range(o.seeds))
    md += wall_clock_markdown(f, time.monotonic() - t0, prov, seeds)
    md_path.parent.mkdir(parents=True, exist_ok=True)
    md_path.write_text("\n".join(md))
    log(f"wrote {md_path} and {runs} in {time.monotonic() - t0:.0f} s")


def _variant(r: Row) -> str:
    s = r.result.setup
    if s.segmentation == "oracle":
        return f"{s.planner}: oracle segmentation (true labels)"
    if s.profile is not None:
        return f"{s.planner}: `{s.profile}` cost profile (label/22)"
    if s.objective != "progress":
        return f"{s.planner}: the paper's objective (`{s.objective}`)"
    if s.prior_weight != 1.0:
        return f"{s.planner}: site prior worth {s.prior_weight:g} observations (app: 1)"
    if s.discount_per_s is not None:
        return f"{s.planner}: discount {s.discount_per_s:g} (no e^-0.2t)"
    return s.planner


def _ablation_line(r: Row, name: str) -> str:
    x = r.result
    return (
        f"| {r.site.name} | {name} | {x.score.flight_m:.1f} | {x.score.unreliable_m:.1f} "
        f"| {_fmt(r.avoided)} | {str(x.reached).lower()} | {str(x.reached_true).lower()} "
        f"| {x.goal_error_m:.1f} | {x.score.rms_error_m:.2f} | {x.map_error:.4f} |"
    )


def command_line() -> str:
    return "companion " + " ".join(sys.argv[1:])
