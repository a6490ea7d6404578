"""The ``mission`` console command (pyproject's ``[project.scripts]``) is the whole
command: the document commands and the operator's over MQTT, with ``python -m
mission`` keeping the document commands alone (the mission package is a leaf)."""

from __future__ import annotations

import importlib
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]
EVERY_COMMAND = {
    "validate", "schema", "upload", "start", "abort", "pause", "resume", "rtl", "land",
    "status", "watch",
}  # fmt: skip


def test_the_mission_console_command_has_every_command(capsys: pytest.CaptureFixture[str]) -> None:
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    module, _, name = scripts["mission"].partition(":")
    main = getattr(importlib.import_module(module), name)
    for command in sorted(EVERY_COMMAND):
        with pytest.raises(SystemExit) as done:
            main([command, "--help"])
        assert done.value.code == 0, command
    assert main(["validate", str(ROOT / "mission" / "examples" / "demo-square.yaml")]) == 0
    assert "demo-square.yaml: OK" in capsys.readouterr().out


def test_python_m_mission_validates_without_the_mqtt_code() -> None:
    probe = (
        "import sys, runpy\n"
        "sys.argv = ['mission', 'validate', sys.argv[1]]\n"
        "try:\n"
        "    runpy.run_module('mission', run_name='__main__')\n"
        "except SystemExit as e:\n"
        "    assert e.code == 0, e.code\n"
        "loaded = sorted(m for m in sys.modules if m.startswith('companion.'))\n"
        "assert all(m.startswith(('companion.core', 'companion.errors')) for m in loaded), loaded\n"
        "assert 'aiomqtt' not in sys.modules\n"
    )
    example = ROOT / "mission" / "examples" / "demo-square.yaml"
    done = subprocess.run(
        [sys.executable, "-c", probe, str(example)], capture_output=True, text=True, cwd=ROOT
    )
    assert done.returncode == 0, done.stderr
    assert "demo-square.yaml: OK" in done.stdout
