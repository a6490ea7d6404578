"""The runtime path (ONNX Runtime back end) imports neither torch nor the simulator.

A companion board runs the ONNX network; torch is for training and export
only, and the mock vehicle must never be needed in flight. Each check runs in a
fresh interpreter, since this test process has loaded both already.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

WEIGHTS = Path(__file__).resolve().parents[2] / "companion" / "data" / "weights"

_PROBE = """
import json, resource, sys
import numpy as np
{imports}
{body}
print(json.dumps({{
    "torch": "torch" in sys.modules,
    "sitl_mock": sorted(m for m in sys.modules if m.split(".")[0] == "sitl_mock"),
    "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
}}))
"""


def _probe(imports: str, body: str = "") -> dict[str, object]:
    code = _PROBE.format(imports=imports, body=body)
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    result: dict[str, object] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def test_segmenter_import_and_onnx_inference_leave_torch_out() -> None:
    result = _probe(
        "from companion.perception.segmenter import Segmenter",
        f"seg = Segmenter(__import__('pathlib').Path({str(WEIGHTS / 'canh-sim.onnx')!r}), "
        "'onnx', 1)\n"
        "mask = seg(np.zeros((48, 64, 3), np.uint8))\n"
        "assert mask.shape == (48, 64), mask.shape",
    )
    assert result["torch"] is False
    assert result["sitl_mock"] == []


def test_runtime_modules_and_cli_parser_leave_torch_and_the_mock_out() -> None:
    result = _probe(
        "import companion.cli, companion.link, companion.frame_source\n"
        "import companion.mapping.pipeline, companion.perception.gate\n"
        "import companion.planning.planner, companion.mapping.fusion, companion.mapping.inflation\n"
        "import companion.runtime.app, companion.runtime.mission_runner\n"
        "import companion.runtime.flightlog, companion.report\n"
        "import mission.model",
        "companion.cli.build_parser()",
    )
    assert result["torch"] is False
    assert result["sitl_mock"] == []


def test_the_probe_sees_torch_when_it_is_imported() -> None:
    # The probe itself must be able to fail: the torch back end does load torch.
    result = _probe(
        "from companion.perception.segmenter import Segmenter",
        f"Segmenter(__import__('pathlib').Path({str(WEIGHTS / 'canh-sim.pt')!r}), 'torch', 1)",
    )
    assert result["torch"] is True
