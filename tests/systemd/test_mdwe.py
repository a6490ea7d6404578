"""The unit's ``MemoryDenyWriteExecute=yes`` does not break the runtime.

systemd implements the setting as a seccomp filter; ``mdwe_exec.py`` installs
the same filter without systemd (none runs as PID 1 in CI). Under it, a child
process checks that the filter is active, then does what ``companion run``
does that could need writable-executable memory: ctypes callbacks (libffi
closures, as MAVSDK's C binding uses), numpy, OpenCV, an ONNX Runtime session
segmenting a frame, and MAVSDK opening a connection. A whole ``companion demo``
flight under the filter was also checked by hand (see the README).
"""

from __future__ import annotations

import platform
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent

pytestmark = pytest.mark.skipif(
    platform.system() != "Linux" or platform.machine() not in ("x86_64", "aarch64"),
    reason="the seccomp filter is written for Linux x86_64 and aarch64",
)

PROBE = textwrap.dedent(
    """
    import asyncio, ctypes, mmap

    # The filter is on: W+X memory and making memory executable are refused.
    try:
        mmap.mmap(-1, 4096, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
        raise SystemExit("W+X mmap allowed: the filter is not active")
    except PermissionError:
        pass
    libc = ctypes.CDLL(None, use_errno=True)
    libc.mprotect.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    page = mmap.mmap(-1, 4096)
    address = ctypes.addressof(ctypes.c_char.from_buffer(page))
    assert libc.mprotect(address, 4096, mmap.PROT_READ | mmap.PROT_EXEC) == -1

    callback = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_int)(lambda x: x + 1)
    assert callback(41) == 42

    import cv2
    import numpy as np

    from companion.errors import LinkError
    from companion.link import LinkConfig, VehicleLink
    from companion.perception.segmenter import Segmenter
    from companion.runtime.config import AppConfig

    config = AppConfig()
    segmenter = Segmenter(config.segmentation_weights, "onnx", 2)
    frame = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    ok, jpeg = cv2.imencode(".jpg", frame)
    labels = segmenter(cv2.imdecode(jpeg, cv2.IMREAD_COLOR))
    assert labels.shape == (480, 640), labels.shape

    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        url = f"udpin://127.0.0.1:{probe.getsockname()[1]}"

    async def connect() -> None:
        try:
            async with VehicleLink(LinkConfig(url, discovery_timeout_s=0.5)):
                pass
        except LinkError as exc:  # no autopilot here: reaching the timeout is the point
            assert "heartbeat" in str(exc), exc

    asyncio.run(connect())
    print("mdwe-ok")
    """
)


def test_the_runtime_works_under_memory_deny_write_execute() -> None:
    done = subprocess.run(
        [sys.executable, str(HERE / "mdwe_exec.py"), sys.executable, "-c", PROBE],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0 and "mdwe-ok" in done.stdout, done.stdout + done.stderr
