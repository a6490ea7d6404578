"""The payload path of mission.model: every invalid document refused with its path."""

from __future__ import annotations

import hashlib
import json
import math
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from mission.model import (
    MAX_MISSION_BYTES,
    FieldError,
    Geofence,
    Mission,
    MissionError,
    MissionRejected,
    PointGeo,
    PointNE,
    load_mission,
    mission_digest,
    parse_mission,
    parse_mission_payload,
    point_in_polygon,
)
from tests.mission import invalid_cases
from tests.mission.invalid_cases import INVALID_CASES, VALID_DOCUMENT, as_json, as_yaml

EXAMPLES = Path(__file__).resolve().parents[2] / "mission" / "examples"


def rejection(payload: bytes, **kw: Any) -> MissionRejected:
    with pytest.raises(MissionRejected) as info:
        parse_mission_payload(payload, **kw)
    return info.value


@pytest.mark.parametrize(
    ("payload", "path"),
    [pytest.param(p, path, id=name) for name, p, path in INVALID_CASES],
)
def test_every_invalid_case_is_rejected_with_its_path(payload: bytes, path: str) -> None:
    err = rejection(payload)
    assert err.errors[0].path == path, err.errors
    assert (err.field, err.reason) == (err.errors[0].path, err.errors[0].reason)
    assert all(isinstance(e, FieldError) and e.reason for e in err.errors)


def test_the_corpus_is_large_its_base_valid_and_its_limit_the_models() -> None:
    assert len(INVALID_CASES) >= 20
    assert len({name for name, _, _ in INVALID_CASES}) == len(INVALID_CASES)
    assert invalid_cases.MAX_MISSION_BYTES == MAX_MISSION_BYTES
    m = parse_mission_payload(as_yaml(VALID_DOCUMENT))
    assert m.planner == "hierarchical" and len(m.waypoints) == 3


def test_several_problems_are_reported_at_once() -> None:
    doc = {
        **VALID_DOCUMENT,
        "altitude_m": "high",
        "cruise_m_s": math.nan,
        "cruise_ms": 3,
        "waypoints": [[1.0, 2.0], [3.0, True]],
        "cost_overrides": {"watr": 0.5},
    }
    paths = [e.path for e in rejection(as_yaml(doc)).errors]
    assert paths == [
        "altitude_m",
        "cruise_m_s",
        "cost_overrides.watr",
        "waypoints[1][1]",
        "cruise_ms",
    ]


def test_every_cross_field_problem_is_reported() -> None:
    doc = {
        **VALID_DOCUMENT,
        "altitude_m": 80.0,  # above the 60 m ceiling
        "waypoints": [[35.0, 45.0], [120.0, 0.0]],  # in the no-fly zone; outside the fence
        "goal": [-50.0, 0.0],  # outside the fence
    }
    errors = rejection(as_yaml(doc)).errors
    assert errors == (
        FieldError("altitude_m", "above geofence.max_altitude_m"),
        FieldError("waypoints[1]", "outside the geofence"),
        FieldError("goal", "outside the geofence"),
        FieldError("waypoints[0]", "inside no_fly[0]"),
    )


def test_a_yaml_bomb_is_refused_at_its_first_anchor_without_expanding() -> None:
    # 9 levels of 9 references: about 387 million "lol"s if expanded.
    bomb = dict((n, p) for n, p, _ in INVALID_CASES)["billion-laughs"]
    start = time.perf_counter()
    err = rejection(bomb)
    elapsed_s = time.perf_counter() - start
    assert err.errors == (FieldError("<document>", "line 1: anchors are not accepted"),)
    assert elapsed_s < 0.05, elapsed_s


def test_an_alias_without_anchor_is_refused_too() -> None:
    # PyYAML's own loader fails on an undefined alias; ours refuses every alias first.
    assert rejection(b"name: x\ngoal: *g\n").reason == "line 2: aliases are not accepted"


def test_non_utf8_names_the_byte_offset() -> None:
    payload = "name: café\n".encode("latin-1") + b"goal: [1, 2]\n"
    assert rejection(payload).errors == (FieldError("<document>", "not UTF-8 (byte offset 9)"),)


def test_size_is_checked_before_parsing() -> None:
    # Invalid YAML, non-UTF-8 and over the limit: the size is what is reported.
    payload = b"\xff[[[" + b"x" * 100
    err = rejection(payload, max_bytes=64)
    assert err.errors == (FieldError("<document>", "104 bytes, more than the 64 accepted"),)
    ok = as_yaml({"name": "x", "goal": [1.0, 2.0]})
    assert parse_mission_payload(ok, max_bytes=len(ok)).name == "x"
    assert rejection(ok, max_bytes=len(ok) - 1).field == "<document>"


