"""The online reference (issue 21, point 1): oracle, every frame, no prior, beside the bound."""

from __future__ import annotations

import csv
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.core.sitemap import save_world
from companion.perception.gate import GateWeights
from companion.planning.bound import LowerBound
from companion.runtime.config import WEIGHTS_DIR, AppConfig
from simtools.evaluation import online
from simtools.evaluation.lockstep import FlightResult, FlightSetup, GatePolicy, Models
from simtools.evaluation.metrics import TrackScore
from simtools.evaluation.run import (
    AllFlights,
    AllOptions,
    FlightsOptions,
    Provenance,
    benchmarks,
    machine,
    run_flights,
    seeded_markdown,
)
from simtools.evaluation.suite import Row, Site, planner_table
from sitl_mock.worldgen import generate
from tests.worlds import flat_world

BOUND_M = 2.0


def _result(planner: str, unreliable_m: float, seed: int = 0, **kw: Any) -> FlightResult:
    setup = FlightSetup((0.0, 0.0), (10.0, 0.0), planner=planner, seed=seed, **kw)
    return FlightResult(
        setup,
        TrackScore(30.0, unreliable_m, 0.5, 0.5, 10.0),
        np.zeros(2),
        np.zeros((2, 2)),
        np.zeros((2, 2)),
        np.zeros(2, bool),
        True,
        1.0,
        10,
        5,
        (),
        (),
        0.1,
        0,
        1.0,
    )


def _site(name: str) -> Site:
    bound = LowerBound(np.zeros((2, 2)), 28.0, BOUND_M, 0.0, 10.0, True)
    return Site(name, flat_world(), (0.0, 0.0), (10.0, 0.0), bound)


def _rows(group: str, site: Site, planner: str, unreliable: list[float], dwa_m: float) -> list[Row]:
    dwa = _result("dwa", dwa_m)
    return [
        Row(
            group, site, _result(planner, u, seed=k), replace(dwa, setup=replace(dwa.setup, seed=k))
        )
        for k, u in enumerate(unreliable)
    ]


def test_the_reference_flies_oracle_every_frame_no_prior() -> None:
    base = FlightSetup((0.0, 0.0), (1.0, 1.0), planner="dwa", gate=GatePolicy("every-k", 10))
    ref = online.reference_setup(base)
    assert (ref.segmentation, ref.gate, ref.prior) == ("oracle", GatePolicy("always"), "none")
    assert ref.planner == "dwa" and ref.start_ne_m == base.start_ne_m


