from pathlib import Path

import pytest
import yaml

from mission import Mission, MissionError, load_mission, parse_mission
from mission.cli import main as mission_main

EXAMPLES = Path(__file__).resolve().parents[2] / "mission" / "examples"


def _pair(point, frame):
    """A point as YAML wrote it ([a, b] or a mapping), as two floats."""
    keys = ("lat_deg", "lon_deg") if frame == "global" else ("north_m", "east_m")
    values = point if isinstance(point, list) else [point[k] for k in keys]
    return tuple(float(v) for v in values)


def _flown(mission):
    if mission.frame == "global":
        return [(t.lat_deg, t.lon_deg) for t in mission.targets]
    return [(t.north_m, t.east_m) for t in mission.targets]


def test_examples_fly_their_waypoints_in_order_then_the_goal():
    """The targets against PyYAML's own reading of each file (not the package's reader)."""
    files = sorted(EXAMPLES.glob("*.yaml"))
    assert files
    for path in files:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
        frame = raw.get("frame", "local_ned")
        written = [_pair(p, frame) for p in raw.get("waypoints", [])] + [_pair(raw["goal"], frame)]
        m = load_mission(path)
        assert isinstance(m, Mission)
        assert _flown(m) == written, path.name
    # One example has several waypoints, so that their order is tested too.
    assert max(len(load_mission(p).waypoints) for p in files) >= 2


def test_targets_are_the_waypoints_then_the_goal():
    m = parse_mission("name: x\nwaypoints: [[1, 2], {north_m: 3, east_m: 4}]\ngoal: [5, 6]\n")
    assert _flown(m) == [(1.0, 2.0), (3.0, 4.0), (5.0, 6.0)]
    assert _flown(parse_mission("name: x\ngoal: [5, 6]\n")) == [(5.0, 6.0)]


def test_minimal_mission_defaults():
    m = parse_mission("name: x\ngoal: [10, 20]\n")
    assert (m.goal.north_m, m.goal.east_m) == (10.0, 20.0)
    assert m.planner == "semantic-dwa" and m.altitude_m == 20.0


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("goal: [1, 2]", "name"),
        ("name: x", "goal"),
        ("name: x\ngoal: [1, 2]\naltitude_m: 500", "altitude_m"),
        ("name: x\ngoal: [1, 2]\nplanner: rrt", "planner"),
        ("name: x\ngoal: {north_m: 1}", "goal.east_m"),
        ("name: x\ngoal: [1, 2]\nspeed: 3", "speed"),
        ("name: x\ngoal: [500, 2]\ngeofence: {polygon: [[0,0],[0,100],[100,100],[100,0]]}", "goal"),
        ("name: x\ngoal: [50, 50]\nno_fly: [[[40,40],[40,60],[60,60],[60,40]]]", "goal"),
        ("name: x\ngoal: [1, 2]\ncruise_m_s: .nan", "cruise_m_s"),
        ("[unclosed", "<document>"),
    ],
)
def test_invalid_missions_name_the_field(text, field):
    with pytest.raises(MissionError) as info:
        parse_mission(text)
    assert info.value.field == field


def test_cli_reports_bad_files(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\n")
    assert mission_main(["validate", str(bad)]) == 1
    assert "goal" in capsys.readouterr().err
    good = tmp_path / "good.yaml"
    good.write_text("name: y\ngoal: [3, 4]\n")
    assert mission_main(["validate", str(good)]) == 0
    assert "5 m of legs" in capsys.readouterr().out


def test_load_mission_takes_a_string_path_and_names_an_unreadable_file(tmp_path: Path) -> None:
    path = tmp_path / "m.yaml"
    path.write_text("name: m\naltitude_m: 10\ncruise_m_s: 3\ngoal: [5, 5]\n")
    assert load_mission(str(path)).name == "m"
    with pytest.raises(MissionError) as err:
        load_mission(str(tmp_path / "missing.yaml"))
    assert err.value.field == "file"
    assert "missing.yaml" in err.value.reason


def test_cli_prints_every_error_with_its_path(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\ngoal: [1, true]\naltitude_m: '20'\ncruise_ms: 3\n")
    assert mission_main(["validate", str(bad)]) == 1
    err = capsys.readouterr().err
    assert f"{bad}: INVALID: 3 error(s)" in err
    for line in (
        "  goal[1]: Input should be a valid number",
        "  altitude_m: Input should be a valid number",
        "  cruise_ms: unknown key",
    ):
        assert line in err.splitlines()


@pytest.mark.parametrize("name", ["north-field", "Site_2", "a", "x.y-z", "9" * 64])
def test_a_site_name_is_taken_as_written(name: str) -> None:
    m = parse_mission(f"name: m\ngoal: [1, 2]\nsite_map: '{name}'\n")
    assert m.site_map == name and m.site == name


@pytest.mark.parametrize(
    "name",
    ["../etc/passwd", "a/b", "/var/lib/x", ".hidden", "", "a\\b", "-x", "a b", "9" * 65, "..", "é"],
)
def test_a_site_map_that_could_name_another_file_is_refused(name: str) -> None:
    with pytest.raises(MissionError) as info:
        parse_mission(f"name: m\ngoal: [1, 2]\nsite_map: '{name}'\n")
    assert info.value.field == "site_map"


def test_without_a_site_map_the_site_is_the_missions_name_made_a_site_name() -> None:
    from mission.model import SITE_NAME_PATTERN, site_key

    m = parse_mission("name: 'North Field / east'\ngoal: [1, 2]\n")
    assert m.site_map is None and m.site == "north-field-east"
    assert site_key("../../etc") == "etc" and site_key("///") == "site"
    assert site_key("x" * 100) == "x" * 64
    import re

    for text in ("../../etc", "///", "A..b", "é-ü", "-a-", "x" * 100):
        assert re.match(SITE_NAME_PATTERN, site_key(text)), text
