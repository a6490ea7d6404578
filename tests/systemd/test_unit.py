"""systemd/companion.service: systemd accepts it, its exposure is low, the examples
it reads are valid, and scripts/install-service.sh is idempotent.

``systemd-analyze verify`` refuses a unit whose ExecStart binary does not exist.
The checked-in unit names /opt/companion/.venv/bin/companion (where
install-service.sh puts it by default), so the tests check a copy written into
tmp_path with ExecStart pointing at this checkout's ``companion``, which is
what install-service.sh itself does for another --prefix.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from companion.runtime.config import AppConfig

ROOT = Path(__file__).resolve().parents[2]
UNIT = ROOT / "systemd" / "companion.service"
ENV_FILE = ROOT / "systemd" / "companion.env"
INSTALL = ROOT / "scripts" / "install-service.sh"
INSTALLED_EXE = "/opt/companion/.venv/bin/companion"
MAX_EXPOSURE = 2.5

needs_systemd = pytest.mark.skipif(
    shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed"
)


def companion_exe() -> Path:
    """This checkout's ``companion`` entry point (beside the interpreter)."""
    exe = Path(sys.executable).parent / "companion"
    found = exe if exe.exists() else Path(shutil.which("companion") or "")
    assert found.is_file(), "the companion entry point is not installed (pip install -e .)"
    return found


def unit_text() -> str:
    return UNIT.read_text(encoding="utf-8")


def local_unit(tmp_path: Path) -> Path:
    """The unit with ExecStart pointed at a binary that exists here."""
    text = unit_text()
    assert f"ExecStart={INSTALLED_EXE} run" in text
    out = tmp_path / "companion.service"
    out.write_text(text.replace(INSTALLED_EXE, str(companion_exe())), encoding="utf-8")
    return out


def directives(text: str) -> dict[str, list[str]]:
    """KEY -> values, continuation lines joined, comments dropped."""
    joined = re.sub(r"\\\n\s*", " ", text)
    out: dict[str, list[str]] = {}
    for line in joined.splitlines():
        line = line.strip()
        if not line or line.startswith(("#", ";", "[")):
            continue
        key, _, value = line.partition("=")
        out.setdefault(key, []).append(value)
    return out