def test_fly_reference_flies_each_planner_and_seed_with_the_dwa_reference(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    seen: dict[str, Any] = {}

    def fake_fly_group(group, sites, setups, models, log, dwa_reference):  # type: ignore[no-untyped-def]
        seen.update(group=group, setups=list(setups), dwa=dwa_reference)
        return []

    monkeypatch.setattr(online, "fly_group", fake_fly_group)
    dwa = {("w", 0): _result("dwa", 9.0)}
    base = FlightSetup((0.0, 0.0), (0.0, 0.0), max_time_s=50.0)
    online.fly_reference([_site("w")], base, [0, 1], None, print, dwa)  # type: ignore[arg-type]
    assert seen["group"] == "online-reference" and seen["dwa"] is dwa
    got = [(s.planner, s.seed, s.segmentation, s.gate.kind, s.prior) for s in seen["setups"]]
    assert got == [
        ("hierarchical", 0, "oracle", "always", "none"),
        ("hierarchical", 1, "oracle", "always", "none"),
        ("semantic-dwa", 0, "oracle", "always", "none"),
        ("semantic-dwa", 1, "oracle", "always", "none"),
    ]
    assert all(s.max_time_s == 50.0 for s in seen["setups"])


def test_the_share_of_the_reference_is_learned_over_reference_avoided() -> None:
    site = _site("w")
    # dwa 12 m, bound 2 m: avoidable 10 m. Learned 10 m -> 0.2; reference 4 m -> 0.8.
    learned = _rows("no-prior", site, "hierarchical", [10.0], 12.0)
    reference = _rows("online-reference", site, "hierarchical", [4.0], 12.0)
    assert learned[0].avoided == pytest.approx(0.2)
    assert reference[0].avoided == pytest.approx(0.8)
    assert online.share_of_reference(learned, reference) == pytest.approx(0.25)
    # A reference that avoids nothing gives no share.
    none = _rows("online-reference", site, "hierarchical", [12.0], 12.0)
    assert math.isnan(online.share_of_reference(learned, none))
    (line,) = online.benchmark_lines(learned, reference)
    assert "share of the online reference reached, hierarchical, w" in line
    assert "| 0.25 |" in line and "learned 0.20, reference 0.80" in line
    # In the benchmarks table, between the RMS rows and the speed row.
    table = benchmarks([], [], Provenance("c", "m"), "0", [line])
    assert table.index(line) == table.index(next(t for t in table if "lockstep speed" in t)) - 1


def test_the_planner_table_shows_the_reference_rows_with_their_avoided_share() -> None:
    site = _site("w")
    main = _rows("main", site, "hierarchical", [10.0, 8.0], 12.0)
    reference = [
        *_rows("online-reference", site, "hierarchical", [4.0], 12.0),
        *_rows("online-reference", site, "semantic-dwa", [7.0], 12.0),
    ]
    lines = planner_table(main, "w", online.table_rows(reference, "w"))
    names = [line.split("|")[1].strip() for line in lines[2:]]
    assert names[:3] == ["hierarchical", online.label("hierarchical"), online.label("semantic-dwa")]
    assert names[3].startswith("lower bound")
    ref_line = lines[3].split("|")
    assert ref_line[4].strip() == "4.0" and ref_line[5].strip() == "0.80"
    assert lines[4].split("|")[5].strip() == "0.50"  # (12 - 7) / 10
    # Another world's reference does not leak in.
    assert len(planner_table(main, "w", online.table_rows(reference, "x"))) == len(lines) - 2


@pytest.fixture(scope="module")
def oracle_models() -> Models:
    def no_network(_: Any) -> Any:
        raise AssertionError("an oracle flight never calls the network")

    gate = GateWeights.load(WEIGHTS_DIR / "gate.json")
    return Models(no_network, gate, AppConfig().camera.model())


def test_eval_flights_flies_and_prints_the_reference(tmp_path: Path, oracle_models: Models) -> None:
    folder = tmp_path / "tiny"
    save_world(generate("random", 1003, 40.0), folder)
    options = FlightsOptions(
        worlds=(str(folder),),
        planners=("dwa", "hierarchical"),
        segmentation="oracle",
        max_time_s=40.0,
    )
    rows = run_flights(options, tmp_path / "out", oracle_models, lambda _: None)
    with (tmp_path / "out" / "flights.csv").open() as f:
        flown = [(r["group"], r["planner"], r["gate"], r["prior"]) for r in csv.DictReader(f)]
    assert flown == [
        ("flights", "dwa", "learned", "site"),
        ("flights", "hierarchical", "learned", "site"),
        ("online-reference", "hierarchical", "always", "none"),
    ]
    ref = [r for r in rows if r.group == "online-reference"]
    assert ref[0].result.setup.segmentation == "oracle" and ref[0].dwa is not None
    table = (tmp_path / "out" / "flights.md").read_text()
    assert f"| {online.label('hierarchical')} | 1 |" in table
    # Switched off, or when the flights already are the reference: none flown.
    off = run_flights(
        replace(options, online_reference=False), tmp_path / "off", oracle_models, print
    )
    assert [r.group for r in off] == ["flights", "flights"]
    same = replace(options, gate=GatePolicy("always"), prior="none", planners=("hierarchical",))
    assert [r.group for r in run_flights(same, tmp_path / "same", oracle_models, print)] == [
        "flights"
    ]
    assert machine()  # the provenance helper the tables use still answers


def test_eval_all_prints_the_reference_in_both_tables_and_the_benchmarks(tmp_path: Path) -> None:
    site = _site("baxall")
    main = _rows("main", site, "hierarchical", [10.0], 12.0)
    no_prior = _rows("no-prior", site, "hierarchical", [11.0], 12.0)  # avoided 0.1
    reference = _rows("online-reference", site, "hierarchical", [7.0], 12.0)  # avoided 0.5
    f = AllFlights(main, no_prior, [], [], [], online=reference)
    md = seeded_markdown(
        f,
        AllOptions(seeds=1, random=0),
        Provenance("c", "m"),
        tmp_path / "r.md",
        tmp_path,
        [],
        [],
    )
    rows = [line for line in md if line.startswith(f"| {online.label('hierarchical')} |")]
    assert len(rows) == 2  # the site-prior table and the no-prior table of baxall
    assert all(r.split("|")[5].strip() == "0.50" for r in rows)
    (bench,) = [line for line in md if "share of the online reference reached" in line]
    assert "| 0.20 |" in bench  # 0.1 / 0.5
