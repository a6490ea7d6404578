"""The locked install: the lock matches pyproject.toml, and a drift is caught.

``scripts/check_lock.py`` runs first in ``scripts/setup.sh`` (so in CI): these
tests run it on copies of the checkout's lock inputs, changed one at a time.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[2]
CHECK = ROOT / "scripts" / "check_lock.py"


@pytest.fixture
def checkout(tmp_path: Path) -> Path:
    """A copy of what the lock check reads: pyproject, requirements/, lock.sh."""
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    shutil.copytree(ROOT / "requirements", tmp_path / "requirements")
    (tmp_path / "scripts").mkdir()
    shutil.copy(ROOT / "scripts" / "lock.sh", tmp_path / "scripts" / "lock.sh")
    return tmp_path


def run_check(root: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(CHECK), "--root", str(root)],
        capture_output=True,
        text=True,
        check=False,
    )


def test_the_committed_lock_matches_its_inputs(checkout: Path) -> None:
    result = run_check(checkout)
    assert result.returncode == 0, result.stderr


def test_a_new_dependency_without_a_refreshed_lock_fails_naming_the_command(
    checkout: Path,
) -> None:
    pyproject = checkout / "pyproject.toml"
    text = pyproject.read_text()
    pyproject.write_text(
        text.replace("dependencies = [\n", 'dependencies = [\n    "requests>=2",\n', 1)
    )
    result = run_check(checkout)
    assert result.returncode == 1
    assert "pyproject.toml [project] dependencies changed" in result.stderr
    assert "'requests>=2' (pyproject.toml) is not in requirements/dev.txt" in result.stderr
    assert "bash scripts/lock.sh" in result.stderr


def test_a_changed_version_range_fails(checkout: Path) -> None:
    pyproject = checkout / "pyproject.toml"
    text = pyproject.read_text()
    assert '"pytest>=8"' in text
    pyproject.write_text(text.replace('"pytest>=8"', '"pytest>=8,<9"'))
    result = run_check(checkout)
    assert result.returncode == 1
    assert "optional-dependencies changed" in result.stderr


def test_a_changed_torch_build_fails(checkout: Path) -> None:
    torch_in = checkout / "requirements" / "torch.in"
    torch_in.write_text(torch_in.read_text().replace("2.13.0+cpu", "2.14.1"))
    result = run_check(checkout)
    assert result.returncode == 1
    assert "requirements/torch.in changed" in result.stderr


def test_tool_settings_are_not_lock_inputs(checkout: Path) -> None:
    pyproject = checkout / "pyproject.toml"
    pyproject.write_text(pyproject.read_text().replace("line-length = 100", "line-length = 99"))
    assert run_check(checkout).returncode == 0


def test_a_missing_lock_file_fails(checkout: Path) -> None:
    (checkout / "requirements" / "gcs.txt").unlink()
    result = run_check(checkout)
    assert result.returncode == 1
    assert "requirements/gcs.txt missing" in result.stderr


def _pins(lock: Path) -> dict[str, Version]:
    pins: dict[str, Version] = {}
    for line in lock.read_text().splitlines():
        if "==" in line and not line.startswith((" ", "#")):
            name, _, version = line.split(" ")[0].partition("==")
            pins[canonicalize_name(name)] = Version(version)
    return pins


@pytest.mark.parametrize("lock_name", ["product.txt", "dev.txt"])
def test_every_requirement_of_pyproject_is_satisfied_by_the_lock(lock_name: str) -> None:
    # Read with `packaging`, independently of check_lock.py's own parsing.
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    wanted = [Requirement(s) for s in project["dependencies"]]
    if lock_name == "dev.txt":
        wanted += [Requirement(s) for s in project["optional-dependencies"]["dev"]]
    pins = _pins(ROOT / "requirements" / lock_name)
    for req in wanted:
        name = canonicalize_name(req.name)
        assert name in pins, f"{req} not locked in {lock_name}"
        assert req.specifier.contains(pins[name], prereleases=True), (
            f"{lock_name} pins {name}=={pins[name]}, outside {req}"
        )


def test_the_installed_environment_is_the_lock() -> None:
    # What scripts/setup.sh installed: every locked package at its locked version.
    from importlib.metadata import distributions

    installed = {canonicalize_name(d.metadata["Name"]): Version(d.version) for d in distributions()}
    pins = _pins(ROOT / "requirements" / "dev.txt")
    wrong = {n: (v, installed.get(n)) for n, v in pins.items() if installed.get(n) != v}
    assert not wrong, f"installed differs from requirements/dev.txt: {wrong}"


def test_product_and_dev_locks_agree_on_shared_packages() -> None:
    product = _pins(ROOT / "requirements" / "product.txt")
    dev = _pins(ROOT / "requirements" / "dev.txt")
    differ = {n: (v, dev.get(n)) for n, v in product.items() if dev.get(n) != v}
    assert not differ, f"the dev lock moved product packages: {differ}"
