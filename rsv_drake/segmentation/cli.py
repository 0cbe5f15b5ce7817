"""``rsv train-segmenter`` and ``rsv eval-segmenter``.

train-segmenter: synthesizes labelled frames from random probe poses over the shipped phantoms
and random variants (:mod:`rsv_drake.segmentation.data`), trains QuickNAT with resumable
checkpoints in ``--out`` and exports the best weights (``--install`` writes the package's shipped
weights). ``--source toy`` trains on noisy ellipses instead (a smoke run of the pipeline only).

eval-segmenter: Dice on frames with thyroid and presence accuracy on held-out phantoms, one row
per phantom, with ``--json OUT`` keys ``dice`` and ``presence_accuracy`` (pooled over all frames)
and ``per_phantom``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rsv_drake.arguments import seed_argument

DEFAULT_OUT = Path("out/segmenter")
EVAL_STREAM = 2_000_003  # rng stream of evaluation frames


def _size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HxW such as 192x112, got {text!r}") from None
    return h, w


def register(subparsers) -> None:
    from rsv_drake.segmentation.config import TrainConfig

    d = TrainConfig()
    p = subparsers.add_parser(
        "train-segmenter",
        help="train the thyroid QuickNAT on synthesized sweeps",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="checkpoint folder")
    p.add_argument("--seed", type=seed_argument, default=d.seed)
    p.add_argument("--steps", type=int, default=d.steps)
    p.add_argument("--width", type=int, default=d.filters, help="QuickNAT filters (paper: 64)")
    p.add_argument("--kernel", type=int, default=d.kernel, help="dense-conv kernel (paper: 5)")
    p.add_argument("--input-size", type=_size, default=d.input_size, help="network input HxW")
    p.add_argument("--batch-size", type=int, default=d.batch_size)
    p.add_argument("--lr", type=float, default=d.lr)
    p.add_argument("--val-every", type=int, default=d.val_every)
    p.add_argument("--val-frames", type=int, default=d.val_frames)
    p.add_argument("--patience", type=int, default=d.patience)
    p.add_argument("--threads", type=int, default=d.threads)
    p.add_argument(
        "--pool-size",
        type=int,
        default=d.pool_size,
        help="frames synthesized once and reused (0: fresh frames every step)",
    )
    p.add_argument("--resume", action="store_true", help="continue the checkpoint in --out")
    p.add_argument("--export", type=Path, default=None, help="weights file to write")
    p.add_argument("--install", action="store_true", help="write the package's shipped weights")
    p.add_argument("--source", choices=("synth", "toy"), default="synth")
    p.add_argument("--train-phantoms", nargs="*", default=["cirs074"])
    p.add_argument("--val-phantoms", nargs="*", default=[])
    p.add_argument("--random-train-variants", type=int, default=12)
    p.add_argument("--random-val-variants", type=int, default=3)
    p.add_argument("--json", type=Path, default=None, help="write the run summary as JSON")
    p.set_defaults(func=_train)

    e = subparsers.add_parser(
        "eval-segmenter",
        help="Dice and presence accuracy of the segmenter on held-out synthetic phantoms",
    )
    e.add_argument("--weights", type=Path, default=None, help="default: the shipped weights")
    e.add_argument("--phantoms", nargs="*", default=[], help="named held-out phantoms")
    e.add_argument(
        "--random-variants",
        type=int,
        default=3,
        help="random test phantoms (a seed stream that training and validation never use)",
    )
    e.add_argument(
        "--seed", type=seed_argument, default=None, help="default: the weights' training seed"
    )
    e.add_argument("--frames", type=int, default=200, help="frames per phantom")
    e.add_argument("--min-area-px", type=int, default=None, help="presence rule (pixels)")
    e.add_argument("--threads", type=int, default=2)
    e.add_argument("--source", choices=("synth", "toy"), default="synth")
    e.add_argument("--json", type=Path, default=None)
    e.set_defaults(func=_eval)


def _train(args) -> int:
    from rsv_drake.errors import RsvError
    from rsv_drake.segmentation.config import TrainConfig
    from rsv_drake.segmentation.train import train
    from rsv_drake.segmentation.weights import DEFAULT_WEIGHTS, sha256_of

    if args.install and args.export is not None:
        raise RsvError("give either --install or --export, not both")
    config = TrainConfig(
        seed=args.seed,
        steps=args.steps,
        batch_size=args.batch_size,
        filters=args.width,
        kernel=args.kernel,
        input_size=args.input_size,
        lr=args.lr,
        val_every=args.val_every,
        val_frames=args.val_frames,
        patience=args.patience,
        threads=args.threads,
        pool_size=args.pool_size,
    )
    if args.source == "toy":
        from rsv_drake.segmentation.toy import EllipseFrameSource

        train_src = val_src = EllipseFrameSource((450, 254))
    else:
        from rsv_drake.segmentation.data import make_sources

        train_src, val_src = make_sources(
            args.seed,
            args.train_phantoms,
            args.val_phantoms,
            args.random_train_variants,
            args.random_val_variants,
        )
    export = DEFAULT_WEIGHTS if args.install else (args.export or args.out / DEFAULT_WEIGHTS.name)
    result = train(train_src, val_src, config, args.out, resume=args.resume, export_path=export)
    summary = {
        "steps": result.step,
        "finished": result.finished,
        "stopped_early": result.stopped_early,
        "best_val": result.best_val,
        "weights": str(result.export_path) if result.export_path else None,
        "sha256": sha256_of(result.export_path) if result.export_path else None,
        "config": config.to_dict(),
        "source": args.source,
    }
    print(
        f"train-segmenter: {result.step} steps, best validation dice "
        f"{result.best_val.get('dice', float('nan')):.4f}, presence accuracy "
        f"{result.best_val.get('presence_accuracy', float('nan')):.4f}"
    )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2) + "\n")
    return 0


def _eval(args) -> int:
    import numpy as np

    from rsv_drake.segmentation.evaluate import evaluate_frames
    from rsv_drake.segmentation.inference import ThyroidSegmenter
    from rsv_drake.segmentation.system import DEFAULT_MIN_AREA_PX
    from rsv_drake.segmentation.weights import DEFAULT_WEIGHTS, sha256_of

    weights = args.weights or DEFAULT_WEIGHTS
    seg = ThyroidSegmenter(weights, threads=args.threads)
    seed = args.seed
    if seed is None:
        try:
            seed = int(json.loads(seg.meta.get("config", "{}")).get("seed", 0))
        except (TypeError, ValueError):
            seed = 0
    min_area = DEFAULT_MIN_AREA_PX if args.min_area_px is None else args.min_area_px
    if args.source == "toy":
        from rsv_drake.segmentation.toy import EllipseFrameSource

        sources = {"toy-ellipses": EllipseFrameSource((450, 254))}
    else:
        from rsv_drake.segmentation.data import make_eval_sources

        sources = make_eval_sources(seed, args.phantoms, args.random_variants)
    rows = []
    all_imgs, all_masks = [], []
    for i, (name, src) in enumerate(sources.items()):
        print(f"eval-segmenter: {name}: synthesizing {args.frames} frames", file=sys.stderr)
        imgs, masks = src(np.random.default_rng([seed, EVAL_STREAM, i]), args.frames)
        m = evaluate_frames(seg.predict, imgs, masks, min_area)
        rows.append({"phantom": name} | m)
        all_imgs.append(imgs)
        all_masks.append(masks)
    pooled = evaluate_frames(
        seg.predict, np.concatenate(all_imgs), np.concatenate(all_masks), min_area
    )
    head = ("phantom", "frames", "w/ thyroid", "dice", "min dice", "presence")
    print(f"{head[0]:<24} {head[1]:>6} {head[2]:>10} {head[3]:>7} {head[4]:>8} {head[5]:>9}")
    for r in rows + [{"phantom": "all"} | pooled]:
        print(
            f"{r['phantom']:<24} {r['frames']:>6} {r['frames_with_thyroid']:>10} "
            f"{r['dice']:>7.4f} {r['dice_min']:>8.4f} {r['presence_accuracy']:>9.4f}"
        )
    result = {
        "dice": pooled["dice"],
        "presence_accuracy": pooled["presence_accuracy"],
        "frames": pooled["frames"],
        "frames_with_thyroid": pooled["frames_with_thyroid"],
        "per_phantom": rows,
        "weights": str(weights),
        "sha256": sha256_of(weights),
        "input_size": list(seg.input_size),
        "width": int(seg.model.filters),
        "min_area_px": min_area,
        "seed": seed,
        "source": args.source,
    }
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


def configure_bench_segment(parser) -> None:
    """Segmenter latency: per-frame inference time, batch 1, at the deployed size"""
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--no-grid", action="store_true", help="only the deployed network")
    parser.add_argument("--extra", action="store_true", help="also ONNX Runtime / torch.compile")
    parser.add_argument("--json", help="write {latency_ms, ...} as JSON")
    parser.set_defaults(func=_bench_segment)


def _bench_segment(args) -> int:
    from rsv_drake.segmentation.bench import run_bench_segment

    run_bench_segment(
        json_out=args.json, threads=args.threads, grid=not args.no_grid, extra=args.extra
    )
    return 0
