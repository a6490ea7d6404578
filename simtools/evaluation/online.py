"""The online reference: what this camera allows, beside the offline bound.

The offline bound (:mod:`companion.planning.bound`) plans over a map of the whole
site that no vehicle has. The online reference is the same flight with the true
labels revealed only where the camera has looked: oracle segmentation (the
world's labels, perfect perception), every frame segmented (gate ``always``), no
prior. A learned system's avoided share is read against it: the share of the
reference it reaches is ``learned avoided / reference avoided``.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from dataclasses import replace

from simtools.evaluation.lockstep import FlightResult, FlightSetup, GatePolicy, Models
from simtools.evaluation.suite import Log, Row, Site, fly_group, spread

GROUP = "online-reference"
"""The flights' group in ``flights.csv``."""
PLANNERS = ("hierarchical", "semantic-dwa")
"""The planners flown as the reference (the app's and the local planner alone)."""
DESCRIPTION = (
    "online reference: true labels revealed only where the camera has looked "
    "(oracle segmentation, gate always, prior none)"
)


def reference_setup(setup: FlightSetup) -> FlightSetup:
    """``setup`` as the online reference flies it: oracle, every frame, no prior."""
    return replace(setup, segmentation="oracle", gate=GatePolicy("always"), prior="none")


def fly_reference(
    sites: Sequence[Site],
    base: FlightSetup,
    seeds: Sequence[int],
    models: Models,
    log: Log,
    dwa_reference: dict[tuple[str, int], FlightResult],
    planners: Sequence[str] = PLANNERS,
) -> list[Row]:
    """The reference flights of ``planners`` for every seed on every site; their avoided
    share is against ``dwa_reference[(site name, seed)]`` (dwa flights of the same seeds)."""
    setups = [reference_setup(replace(base, planner=p, seed=k)) for p in planners for k in seeds]
    return fly_group(GROUP, sites, setups, models, log, dwa_reference)


def label(planner: str) -> str:
    """The reference row's name in a planner table."""
    return f"online reference: {planner} (oracle, gate always, prior none)"


def table_rows(reference: Sequence[Row], world: str) -> list[tuple[str, list[Row]]]:
    """The reference's rows of ``world``'s planner table (``planner_table``'s ``extra``)."""
    mine = [r for r in reference if r.site.name == world]
    return [
        (label(p), [r for r in mine if r.result.setup.planner == p])
        for p in dict.fromkeys(r.result.setup.planner for r in mine)
    ]


def _mean_avoided(rows: Sequence[Row]) -> float:
    xs = [r.avoided for r in rows if not math.isnan(r.avoided)]
    return statistics.fmean(xs) if xs else math.nan


def share_of_reference(learned: Sequence[Row], reference: Sequence[Row]) -> float:
    """Mean learned avoided share / mean reference avoided share (NaN where the
    reference avoids nothing or either is missing)."""
    a, b = _mean_avoided(learned), _mean_avoided(reference)
    if math.isnan(a) or math.isnan(b) or b <= 1e-9:
        return math.nan
    return a / b


def benchmark_lines(
    learned: Sequence[Row], reference: Sequence[Row], planner: str = "hierarchical"
) -> list[str]:
    """Benchmark-table rows (5 columns), one per world: the share of the online
    reference that ``planner``'s ``learned`` flights reach."""
    lines = []
    for world in dict.fromkeys(r.site.name for r in reference):
        mine = [r for r in learned if r.site.name == world and r.result.setup.planner == planner]
        ref = [r for r in reference if r.site.name == world and r.result.setup.planner == planner]
        share = share_of_reference(mine, ref)
        lines.append(
            f"| share of the online reference reached, {planner}, {world} "
            "(learned avoided / reference avoided) | report "
            f"| {'nan' if math.isnan(share) else f'{share:.2f}'} "
            f"| learned {spread((r.avoided for r in mine), 2)}, reference "
            f"{spread((r.avoided for r in ref), 2)} ({DESCRIPTION}) | |"
        )
    return lines
