"""Segmentation latency and SDD-val mIoU for the paper's network and every baseline.

Latency: batch 1, float32, 2 threads, torch and ONNX Runtime, at 256x384 and
512x768; median of ``--runs`` (default 30) after 5 warm-up runs, all in this
process on this machine. mIoU: SDD val, from the same-budget training runs
whose metadata is kept in ``companion/data/weights/table/`` (the command that
made them is in each file). Prints a Table-1-like markdown table; the paper's
numbers (its Table 1, measured on its own hardware) are printed beside it.

    .venv/bin/python bench/bench_segmentation.py [--runs 30]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
import warnings
from pathlib import Path

import onnxruntime as ort
import torch

from companion.perception.models import REGISTRY, build

TABLE_DIR = Path(__file__).resolve().parents[1] / "companion" / "data" / "weights" / "table"
SIZES = ((256, 384), (512, 768))
PAPER = {  # Canh et al. Table 1 (mIoU / ms), via shared/notes/anchors.md
    "canh": "0.65 / 91",
    "deeplabv3-r18": "0.59 / 91 (DeepLabv3)",
    "pspnet-r18": "0.53 / 189 (PSPNet)",
    "fpn-r18": "0.46 / 221 (FPN)",
    "segformer-b0h": "0.71 / 126 (Segformer)",
    "fan-h": "0.50 / 101 (FAN)",
}


def median_ms(fn, runs: int) -> float:  # type: ignore[no-untyped-def]
    for _ in range(5):
        fn()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1000.0


def onnx_session(
    model: torch.nn.Module, hw: tuple[int, int], folder: Path, name: str
) -> ort.InferenceSession:
    path = folder / f"{name}-{hw[0]}x{hw[1]}.onnx"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            model,
            (torch.zeros(1, 3, *hw),),
            str(path),
            input_names=["image"],
            output_names=["logits"],
            opset_version=17,
            dynamo=False,
        )
    options = ort.SessionOptions()
    options.intra_op_num_threads = 2
    options.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=30)
    parser.add_argument(
        "--arch", action="append", choices=sorted(REGISTRY), help="only these (repeat; default all)"
    )
    args = parser.parse_args()
    torch.set_num_threads(2)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.arch or REGISTRY:
            model = build(name).eval()
            params = sum(p.numel() for p in model.parameters())
            cells = []
            for hw in SIZES:
                # Fixed-size graphs: PSPNet's adaptive pooling does not export with dynamic sizes.
                session = onnx_session(model, hw, Path(tmp), name)
                x = torch.randn(1, 3, *hw)
                with torch.inference_mode():
                    t_torch = median_ms(lambda x=x, model=model: model(x), args.runs)
                xn = x.numpy()
                t_onnx = median_ms(lambda xn=xn, s=session: s.run(None, {"image": xn}), args.runs)
                cells += [t_torch, t_onnx]
            meta_path = TABLE_DIR / f"{name}.json"
            miou = (
                json.loads(meta_path.read_text())["val_miou_at_input_size"]
                if meta_path.exists()
                else float("nan")
            )
            rows.append((name, params, miou, cells))
            print(f"measured {name}", flush=True)
    print()
    print(
        "| model | params | SDD-val mIoU (same budget) | torch 256x384 ms | ONNX 256x384 ms "
        "| torch 512x768 ms | ONNX 512x768 ms | paper Table 1 mIoU / ms |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, params, miou, c in rows:
        print(
            f"| {name} | {params / 1e6:.2f} M | {miou:.3f} | {c[0]:.1f} | {c[1]:.1f} | {c[2]:.1f} "
            f"| {c[3]:.1f} | {PAPER[name]} |"
        )
    ours = next((r for r in rows if r[0] == "canh"), None)
    if ours is None:
        return
    for name, _, miou, c in rows:
        if name != "canh":
            print(
                f"canh vs {name}: mIoU {ours[2] - miou:+.3f}, ONNX 256x384 latency ratio "
                f"{ours[3][1] / c[1]:.2f}"
            )
    print(f"canh ONNX 256x384 median {ours[3][1]:.1f} ms (target <= 25 ms)")


if __name__ == "__main__":
    main()
