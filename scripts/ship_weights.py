"""Copy a finished training run into the package: weights, ONNX export, metadata.

    .venv/bin/python scripts/ship_weights.py RUN_DIR NAME [--note TEXT]
    .venv/bin/python scripts/ship_weights.py --table RUN_DIR ARCH

The first form writes companion/data/weights/NAME.pt, NAME.onnx and NAME.json
(the run's model.json; ``--note`` adds a remark such as a schedule change).
``--table`` keeps only the metadata, under weights/table/ARCH.json, for the
same-budget comparison that bench/bench_segmentation.py prints.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from companion.perception.weights import export_onnx

WEIGHTS = Path(__file__).resolve().parents[1] / "companion" / "data" / "weights"


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("run", type=Path)
    parser.add_argument("name")
    parser.add_argument("--table", action="store_true")
    parser.add_argument("--note", default=None)
    args = parser.parse_args()
    meta = json.loads((args.run / "model.json").read_text())
    if args.note:
        meta["note"] = args.note
    if args.table:
        (WEIGHTS / "table").mkdir(parents=True, exist_ok=True)
        (WEIGHTS / "table" / f"{args.name}.json").write_text(json.dumps(meta, indent=2) + "\n")
        print(f"table/{args.name}.json: val mIoU {meta['val_miou_at_input_size']:.4f}")
        return
    shutil.copyfile(args.run / "model.pt", WEIGHTS / f"{args.name}.pt")
    export_onnx(WEIGHTS / f"{args.name}.pt", WEIGHTS / f"{args.name}.onnx")
    (WEIGHTS / f"{args.name}.json").write_text(json.dumps(meta, indent=2) + "\n")
    miou, epoch = meta["val_miou_at_input_size"], meta["best_epoch"]
    tilt = meta.get("camera_mount_pitch_deg")  # None: SDD or data without dataset.json
    print(f"{args.name}: val mIoU {miou:.4f} at epoch {epoch}, camera tilt {tilt} deg")


if __name__ == "__main__":
    main()
