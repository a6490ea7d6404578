"""``companion train|eval|export`` for the perception models."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import Any

from companion.core.choices import SEGMENTATION_BACKENDS
from companion.errors import ConfigError

SPLITS_DIR = Path(__file__).resolve().parent.parent / "data" / "splits"
WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "data" / "weights"


def _hw(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: expected HEIGHTxWIDTH, e.g. 256x384") from exc
    return h, w


def add_parsers(sub: Any) -> dict[str, Any]:
    """Add ``train``, ``eval`` and ``export``; returns their sub-command groups by name,
    so that plugins (``companion.commands`` entry points) can add to them."""
    train = sub.add_parser("train", help="train a perception model (resumable)")
    tsub = train.add_subparsers(dest="what", required=True)
    seg = tsub.add_parser("segmentation", help="train a segmentation network")
    seg.add_argument("--arch", default="canh")
    seg.add_argument(
        "--sdd", type=Path, default=None, help="local SDD folder (holds training_set/)"
    )
    seg.add_argument("--train-ids", type=Path, default=SPLITS_DIR / "sdd-train.txt")
    seg.add_argument("--val-ids", type=Path, default=SPLITS_DIR / "sdd-val.txt")
    seg.add_argument(
        "--sim", type=Path, action="append", default=[], help="a sitl-mock dataset folder"
    )
    seg.add_argument(
        "--out", type=Path, required=True, help="run folder (checkpoint, model.pt, model.json)"
    )
    seg.add_argument("--epochs", type=int, default=40)
    seg.add_argument("--batch-size", type=int, default=8)
    seg.add_argument("--lr", type=float, default=3e-3)
    seg.add_argument("--input-hw", type=_hw, default=(256, 384))
    seg.add_argument("--cache-hw", type=_hw, default=(384, 576))
    seg.add_argument("--aux-lambda", type=float, default=0.7)
    seg.add_argument("--seed", type=int, default=0)
    seg.add_argument("--threads", type=int, default=2)
    seg.add_argument("--val-every", type=int, default=2)
    seg.add_argument("--max-minutes", type=float, default=None, help="stop (resumably) after this")

    evaluate = sub.add_parser("eval", help="score a perception model")
    esub = evaluate.add_subparsers(dest="what", required=True)
    eseg = esub.add_parser("segmentation", help="per-class IoU and mIoU on a data folder")
    eseg.add_argument("--sdd", type=Path, required=True, help="SDD folder, or a sitl-mock dataset")
    eseg.add_argument("--ids", type=Path, default=None, help="ID list file (default: every image)")
    eseg.add_argument("--weights", type=Path, default=WEIGHTS_DIR / "canh-sdd.pt")
    eseg.add_argument("--backend", choices=SEGMENTATION_BACKENDS, default="torch")
    eseg.add_argument("--threads", type=int, default=2)
    eseg.add_argument("--confusion", type=Path, default=None, help="write the confusion matrix PNG")

    export = sub.add_parser("export", help="export a model")
    xsub = export.add_subparsers(dest="what", required=True)
    onnx = xsub.add_parser("onnx", help="ONNX at the model's input size")
    onnx.add_argument("--weights", type=Path, required=True)
    onnx.add_argument("--out", type=Path, default=None, help="default: beside the weights, .onnx")
    for leaf in (seg, eseg, onnx):
        leaf.set_defaults(handler=run)
    return {"train": tsub, "eval": esub, "export": xsub}


def _eval_segmentation(args: argparse.Namespace) -> int:
    import numpy as np

    from companion.core.taxonomy import NUM_CLASSES
    from companion.perception import data as pdata
    from companion.perception.metrics import confusion, confusion_png, scores
    from companion.perception.segmenter import Segmenter
    from companion.perception.train import cost_groups

    ids = pdata.read_ids(args.ids) if args.ids else pdata.list_ids(args.sdd)
    segmenter = Segmenter(args.weights, args.backend, args.threads)
    cm = np.zeros((NUM_CLASSES, NUM_CLASSES), np.int64)
    for image_id in ids:
        rgb, label = pdata.read_pair(args.sdd, image_id)
        cm += confusion(label, segmenter(np.ascontiguousarray(rgb[..., ::-1])))
    result = scores(cm, cost_groups())
    print(
        f"{len(ids)} images from {args.sdd}, {segmenter.info.arch} ({args.backend}), "
        f"input {segmenter.info.input_hw[0]}x{segmenter.info.input_hw[1]}, scored at full size"
    )
    if args.confusion:
        confusion_png(cm, str(args.confusion))
        print(f"confusion matrix: {args.confusion}")
    for line in result.lines():
        print(line)
    return 0


def run(args: argparse.Namespace) -> int:
    if args.command == "eval" and args.what == "segmentation":
        return _eval_segmentation(args)
    if args.command == "export" and args.what == "onnx":
        from companion.perception.weights import export_onnx

        out = args.out or args.weights.with_suffix(".onnx")
        info = export_onnx(args.weights, out)
        print(f"wrote {out} ({info.arch}, input {info.input_hw[0]}x{info.input_hw[1]})")
        return 0
    if args.command == "train" and args.what == "segmentation":
        from companion.perception.train import TrainConfig, train

        config = TrainConfig(
            arch=args.arch,
            out=args.out,
            sdd=args.sdd,
            train_ids=args.train_ids if args.sdd else None,
            val_ids=args.val_ids if args.sdd else None,
            sim=tuple(args.sim),
            epochs=args.epochs,
            batch_size=args.batch_size,
            lr=args.lr,
            input_hw=args.input_hw,
            cache_hw=args.cache_hw,
            aux_lambda=args.aux_lambda,
            seed=args.seed,
            threads=args.threads,
            val_every=args.val_every,
            max_minutes=args.max_minutes,
        )
        command = "companion " + " ".join(shlex.quote(a) for a in sys.argv[1:])
        meta = train(config, command=command)
        print(f"best val mIoU={meta['val_miou_at_input_size']:.4f} at epoch {meta['best_epoch']}")
        return 0
    raise ConfigError("command", f"unknown {args.command}")