def test_a_yaml_error_names_the_line() -> None:
    assert rejection(b"name: x\ngoal: [1, 2\n").reason.startswith("not valid YAML at line 3")


def test_json_and_yaml_of_the_same_mission_are_equal_and_share_the_digest() -> None:
    from_yaml = parse_mission_payload(as_yaml(VALID_DOCUMENT))
    from_json = parse_mission_payload(as_json(VALID_DOCUMENT))
    assert from_yaml == from_json
    assert mission_digest(from_yaml) == mission_digest(from_json)


def test_key_order_point_form_and_written_defaults_do_not_change_the_digest() -> None:
    base = mission_digest(parse_mission_payload(as_yaml(VALID_DOCUMENT)))
    reordered = dict(reversed(list(VALID_DOCUMENT.items())))
    reordered["geofence"] = dict(reversed(list(VALID_DOCUMENT["geofence"].items())))
    assert mission_digest(parse_mission_payload(as_json(reordered))) == base
    as_mappings = {**VALID_DOCUMENT, "goal": {"east_m": 60, "north_m": 60}}
    assert mission_digest(parse_mission_payload(as_yaml(as_mappings))) == base
    explicit = {**VALID_DOCUMENT, "id": "corpus", "frame": "local_ned", "replace": False}
    assert mission_digest(parse_mission_payload(as_yaml(explicit))) == base


def test_replace_is_read_but_left_out_of_the_digest() -> None:
    plain = parse_mission_payload(as_yaml(VALID_DOCUMENT))
    replacing = parse_mission_payload(as_yaml({**VALID_DOCUMENT, "replace": True}))
    assert replacing.replace and not plain.replace
    assert mission_digest(replacing) == mission_digest(plain)
    assert replacing != plain and len({plain, parse_mission_payload(as_json(VALID_DOCUMENT))}) == 1


@pytest.mark.parametrize(
    ("key", "value"),
    [("altitude_m", 21.0), ("goal", [60.0, 61.0]), ("id", "other"), ("cost_overrides", {})],
)
def test_any_content_change_changes_the_digest(key: str, value: Any) -> None:
    base = mission_digest(parse_mission_payload(as_yaml(VALID_DOCUMENT)))
    changed = parse_mission_payload(as_yaml({**VALID_DOCUMENT, key: value}))
    assert mission_digest(changed) != base


# Every field set (none left to a default), and the canonical JSON of it written out
# by hand: keys sorted at every level, no spaces, numbers as floats, points as
# {east_m, north_m}, ``replace`` left out.
EVERY_FIELD = b"""
name: hand
id: hand-1
frame: local_ned
altitude_m: 20
cruise_m_s: 3
planner: dwa
planner_weights: {progress: 1, heading: 2, clearance: 3, speed: 4, exposure: 5,
                  discount_per_s: 0.5}
cost_profile: baxall
cost_overrides: {water: 0.5}
goal: [10, 20]
waypoints: [[5, 0]]
geofence: {polygon: [[-50, -50], [-50, 50], [50, 50], [50, -50]], max_altitude_m: 60}
no_fly: [[[30, 30], [30, 40], [40, 40], [40, 30]]]
goal_tolerance_m: 2
end_action: hold
failsafe: {low_battery_pct: 30, camera_end_after_s: 12, link_wait_s: 20,
           no_admissible_hold_s: 6, low_battery_action: land, link_lost_action: rtl}
site_map: north-field.2
replace: true
"""
EVERY_FIELD_CANONICAL = (
    '{"altitude_m":20.0,"cost_overrides":{"water":0.5},"cost_profile":"baxall",'
    '"cruise_m_s":3.0,"end_action":"hold","failsafe":{"camera_end_after_s":12.0,'
    '"link_lost_action":"rtl","link_wait_s":20.0,"low_battery_action":"land",'
    '"low_battery_pct":30.0,"no_admissible_hold_s":6.0},"frame":"local_ned",'
    '"geofence":{"max_altitude_m":60.0,"polygon":[{"east_m":-50.0,"north_m":-50.0},'
    '{"east_m":50.0,"north_m":-50.0},{"east_m":50.0,"north_m":50.0},'
    '{"east_m":-50.0,"north_m":50.0}]},"goal":{"east_m":20.0,"north_m":10.0},'
    '"goal_tolerance_m":2.0,"id":"hand-1","name":"hand","no_fly":[[{"east_m":30.0,'
    '"north_m":30.0},{"east_m":40.0,"north_m":30.0},{"east_m":40.0,"north_m":40.0},'
    '{"east_m":30.0,"north_m":40.0}]],"planner":"dwa","planner_weights":{"clearance":3.0,'
    '"discount_per_s":0.5,"exposure":5.0,"heading":2.0,"progress":1.0,"speed":4.0,"view":null},'
    '"site_map":"north-field.2","waypoints":[{"east_m":0.0,"north_m":5.0}]}'
)


