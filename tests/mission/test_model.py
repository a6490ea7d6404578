from pathlib import Path

import pytest

from mission import Mission, MissionError, load_mission, parse_mission
from mission.cli import main as mission_main

EXAMPLES = Path(__file__).resolve().parents[2] / "mission" / "examples"


def test_examples_are_valid():
    files = sorted(EXAMPLES.glob("*.yaml"))
    assert files
    for path in files:
        m = load_mission(path)
        assert isinstance(m, Mission) and m.targets[-1] == m.goal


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
