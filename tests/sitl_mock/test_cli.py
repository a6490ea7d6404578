"""``sitl-mock run`` as a process: several links, clean exit on SIGINT and SIGTERM."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest
from pymavlink import mavutil

from sitl_mock.testing import free_udp_port

pytestmark = [pytest.mark.integration]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_run_serves_two_links_and_exits_cleanly(sig: signal.Signals) -> None:
    udp_port = free_udp_port()
    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{udp_port}")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sitl_mock",
            "run",
            "--flavour",
            "ardupilot",
            "--link",
            "tcpin:127.0.0.1:0",
            "--link",
            f"udpout:127.0.0.1:{udp_port}",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        ready = proc.stdout.readline()
        assert "ready" in ready, ready
        tcp_port = int(ready.split("(port ")[1].split(")")[0])
        gcs = mavutil.mavlink_connection(f"tcp:127.0.0.1:{tcp_port}")
        hb_tcp = gcs.wait_heartbeat(timeout=5)
        hb_udp = listener.wait_heartbeat(timeout=5)
        assert hb_tcp is not None and hb_udp is not None
        assert hb_tcp.autopilot == mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert hb_udp.base_mode & mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        gcs.close()
        t0 = time.monotonic()
        proc.send_signal(sig)
        assert proc.wait(5.0) == 0
        assert time.monotonic() - t0 < 3.0
        assert "Traceback" not in (proc.stderr.read() if proc.stderr else "")
    finally:
        if proc.poll() is None:
            proc.kill()
        listener.close()


def test_bad_arguments_are_reported() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "sitl_mock", "run", "--link", "serial:/dev/null"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 2
    assert "link" in out.stderr