def test_the_digest_is_the_sha256_of_the_hand_written_canonical_json() -> None:
    expected = hashlib.sha256(EVERY_FIELD_CANONICAL.encode("ascii")).hexdigest()
    assert mission_digest(parse_mission_payload(EVERY_FIELD)) == expected


def test_yaml_flow_mapping_is_yaml_not_json() -> None:
    m = parse_mission_payload(b"{name: flow, goal: [1, 2]}")
    assert (m.name, m.goal.north_m) == ("flow", 1.0)


def test_implicit_timestamps_and_yaml_booleans() -> None:
    m = parse_mission_payload(b"name: 2024-05-01\ngoal: [1, 2]\nreplace: yes\n")
    assert m.name == "2024-05-01"  # text, as JSON would have it; not a date
    assert m.replace is True  # YAML 1.1's yes is a boolean
    assert parse_mission_payload(b"name: !!str 12\ngoal: [1, 2]\n").name == "12"


def test_parse_mission_and_load_mission_take_the_same_path(tmp_path: Path) -> None:
    with pytest.raises(MissionRejected) as info:
        parse_mission("name: &a x\ngoal: [1, 2]\n")
    assert info.value.field == "<document>"
    bomb = tmp_path / "bomb.yaml"
    bomb.write_bytes(dict((n, p) for n, p, _ in INVALID_CASES)["billion-laughs"])
    with pytest.raises(MissionRejected) as info:
        load_mission(bomb)
    assert info.value.reason == "line 1: anchors are not accepted"
    big = tmp_path / "big.yaml"
    big.write_bytes(b"name: x\ngoal: [1, 2]\n" + b"#" * (2 * MAX_MISSION_BYTES))
    with pytest.raises(MissionRejected) as info:
        load_mission(big)
    assert "more than the" in info.value.reason
    with pytest.raises(MissionError) as missing:
        load_mission(tmp_path / "none.yaml")
    assert missing.value.field == "file"


def test_the_message_lists_every_error() -> None:
    err = rejection(b"name: x\ngoal: [1, 2]\naltitude_m: 1\ncruise_m_s: 99\n")
    assert str(err) == (
        "altitude_m: Input should be greater than or equal to 2; "
        "cruise_m_s: Input should be less than or equal to 15"
    )


_json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=12,
)


@settings(max_examples=200, deadline=None)
@given(
    key=st.sampled_from([*VALID_DOCUMENT, "frame", "replace", "id", "extra"]), value=_json_values
)
def test_any_value_anywhere_is_accepted_or_rejected_with_paths(key: str, value: Any) -> None:
    doc = {**VALID_DOCUMENT, key: value}
    for payload in (as_json(doc), yaml.safe_dump(doc).encode()):
        try:
            parse_mission_payload(payload)
        except MissionRejected as exc:
            assert exc.errors
            for e in exc.errors:
                # A problem is at the changed key, or one it causes (a target now
                # outside a changed fence), or of the document as a whole.
                assert e.path and e.reason
                assert e.path == "<document>" or e.path.split(".")[0].split("[")[0] in doc


def test_models_are_frozen_and_keep_the_callers_constructors() -> None:
    p = PointNE(3.0, 4.0)
    assert (p.north_m, p.east_m) == (3.0, 4.0) == (PointNE(north_m=3, east_m=4).north_m, 4.0)
    with pytest.raises(ValidationError):
        p.north_m = 5.0  # type: ignore[misc]
    with pytest.raises(ValidationError):
        PointNE("3", 4.0)
    fence = Geofence((PointNE(0, 0), PointNE(0, 10), PointNE(10, 10)), 50.0)
    m = Mission(name="direct", goal=PointNE(4.0, 5.0), geofence=fence)
    assert m.targets == (PointNE(4.0, 5.0),) and m.mission_id == "direct"
    with pytest.raises(ValidationError) as info:  # the cross-field rules hold here too
        Mission(name="direct", goal=PointNE(50.0, 4.0), geofence=fence)
    assert "goal: outside the geofence" in str(info.value)


# ------------------------------------------------------------------ global frame


def _home_of_the_baxall_demo() -> tuple[float, float]:
    from companion.core.geodesy import ned_to_geodetic

    world = yaml.safe_load((EXAMPLES.parents[1] / "sitl_mock/worlds/baxall/world.yaml").read_text())
    lat, lon, _ = ned_to_geodetic(
        10.0, 10.0, 0.0, world["origin"]["lat_deg"], world["origin"]["lon_deg"], 0.0
    )
    return lat, lon


