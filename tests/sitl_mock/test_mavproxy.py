"""MAVProxy, a real ground station, connects to the mock and lists its parameters.

MAVProxy lives in its own virtual environment (it pulls in opencv-python,
matplotlib and wx, which must not enter the project's). ``.ci/run`` creates it
at ``.venv-gcs``; ``MAVPROXY`` overrides the path. Outside CI the test is
skipped when MAVProxy is missing; in CI a missing MAVProxy is a failure.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import threading
from pathlib import Path

import pytest

from sitl_mock import Flavour, LinkSpec, VehicleConfig, VehicleThread
from sitl_mock.params import specs_for

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]


def mavproxy_path() -> str | None:
    candidates = [
        os.environ.get("MAVPROXY"),
        str(ROOT / ".venv-gcs/bin/mavproxy.py"),
        shutil.which("mavproxy.py"),
    ]
    for candidate in candidates:
        if candidate and Path(candidate).exists():
            return candidate
    return None


@pytest.mark.parametrize(
    ("flavour", "override"),
    [("ardupilot", ("GUID_TIMEOUT", 2.5)), ("px4", ("COM_OBL_RC_ACT", 4.0))],
)
def test_mavproxy_lists_parameters(tmp_path: Path, flavour: str, override: tuple[str, float]):
    exe = mavproxy_path()
    if exe is None:
        if os.environ.get("CI"):
            pytest.fail("MAVProxy is not installed: .ci/run should have created .venv-gcs")
        pytest.skip("MAVProxy not installed (set MAVPROXY or run .ci/run once)")
    name, value = override
    cfg = VehicleConfig(
        flavour=Flavour(flavour),
        links=(LinkSpec("tcpin", "127.0.0.1", 0),),
        param_overrides={name: value},
    )
    with VehicleThread(cfg) as thread:
        port = thread.vehicle.bound_ports[0]
        proc = subprocess.Popen(
            [
                exe,
                f"--master=tcp:127.0.0.1:{port}",
                "--non-interactive",
                f"--state-basedir={tmp_path}",
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=tmp_path,
            env={**os.environ, "MPLBACKEND": "Agg"},
        )
        lines: list[str] = []
        done = threading.Event()

        def read() -> None:
            assert proc.stdout is not None
            for line in proc.stdout:
                lines.append(line.rstrip())
                if line.startswith("Saved") and "parameters" in line:
                    done.set()

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        try:
            assert done.wait(60.0), "MAVProxy did not finish fetching parameters:\n" + "\n".join(
                lines[-30:]
            )
        finally:
            assert proc.stdin is not None
            proc.stdin.write("exit\n")
            proc.stdin.flush()
            try:
                proc.wait(15.0)
            except subprocess.TimeoutExpired:
                proc.kill()
        expected = [spec.name for spec in specs_for(Flavour(flavour), links=len(cfg.links))]
        assert f"Received {len(expected)} parameters" in lines
        assert any("online system 1" in line for line in lines)
        saved = {}
        for row in (tmp_path / "mav.parm").read_text().splitlines():
            key, _, val = row.partition(" ")
            saved[key] = float(val)
        assert sorted(saved) == sorted(expected)
        assert saved[name] == pytest.approx(value)
