"""The second flight over a site: flown again from the map the first flight saved.

For each first flight (prior none: the map only from its own keyframes), its final
map (what its camera added, :attr:`FlightResult.final_map`) is written to a file as
the app writes one next to its log, read back through the same checks
(:func:`companion.mapping.site_map.load_site_map`), and the same setup is flown
again with that file as its prior (``prior="saved"``, as ``companion run
--site-map FILE`` does). The avoided share of a second flight is against the
second dwa flight of the same world and seed.
"""

from __future__ import annotations

import statistics
import tempfile
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from companion.mapping.site_map import load_site_map, save_site_map
from companion.mapping.site_prior import PRIOR_WEIGHT
from simtools.evaluation.lockstep import FlightResult, Models, fly
from simtools.evaluation.suite import Log, Row, Site, planner_table, spread

FIRST_GROUP = "first-flight"
SECOND_GROUP = "second-flight"
PRIOR_SAVED = (
    "saved: the final map of a first flight over the same world (prior none, same planner "
    f"and seed), saved and loaded as `--site-map` does, worth at most {PRIOR_WEIGHT:g} "
    "observations per cell"
)
SECOND_TARGET = 0.8
"""The issue's benchmark: hierarchical's avoided share on a second flight."""


def map_file(maps_dir: Path, group: str, site: Site, result: FlightResult) -> Path:
    """``MAPS/<group>-<site>-<planner>-seed<k>.npz``: where a flight's final map is kept."""
    s = result.setup
    return maps_dir / f"{group}-{site.name}-{s.planner}-seed{s.seed}.npz"


def save_maps(rows: Sequence[Row], maps_dir: Path) -> None:
    """Every flight's final map under ``maps_dir`` (:func:`map_file`), as the app keeps
    one beside its log; a file already there (a first flight's) is left as it is."""
    maps_dir.mkdir(parents=True, exist_ok=True)
    for row in rows:
        path = map_file(maps_dir, row.group, row.site, row.result)
        if row.result.final_map is not None and not path.exists():
            save_site_map(path, row.result.final_map)


def second_flights(
    first: Sequence[Row], models: Models, log: Log = print, maps_dir: Path | None = None
) -> list[Row]:
    """Each first flight's saved map (under ``maps_dir``; a temporary directory when
    None) flown again as its prior: one row per first flight, group ``second-flight``."""
    with tempfile.TemporaryDirectory() as tmp:
        folder = maps_dir if maps_dir is not None else Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        flown: list[tuple[Site, FlightResult]] = []
        for row in first:
            x = row.result
            if x.final_map is None:
                raise ValueError(f"{row.site.name}: the first flight kept no final map")
            path = map_file(folder, row.group, row.site, x)
            save_site_map(path, x.final_map)
            s = replace(x.setup, prior="saved")
            y = fly(row.site.world, s, models, prior_map=load_site_map(path))
            flown.append((row.site, y))
            log(
                f"{SECOND_GROUP} {row.site.name} {s.planner} seed={s.seed} (first: unreliable_m="
                f"{x.score.unreliable_m:.1f}): flight_m={y.score.flight_m:.1f} "
                f"unreliable_m={y.score.unreliable_m:.1f} reached={str(y.reached).lower()} "
                f"reached_true={str(y.reached_true).lower()} wall_s={y.wall_s:.1f}"
            )
    dwa = {(site.name, y.setup.seed): y for site, y in flown if y.setup.planner == "dwa"}
    return [Row(SECOND_GROUP, site, y, dwa.get((site.name, y.setup.seed))) for site, y in flown]


def second_flight_section(rows: Sequence[Row], provenance_line: str) -> list[str]:
    """docs/results.md's "Second flight" group: per world the planners' second flights,
    and hierarchical's avoided share against the issue's 0.8."""
    lines = [
        "## Second flight (from the first flight's saved map)",
        "",
        "Each no-prior flight above saved its final map (what its camera added); the same "
        "flight is flown again from that file as its prior (`companion run --site-map`). "
        "The avoided share is against the second dwa flight.",
        "",
    ]
    verdicts = []
    for world in dict.fromkeys(r.site.name for r in rows):
        lines += [f"### {world}", "", *planner_table(rows, world), "", provenance_line, ""]
        hier = [
            r.avoided
            for r in rows
            if r.site.name == world and r.result.setup.planner == "hierarchical"
        ]
        if hier:
            met = statistics.fmean(hier) >= SECOND_TARGET
            verdicts.append(f"{world} {spread(hier, 2)} ({'met' if met else 'NOT met'})")
    if verdicts:
        lines += [
            f"Hierarchical's avoided share on the second flight, target >= {SECOND_TARGET:g}: "
            + "; ".join(verdicts)
            + ".",
            "",
        ]
    return lines


__all__ = [
    "FIRST_GROUP",
    "PRIOR_SAVED",
    "SECOND_GROUP",
    "map_file",
    "save_maps",
    "second_flight_section",
    "second_flights",
]