def test_the_global_example_placed_at_the_demo_home_is_the_local_one() -> None:
    glob = load_mission(EXAMPLES / "baxall-crossing-global.yaml")
    local = load_mission(EXAMPLES / "baxall-crossing.yaml")
    assert glob.frame == "global" and isinstance(glob.goal, PointGeo)
    placed = glob.to_local(*_home_of_the_baxall_demo())
    assert placed.frame == "local_ned" and placed.to_local(0.0, 0.0) is placed
    assert local.geofence is not None and placed.geofence is not None
    pairs = [
        (placed.goal, local.goal),
        *zip(placed.geofence.polygon, local.geofence.polygon, strict=True),
        *zip(placed.no_fly[0], local.no_fly[0], strict=True),
    ]
    for a, b in pairs:
        assert math.hypot(a.north_m - b.north_m, a.east_m - b.east_m) < 0.02
    assert placed.altitude_m == local.altitude_m and placed.cost_profile == local.cost_profile


def test_a_global_point_has_no_metres_until_placed() -> None:
    glob = load_mission(EXAMPLES / "baxall-crossing-global.yaml")
    with pytest.raises(MissionError) as info:
        _ = glob.goal.north_m
    assert info.value.field == "frame"


def test_to_local_refuses_a_bad_origin_and_points_too_far_away() -> None:
    glob = parse_mission("name: g\nframe: global\ngoal: [1.0, 103.9]\n")
    with pytest.raises(MissionRejected) as info:
        glob.to_local(math.nan, 0.0)
    assert info.value.field == "origin_lat_deg"
    with pytest.raises(MissionRejected) as info:
        glob.to_local(1.0, 103.0)  # 100 km west of the goal
    assert info.value.field == "goal.east_m"
    near = glob.to_local(1.0, 103.9)
    assert abs(near.goal.north_m) < 1e-6 and abs(near.goal.east_m) < 1e-6


def test_a_global_fence_is_checked_in_metres() -> None:
    base = "name: g\nframe: global\n"
    fence = (
        "geofence: {polygon: [[1.0, 103.0], [1.0, 103.001], [1.001, 103.001], [1.001, 103.0]]}\n"
    )
    assert parse_mission(base + "goal: [1.0005, 103.0005]\n" + fence).frame == "global"
    with pytest.raises(MissionRejected) as info:
        parse_mission(base + "goal: [1.002, 103.0005]\n" + fence)
    assert info.value.errors == (FieldError("goal", "outside the geofence"),)
    # Collinear in degrees is collinear in metres (the flat-earth map is affine).
    line = "geofence: {polygon: [[1.0, 103.0], [1.0005, 103.0005], [1.001, 103.001]]}\n"
    with pytest.raises(MissionRejected) as info:
        parse_mission(base + "goal: [1.0005, 103.0]\n" + line)
    assert info.value.field == "geofence.polygon"


def test_a_mixed_frame_mission_built_directly_is_refused() -> None:
    with pytest.raises(ValidationError) as info:
        Mission(name="m", frame="global", goal=PointNE(1.0, 2.0))
    assert "goal: not a global point" in str(info.value)


def test_json_payload_with_every_field() -> None:
    doc = json.loads(as_json(VALID_DOCUMENT))
    m = parse_mission_payload(json.dumps(doc, indent=2).encode())
    assert m.cost_overrides == {"grass": 0.05, "water": 1.0}
    assert m.failsafe.overrides() == {"low_battery_pct": 25.0, "no_admissible_hold_s": 5.0}
    assert m.planner_weights.critic_overrides() == {"heading": 2.0, "exposure": 60.0}
    with pytest.raises(TypeError):
        m.cost_overrides["water"] = 0.0  # type: ignore[index]


_coord = st.floats(-100.0, 100.0, allow_nan=False).map(lambda x: round(x, 1))


@settings(max_examples=300, deadline=None)
@given(
    fence=st.lists(st.tuples(_coord, _coord), min_size=3, max_size=7),
    goal=st.tuples(_coord, _coord),
)
def test_the_fence_rule_is_point_in_polygon(
    fence: list[tuple[float, float]], goal: tuple[float, float]
) -> None:
    doc = {"name": "p", "goal": list(goal), "geofence": {"polygon": [list(p) for p in fence]}}
    polygon = tuple(PointNE(*p) for p in fence)
    try:
        parse_mission_payload(as_json(doc))
    except MissionRejected as exc:
        if exc.field == "geofence.polygon":  # zero area: no rule to compare
            return
        assert exc.errors == (FieldError("goal", "outside the geofence"),)
        assert not point_in_polygon(PointNE(*goal), polygon)
    else:
        assert point_in_polygon(PointNE(*goal), polygon)