@needs_systemd
def test_systemd_analyze_verify_accepts_the_unit(tmp_path: Path) -> None:
    unit = local_unit(tmp_path)
    done = subprocess.run(
        ["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60
    )
    print(done.stdout, done.stderr)
    assert done.returncode == 0, done.stderr
    # verify also reports unrelated units of the host; none may be about ours.
    assert "companion.service" not in done.stderr, done.stderr


@needs_systemd
def test_exposure_is_at_most_2_5(tmp_path: Path) -> None:
    unit = local_unit(tmp_path)
    done = subprocess.run(
        ["systemd-analyze", "security", "--offline=yes", "--no-pager", str(unit)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    found = re.search(r"Overall exposure level for \S+: (\d+(?:\.\d+)?)", done.stdout)
    assert found is not None, done.stdout + done.stderr
    exposure = float(found.group(1))
    print(f"systemd-analyze security --offline=yes: overall exposure {exposure}")
    for line in done.stdout.splitlines():
        if line.startswith("✗"):
            print(line.rstrip())
    assert exposure <= MAX_EXPOSURE, done.stdout


def test_the_unit_says_what_the_issue_requires() -> None:
    d = directives(unit_text())
    one = {k: v[-1] for k, v in d.items()}
    assert one["Type"] == "notify" and one["NotifyAccess"] == "main"
    assert one["Restart"] == "on-failure"
    assert float(one["WatchdogSec"]) > 0
    assert one["DynamicUser"] == "yes"
    assert one["SupplementaryGroups"].split() == ["dialout", "video"]
    assert one["CapabilityBoundingSet"] == ""
    for key in (
        "ProtectHome",
        "NoNewPrivileges",
        "PrivateTmp",
        "ProtectKernelTunables",
        "ProtectKernelModules",
        "ProtectControlGroups",
        "RestrictNamespaces",
        "LockPersonality",
    ):
        assert one[key] == "yes", key
    assert one["ProtectSystem"] == "strict"
    assert one["RestrictAddressFamilies"].split() == ["AF_UNIX", "AF_INET", "AF_INET6"]
    assert "@system-service" in d["SystemCallFilter"]
    assert one["DevicePolicy"] == "closed"
    assert sorted(d["DeviceAllow"]) == sorted(
        f"/dev/{dev} rw" for dev in ("ttyAMA0", "ttyACM0", "ttyUSB0", "video0")
    )
    assert one["EnvironmentFile"] == "/etc/companion/companion.env"
    assert "--config /etc/companion/config.yaml" in one["ExecStart"]
    # One map per site, in the state directory the unit owns (StateDirectory=companion).
    assert one["StateDirectory"] == "companion"
    assert "--maps-dir /var/lib/companion/maps" in one["ExecStart"]


def test_every_variable_the_unit_uses_is_in_the_env_file() -> None:
    d = directives(unit_text())
    used = set(re.findall(r"(?<!\$)\$\{?(\w+)\}?", d["ExecStart"][0]))
    defined = {
        line.partition("=")[0]
        for line in ENV_FILE.read_text(encoding="utf-8").splitlines()
        if line and not line.startswith("#")
    }
    assert used == {
        "COMPANION_CONNECT",
        "COMPANION_CAMERA",
        "COMPANION_LOG",
        "COMPANION_EXTRA_ARGS",
    }
    assert used <= defined, used - defined


def test_the_mission_is_optional_and_no_secret_is_in_the_readable_files() -> None:
    """A service over MQTT runs without a mission (a restart must not refly one):
    --mission comes only from COMPANION_EXTRA_ARGS; passwords only in the env file."""
    exec_start = directives(unit_text())["ExecStart"][0]
    assert "--mission" not in exec_start
    config = (ROOT / "systemd" / "config.yaml").read_text(encoding="utf-8")
    assert not re.search(r"^\s*(username|password)\s*:", config, re.MULTILINE)
    assert "chmod 600" not in config
    env = ENV_FILE.read_text(encoding="utf-8")
    assert re.search(r"^#COMPANION_MQTT_PASSWORD=", env, re.MULTILINE)


def test_the_example_config_loads_and_equals_the_defaults() -> None:
    config = AppConfig.load(ROOT / "systemd" / "config.yaml")
    default = AppConfig()
    assert config.failsafe == default.failsafe
    for name in ("width_px", "height_px", "hfov_deg", "mount_pitch_deg"):
        assert getattr(config.camera, name) == pytest.approx(getattr(default.camera, name))
    assert (config.setpoint_rate_hz, config.gate, config.segmentation_backend) == (
        default.setpoint_rate_hz,
        default.gate,
        default.segmentation_backend,
    )


def test_the_previous_flight_log_is_kept_at_start(tmp_path: Path) -> None:
    """ExecStartPre, run the way systemd runs it ($$ -> $, %% -> %)."""
    pre = directives(unit_text())["ExecStartPre"][0]
    argv = shlex.split(pre.removeprefix("-").replace("%%", "%").replace("$$", "$"))
    assert argv[:2] == ["/bin/sh", "-c"]
    log = tmp_path / "flight.mcap"
    env = {**os.environ, "COMPANION_LOG": str(log)}
    subprocess.run(argv, env=env, check=True, timeout=10)  # no log yet: nothing to do
    log.write_bytes(b"old flight")
    os.utime(log, (1_700_000_000, 1_700_000_000))
    subprocess.run(argv, env=env, check=True, timeout=10)
    kept = sorted(p.name for p in tmp_path.iterdir())
    assert not log.exists() and len(kept) == 1, kept
    assert re.fullmatch(r"flight-2023111\dT\d{6}\.mcap", kept[0]), kept
    assert (tmp_path / kept[0]).read_bytes() == b"old flight"


def test_install_script_is_idempotent_and_starts_nothing(tmp_path: Path) -> None:
    stage = tmp_path / "stage"
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    calls = tmp_path / "systemctl.calls"
    # A systemctl that records its calls: installing must never start anything.
    fake = bin_dir / "systemctl"
    fake.write_text(f'#!/bin/sh\necho "$@" >> {calls}\n', encoding="utf-8")
    fake.chmod(0o755)
    env = {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}"}
    prefix = companion_exe().parent.parent.parent  # <prefix>/.venv/bin/companion
    if str(prefix).startswith(("/home/", "/root")):
        pytest.skip(f"checkout {prefix} is under /home or /root, which the script refuses")
    cmd = ["bash", str(INSTALL), "--prefix", str(prefix), "--destdir", str(stage)]
    first = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=30)
    assert first.returncode == 0, first.stderr
    unit = stage / "etc/systemd/system/companion.service"
    config = stage / "etc/companion/config.yaml"
    env_file = stage / "etc/companion/companion.env"
    assert f"ExecStart={prefix}/.venv/bin/companion run" in unit.read_text(encoding="utf-8")
    assert config.read_text(encoding="utf-8") == (ROOT / "systemd/config.yaml").read_text(
        encoding="utf-8"
    )
    assert env_file.stat().st_mode & 0o777 == 0o600  # may hold the broker password
    assert config.stat().st_mode & 0o777 == 0o644  # the transient user reads it
    config.write_text("gate: always\n", encoding="utf-8")  # the operator's own settings
    second = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=30)
    assert second.returncode == 0, second.stderr
    assert "unchanged" in second.stdout and "kept" in second.stdout
    assert config.read_text(encoding="utf-8") == "gate: always\n"
    assert not calls.exists(), calls.read_text(encoding="utf-8")


def test_install_script_refuses_a_checkout_under_home(tmp_path: Path) -> None:
    done = subprocess.run(
        ["bash", str(INSTALL), "--prefix", "/home/pilot/companion", "--destdir", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert done.returncode == 1 and "ProtectHome" in done.stderr
