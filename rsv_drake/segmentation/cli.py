"""``rsv train-segmenter``, ``eval-segmenter``, ``segment`` and ``fit-segmenter-domain``.

train-segmenter: synthesizes labelled frames from random probe poses over the shipped phantoms
and random variants (:mod:`rsv_drake.segmentation.data`), trains QuickNAT with resumable
checkpoints in ``--out`` and exports the best weights (``--install`` writes the package's shipped
weights). ``--source toy`` trains on noisy ellipses instead (a smoke run of the pipeline only).
``--source sequences DIR`` fine-tunes the shipped weights (or ``--init-weights``) on annotated
recordings (:mod:`rsv_drake.segmentation.annotated`): B-mode + label sequence files as PLUS and
3D Slicer write them (``X.igs.mha`` + ``X_mask.igs.mha``; ``_label`` and ``_segmentation`` pair
too; ``rsv scan --out`` writes ``right_bmode.igs.mha`` + ``right_mask.igs.mha``) or image/mask
PNG pairs (``name.png`` + ``name_mask.png``, or ``images/`` + ``masks/``), label > 0 thyroid;
pixel spacing from the sweep's calibration or a PLUS configuration beside it
(``X_config.xml``), else ``--pixel-spacing-mm``. Whole recordings are held out for validation
(``--val-fraction`` or ``--val-files``); the split is in ``--json`` and the weights' meta.
``--mix-synthetic F`` draws the fraction F of the frames from the synthetic source instead.

eval-segmenter: Dice on frames with thyroid and presence accuracy on held-out phantoms (or, with
``--source sequences DIR``, on every annotated recording in DIR), one row per phantom (recording),
with ``--json OUT`` keys ``dice`` and ``presence_accuracy`` (pooled over all frames) and
``per_phantom``.

segment: QuickNAT on every frame of a recorded PLUS sweep, in the training geometry
(:mod:`rsv_drake.segmentation.sweep_segmentation`), written as a label sweep with the sweep's
transforms and timestamps. fit-segmenter-domain: the training-domain statistics beside a weights
file (:mod:`rsv_drake.segmentation.domain`).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

from rsv_drake.arguments import add_pixel_spacing_argument, seed_argument

DEFAULT_OUT = Path("out/segmenter")
EVAL_STREAM = 2_000_003  # rng stream of evaluation frames
DOMAIN_STREAM = 2_000_011  # rng stream of the frames the training domain is fitted to
DOMAIN_HELDOUT_STREAM = 2_000_017  # ... and of the held-out frames that check it
MIX_STREAM = 2_000_029  # rng stream of the synthetic frames --mix-synthetic mixes in


def _size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HxW such as 192x112, got {text!r}") from None
    return h, w


FINETUNE_DEFAULTS = {"steps": 600, "lr": 5e-4, "val_every": 100, "pool_size": 0}
SYNTH_FINETUNE_DEFAULTS = {"steps": 1500, "lr": 5e-4, "val_every": 250}


def _data_arguments(p) -> None:
    p.add_argument(
        "data",
        nargs="?",
        type=Path,
        default=None,
        metavar="DIR",
        help="--source sequences: folder of annotated recordings, searched with its sub-folders: "
        "B-mode sweep X.igs.mha (.seq.mha, .mha, .seq.nrrd; or X_bmode.igs.mha) beside its label "
        "sweep X_mask.igs.mha (or _label, _labels, _labelmap, _segmentation, _seg), or PNG pairs "
        "name.png + name_mask.png or images/name.png + masks/name.png; label > 0 is thyroid; "
        "pixel spacing from the sweep's calibration or a PLUS configuration X_config.xml beside "
        "it (also --data DIR)",
    )
    p.add_argument("--data", dest="data_opt", type=Path, default=None, help=argparse.SUPPRESS)
    add_pixel_spacing_argument(
        p, "--source sequences: pixel size of PNGs, or of sweeps without a calibration"
    )
    p.add_argument(
        "--frame-step",
        type=int,
        default=1,
        help="--source sequences: use every k-th frame of each sweep (1: all)",
    )


def _as_tuple(v) -> tuple:
    return tuple(int(x) for x in v) if isinstance(v, tuple | list) else (v,)


def _data_dir(args) -> Path | None:
    """The DIR of ``--source sequences`` (positional or ``--data``), checked against --source."""
    from rsv_drake.errors import RsvError

    if args.data is not None and args.data_opt is not None and args.data != args.data_opt:
        raise RsvError(f"two data folders given ({args.data}, {args.data_opt}): give one")
    data = args.data if args.data is not None else args.data_opt
    if args.source == "sequences" and data is None:
        raise RsvError("--source sequences needs the folder of annotated recordings: DIR")
    if args.source != "sequences" and data is not None:
        raise RsvError(f"{data}: a data folder is read with --source sequences only")
    return data


def _load_annotated(data: Path, args):
    """(pairs, recordings) under ``data``."""
    from rsv_drake.segmentation.annotated import discover, load_recordings

    pairs = discover(data)
    print(f"{args.command}: {len(pairs)} annotated file pair(s) in {data}", file=sys.stderr)
    recs = load_recordings(
        pairs, pixel_spacing_mm=args.pixel_spacing_mm, frame_step=args.frame_step
    )
    return pairs, recs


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
    f = FINETUNE_DEFAULTS
    p.add_argument("--seed", type=seed_argument, default=d.seed)
    p.add_argument(
        "--steps", type=int, default=None, help=f"default {d.steps} ({f['steps']} fine-tuning)"
    )
    p.add_argument(
        "--width",
        type=int,
        default=None,
        help=f"QuickNAT filters (paper: 64; default {d.filters}, or the initial weights')",
    )
    p.add_argument(
        "--kernel",
        type=int,
        default=None,
        help=f"dense-conv kernel (paper: 5; default {d.kernel}, or the initial weights')",
    )
    p.add_argument(
        "--input-size",
        type=_size,
        default=None,
        help="network input HxW (default 160x96, or the initial weights')",
    )
    p.add_argument("--batch-size", type=int, default=d.batch_size)
    p.add_argument("--lr", type=float, default=None, help=f"default {d.lr} ({f['lr']} fine-tuning)")
    p.add_argument(
        "--val-every",
        type=int,
        default=None,
        help=f"default {d.val_every} ({f['val_every']} fine-tuning)",
    )
    p.add_argument("--val-frames", type=int, default=d.val_frames)
    p.add_argument("--patience", type=int, default=d.patience)
    p.add_argument("--threads", type=int, default=d.threads)
    p.add_argument(
        "--pool-size",
        type=int,
        default=None,
        help=f"frames synthesized once and reused (0: fresh frames every step; default "
        f"{d.pool_size}, 0 for --source sequences, whose frames are read once anyway)",
    )
    p.add_argument("--resume", action="store_true", help="continue the checkpoint in --out")
    p.add_argument("--export", type=Path, default=None, help="weights file to write")
    p.add_argument("--install", action="store_true", help="write the package's shipped weights")
    p.add_argument("--source", choices=("synth", "toy", "sequences"), default="synth")
    _data_arguments(p)
    p.add_argument(
        "--init-weights",
        default=None,
        help="weights to fine-tune, their width, kernel and input size used (--source "
        "sequences: default the shipped weights, 'none' from scratch; --source synth: default "
        "none, 'shipped' for the shipped weights)",
    )
    p.add_argument(
        "--val-fraction",
        type=float,
        default=0.2,
        help="--source sequences: fraction of the recordings held out for validation (whole "
        "recordings, chosen by the SHA-256 of their names; 0: validate on the training ones)",
    )
    p.add_argument(
        "--val-files",
        nargs="+",
        default=None,
        metavar="NAME",
        help="--source sequences: hold out these recordings instead (paths relative to DIR or "
        "file names)",
    )
    p.add_argument(
        "--mix-synthetic",
        type=float,
        default=0.0,
        metavar="F",
        help="--source sequences: draw this fraction of the training and validation frames from "
        "the synthetic source the shipped weights learned from (--train-phantoms and random "
        "variants; validation: held-out variants), so fine-tuning keeps the synthetic necks "
        "(0: annotated frames only)",
    )
    p.add_argument(
        "--mix-synthetic-frames",
        type=int,
        default=400,
        help="synthetic training frames synthesized once for --mix-synthetic",
    )
    p.add_argument("--train-phantoms", nargs="*", default=["cirs074"])
    p.add_argument("--val-phantoms", nargs="*", default=[])
    p.add_argument("--random-train-variants", type=int, default=12)
    p.add_argument("--random-val-variants", type=int, default=3)
    p.add_argument(
        "--train-population",
        nargs=2,
        type=int,
        default=None,
        metavar=("SEED", "N"),
        help="train on necks 0 .. N-1 of rsv phantom sample's population SEED as well (drawn "
        "again, not read from files; keep its seed apart from those you scan or evaluate)",
    )
    p.add_argument(
        "--val-population",
        nargs=2,
        type=int,
        default=None,
        metavar=("SEED", "N"),
        help="validate (choose the weights) on necks 0 .. N-1 of population SEED as well",
    )
    p.add_argument("--json", type=Path, default=None, help="write the run summary as JSON")
    p.set_defaults(func=_train)

    e = subparsers.add_parser(
        "eval-segmenter",
        help="Dice and presence accuracy of the segmenter on held-out synthetic phantoms or on "
        "annotated recordings (--source sequences DIR)",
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
    e.add_argument(
        "--population",
        type=Path,
        default=None,
        metavar="DIR",
        help="every neck of a folder of phantoms (rsv phantom sample), with figures per stratum",
    )
    e.add_argument("--frames", type=int, default=200, help="frames per phantom")
    e.add_argument("--min-area-px", type=int, default=None, help="presence rule (pixels)")
    e.add_argument("--threads", type=int, default=2)
    e.add_argument("--source", choices=("synth", "toy", "sequences"), default="synth")
    _data_arguments(e)
    e.add_argument("--json", type=Path, default=None)
    e.set_defaults(func=_eval)

    g = subparsers.add_parser(
        "segment",
        help="segment the thyroid in every frame of a recorded sweep (QuickNAT) into a mask sweep",
        description="Run the shipped QuickNAT on every frame of a PLUS sweep and write the masks "
        "as a label sweep (.igs.mha) with the sweep's transforms and timestamps. Frames are "
        "resampled to the geometry the network was trained on (38 mm wide, 37-55 mm deep) and "
        "the masks mapped back; frames outside its training domain are left empty and counted.",
    )
    g.add_argument("sweep", help="B-mode sequence file (.igs.mha, .seq.mha, .seq.nrrd)")
    g.add_argument("--out", required=True, help="mask sweep to write (.igs.mha)")
    g.add_argument("--weights", type=Path, default=None, help="default: the shipped weights")
    g.add_argument(
        "--plus-config", help="PLUS XML configuration with the Image-to-Probe calibration"
    )
    add_pixel_spacing_argument(g, "pixel size when the sweep has no calibration")
    g.add_argument(
        "--keep-out-of-domain",
        action="store_true",
        help="segment frames outside the training domain too (their masks are not thyroid)",
    )
    g.add_argument("--threads", type=int, default=2)
    g.add_argument("--json", help="write the figures (per frame and in total) as JSON")
    g.set_defaults(func=_segment)

    f = subparsers.add_parser(
        "fit-segmenter-domain",
        help="fit the training-domain statistics that rsv segment checks frames against",
    )
    f.add_argument("--weights", type=Path, default=None, help="default: the shipped weights")
    f.add_argument("--frames", type=int, default=400, help="training-like frames to fit to")
    f.add_argument("--held-out", type=int, default=100, help="further frames to check the fit")
    f.add_argument("--out", type=Path, default=None, help="default: <weights>.domain.json")
    f.add_argument("--json", type=Path, default=None)
    f.set_defaults(func=_fit_domain)


def _train(args) -> int:
    from rsv_drake.errors import RsvError
    from rsv_drake.segmentation.config import TrainConfig
    from rsv_drake.segmentation.train import train
    from rsv_drake.segmentation.weights import DEFAULT_WEIGHTS, sha256_of

    if args.install and args.export is not None:
        raise RsvError("give either --install or --export, not both")
    data = _data_dir(args)
    d = TrainConfig()
    sequences = args.source == "sequences"
    if args.init_weights is not None and args.source == "toy":
        raise RsvError("--init-weights fine-tunes with --source sequences or synth, not toy")
    init_given = args.init_weights is not None and args.init_weights.lower() != "none"
    fine_tune = init_given or (sequences and args.init_weights is None)
    # Fine-tuning on synthesized frames keeps the synthetic frame pool.
    ft = FINETUNE_DEFAULTS if sequences else SYNTH_FINETUNE_DEFAULTS if fine_tune else {}

    def pick(name: str, default):
        v = getattr(args, name)
        return v if v is not None else ft.get(name, default)

    init_state, init_path, init_sha = None, None, None
    filters = args.width if args.width is not None else d.filters
    kernel = args.kernel if args.kernel is not None else d.kernel
    input_size = args.input_size if args.input_size is not None else d.input_size
    if fine_tune:
        from rsv_drake.segmentation.weights import read_weights

        named = args.init_weights and args.init_weights.lower() != "shipped"
        init_path = Path(args.init_weights) if named else DEFAULT_WEIGHTS
        wf = read_weights(init_path)
        hp = wf.hyper_parameters
        given = {
            "--width": (args.width, hp.get("filters")),
            "--kernel": (args.kernel, hp.get("kernel")),
            "--input-size": (args.input_size, tuple(wf.input_size)),
        }
        for flag, (mine, theirs) in given.items():
            if mine is not None and _as_tuple(mine) != _as_tuple(theirs):
                raise RsvError(
                    f"{flag} {mine} differs from the initial weights' {theirs} ({init_path}): "
                    f"leave {flag} out, or give --init-weights none to train from scratch"
                )
        filters, kernel, input_size = int(hp["filters"]), int(hp["kernel"]), wf.input_size
        init_state, init_sha = wf.state_dict, sha256_of(init_path)
    extra: dict = {}
    split = None
    if args.install and sequences:
        raise RsvError(
            "--install writes the shipped weights, which learn from synthesized sweeps: write "
            "fine-tuned weights with --export FILE and use them with --weights FILE"
        )
    if args.mix_synthetic and not sequences:
        raise RsvError("--mix-synthetic mixes synthetic frames into --source sequences only")
    if (args.train_population or args.val_population) and args.source != "synth":
        raise RsvError("--train-population and --val-population are for --source synth")
    if sequences:
        import numpy as np

        from rsv_drake.segmentation.annotated import AnnotatedFrameSource, split_recordings

        pairs, recs = _load_annotated(data, args)
        train_names, val_names = split_recordings(
            [r.name for r in recs], args.val_fraction, args.val_files
        )
        by_name = {r.name: r for r in recs}
        train_src = AnnotatedFrameSource([by_name[n] for n in train_names])
        val_src = AnnotatedFrameSource([by_name[n] for n in val_names]) if val_names else train_src
        if not val_names:
            print(
                "train-segmenter: warning: no recording held out (--val-fraction 0): validation "
                "and the choice of the best weights use the training frames",
                file=sys.stderr,
            )
        n_train, n_val = len(train_src), len(val_src) if val_names else 0
        if args.mix_synthetic:
            from rsv_drake.segmentation.annotated import CachedFrames, MixedFrameSource
            from rsv_drake.segmentation.data import make_sources

            if args.mix_synthetic_frames < 1:
                raise RsvError("--mix-synthetic-frames must be at least 1")
            synth_train, synth_val = make_sources(
                args.seed,
                args.train_phantoms,
                args.val_phantoms,
                args.random_train_variants,
                args.random_val_variants,
            )
            print(
                f"train-segmenter: synthesizing {args.mix_synthetic_frames} frames to mix in",
                file=sys.stderr,
            )
            cache = CachedFrames(
                synth_train,
                args.mix_synthetic_frames,
                np.random.default_rng([args.seed, MIX_STREAM]),
            )
            train_src = MixedFrameSource(train_src, cache, args.mix_synthetic)
            val_src = MixedFrameSource(val_src, synth_val, args.mix_synthetic)
        frames = {r.name: len(r.images) for r in recs}
        split = {
            "data": str(data),
            "train": train_names,
            "val": val_names,
            "frames": frames,
            "train_frames": n_train,
            "val_frames": n_val,
            "frame_step": args.frame_step,
            "pixel_spacing_mm": args.pixel_spacing_mm,
            "recordings": {r.name: r.info for r in recs},
        }
        ident = {
            "train": train_names,
            "val": val_names,
            "frames": frames,
            "frame_step": args.frame_step,
            "pixel_spacing_mm": args.pixel_spacing_mm,
        }
        if args.mix_synthetic:
            ident["mix_synthetic"] = {
                "fraction": args.mix_synthetic,
                "frames": args.mix_synthetic_frames,
                "train_phantoms": args.train_phantoms,
                "val_phantoms": args.val_phantoms,
                "random_train_variants": args.random_train_variants,
                "random_val_variants": args.random_val_variants,
            }
            split["mix_synthetic"] = ident["mix_synthetic"]
        data_sha = hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()
        extra = {
            "source": "sequences",
            "split": json.dumps(
                {k: split.get(k) for k in ("data", "train", "val", "frames", "mix_synthetic")}
            ),
            "init_weights": str(init_path) if init_path else None,
            "init_weights_sha256": init_sha,
        }
        print(
            f"train-segmenter: training on {len(train_names)} recording(s), {n_train} "
            f"frames; validating on {len(val_names)} held-out recording(s)"
            + (f", {n_val} frames" if val_names else "")
            + (
                f"; {100 * args.mix_synthetic:.0f} % synthetic frames mixed in"
                if args.mix_synthetic
                else ""
            ),
            file=sys.stderr,
        )
    config = TrainConfig(
        seed=args.seed,
        steps=pick("steps", d.steps),
        batch_size=args.batch_size,
        filters=filters,
        kernel=kernel,
        input_size=input_size,
        lr=pick("lr", d.lr),
        val_every=pick("val_every", d.val_every),
        val_frames=args.val_frames,
        patience=args.patience,
        threads=args.threads,
        pool_size=pick("pool_size", d.pool_size),
        init_weights_sha256=init_sha,
        data_sha256=data_sha if sequences else None,
    )
    if args.source == "toy":
        from rsv_drake.segmentation.toy import EllipseFrameSource

        train_src = val_src = EllipseFrameSource((450, 254))
    elif args.source == "synth":
        from rsv_drake.segmentation.data import synthetic_sources

        synthetic = {
            "train_phantoms": list(args.train_phantoms),
            "val_phantoms": list(args.val_phantoms),
            "random_train_variants": args.random_train_variants,
            "random_val_variants": args.random_val_variants,
            "train_population": args.train_population,
            "val_population": args.val_population,
            "off_lobe_poses": True,
        }
        train_src, val_src = synthetic_sources(args.seed, synthetic)
        extra = {
            "synthetic": json.dumps(synthetic),
            "init_weights": str(init_path) if init_path else None,
            "init_weights_sha256": init_sha,
        }
    export = DEFAULT_WEIGHTS if args.install else (args.export or args.out / DEFAULT_WEIGHTS.name)
    result = train(
        train_src,
        val_src,
        config,
        args.out,
        resume=args.resume,
        export_path=export,
        init_state=init_state,
        meta=extra,
        log=sys.stderr,  # the stream now, not the one train.py saw when first imported
    )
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
    if sequences:
        summary |= {"split": split}
    if init_path is not None:
        summary |= {"init_weights": str(init_path), "init_weights_sha256": init_sha}
    if "synthetic" in extra:
        summary |= {"synthetic": json.loads(extra["synthetic"])}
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

    from rsv_drake.errors import RsvError
    from rsv_drake.segmentation.evaluate import combine, evaluate_frames
    from rsv_drake.segmentation.inference import ThyroidSegmenter
    from rsv_drake.segmentation.system import DEFAULT_MIN_AREA_PX
    from rsv_drake.segmentation.weights import DEFAULT_WEIGHTS, sha256_of

    data = _data_dir(args)
    recordings = {}
    if args.source == "sequences":  # read (and refuse) the data before loading the network
        if args.phantoms:
            raise RsvError("--phantoms evaluates synthetic phantoms: leave it out with sequences")
        recordings = {r.name: r for r in _load_annotated(data, args)[1]}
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
    elif args.source == "sequences":
        sources = {name: None for name in recordings}
    else:
        from rsv_drake.segmentation.data import make_eval_sources

        names = list(args.phantoms)
        strata = {}
        if args.population is not None:
            from rsv_drake.apps.studies.population import necks

            _refuse_trained_population(args.population, seg.meta, weights)
            for name, path, groups in necks(args.population):
                names.append(str(path))
                strata[name] = groups
        variants = 0 if args.population is not None else args.random_variants
        sources = make_eval_sources(seed, names, variants)
    rows = []
    for i, (name, src) in enumerate(sources.items()):
        if name in recordings:  # every frame of the recording, in order
            imgs, masks = recordings[name].images, recordings[name].masks
            print(f"eval-segmenter: {name}: {len(imgs)} frames", file=sys.stderr)
        else:
            print(f"eval-segmenter: {name}: synthesizing {args.frames} frames", file=sys.stderr)
            imgs, masks = src(np.random.default_rng([seed, EVAL_STREAM, i]), args.frames)
        m = evaluate_frames(seg.predict, imgs, masks, min_area)
        rows.append({"phantom": name} | m)
    pooled = combine(rows)  # the frames' figures, without predicting them again
    head = ("phantom", "frames", "w/ thyroid", "dice", "min dice", "presence")
    nw = max([24] + [len(r["phantom"]) for r in rows])
    print(f"{head[0]:<{nw}} {head[1]:>6} {head[2]:>10} {head[3]:>7} {head[4]:>8} {head[5]:>9}")
    for r in rows + [{"phantom": "all"} | pooled]:
        print(
            f"{r['phantom']:<{nw}} {r['frames']:>6} {r['frames_with_thyroid']:>10} "
            f"{r['dice']:>7.4f} {r['dice_min']:>8.4f} {r['presence_accuracy']:>9.4f}"
        )
    by_stratum = {}
    if args.source == "synth" and strata:
        for group in sorted({g for gs in strata.values() for g in gs}):
            members = [r for r in rows if group in strata.get(r["phantom"], [])]
            by_stratum[group] = combine(members) | {"necks": len(members)}
            f = by_stratum[group]
            print(
                f"stratum {group:<{nw - 8}} {f['frames']:>6} {f['frames_with_thyroid']:>10} "
                f"{f['dice']:>7.4f} {f['dice_min']:>8.4f} {f['presence_accuracy']:>9.4f}"
            )
    result = {
        "strata": by_stratum,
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
    if data is not None:
        result |= {
            "data": str(data),
            "frame_step": args.frame_step,
            "recordings": {k: r.info for k, r in recordings.items()},
        }
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


def _segment(args) -> int:
    from rsv_drake.errors import RsvError
    from rsv_drake.reconstruction.plus_config import read_plus_config
    from rsv_drake.segmentation.sweep_segmentation import segment_sweep_file, write_mask_sweep

    out = Path(args.out)
    if not out.name.endswith(".mha"):
        raise RsvError(f"--out {out}: write the mask sweep as .igs.mha")
    if out.exists():
        raise RsvError(f"{out} exists; choose a new --out (files are never overwritten)")
    if Path(args.sweep).resolve() == out.resolve():
        raise RsvError("--out names the input sweep; choose another file")
    config = read_plus_config(args.plus_config) if args.plus_config else None
    print(f"rsv segment: reading {args.sweep}", file=sys.stderr)
    seq, result = segment_sweep_file(
        args.sweep,
        config=config,
        weights=args.weights,
        pixel_spacing_mm=args.pixel_spacing_mm,
        keep_out_of_domain=args.keep_out_of_domain,
        threads=args.threads,
    )
    write_mask_sweep(out, seq, result.masks)
    summary = result.summary()
    plan = result.plan
    h, w = plan.frame_shape_hw
    counts = ", ".join(f"{k} {v}" for k, v in sorted(summary["by_status"].items()))
    ood = summary["out_of_domain_fraction"]
    domain = (
        "training domain not checked"
        if ood is None
        else f"{100 * ood:.1f} % of frames outside the training domain"
    )
    print(
        f"rsv segment: {summary['frames']} frames of {w} x {h} pixels of {plan.pixel_mm[0]:.4g} x "
        f"{plan.pixel_mm[1]:.4g} mm ({result.spacing_source}); {len(plan.windows)} window(s) "
        f"per frame; {counts}; {summary['frames_with_thyroid']} frames with thyroid; {domain}; "
        f"wrote {out}"
    )
    for line in result.warnings:
        print(f"rsv segment: warning: {line}")
    if args.json:
        payload = {
            "sweep": str(args.sweep),
            "out": str(out),
            **summary,
            "per_frame": [
                {
                    "status": r.status,
                    "mask_px": r.mask_px,
                    "domain_distance": r.domain_distance,
                    "network_px_out_of_domain": r.network_px_out_of_domain,
                }
                for r in result.frames
            ],
        }
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(payload, indent=2) + "\n")
    return 0


def _refuse_trained_population(folder: Path, meta: dict, weights: Path) -> None:
    """RsvError when ``folder`` is a population the weights trained on; a warning when they
    were chosen on it (validation figures, not held-out ones)."""
    from rsv_drake.errors import RsvError
    from rsv_drake.segmentation.data import synthetic_from_meta

    index = folder / "population.json"
    try:
        seed = json.loads(index.read_text()).get("seed") if index.is_file() else None
    except (OSError, ValueError):
        return  # necks() says what is wrong with the file
    if seed is None:
        return
    data = synthetic_from_meta(meta)
    train, val = data.get("train_population"), data.get("val_population")
    if train and int(train[0]) == int(seed):
        raise RsvError(
            f"{folder} is population seed {seed}, which {weights.name} trained on: evaluate on "
            "necks of another seed (rsv phantom sample --seed S)"
        )
    if val and int(val[0]) == int(seed):
        print(
            f"eval-segmenter: warning: {folder} is population seed {seed}, on which "
            f"{weights.name} was chosen: these are validation figures, not held-out ones",
            file=sys.stderr,
        )


def _fit_domain(args) -> int:
    import numpy as np

    from rsv_drake.errors import RsvError
    from rsv_drake.segmentation.data import synthetic_from_meta, synthetic_sources
    from rsv_drake.segmentation.domain import domain_path, fit_domain
    from rsv_drake.segmentation.inference import preprocess
    from rsv_drake.segmentation.weights import DEFAULT_WEIGHTS, read_weights, sha256_of

    weights = Path(args.weights) if args.weights is not None else DEFAULT_WEIGHTS
    out = Path(args.out) if args.out is not None else domain_path(weights)
    if out.exists():
        raise RsvError(f"{out} exists; remove it first or give another --out")
    if args.frames < 1 or args.held_out < 0:
        raise RsvError("--frames must be positive and --held-out non-negative")
    wf = read_weights(weights)
    try:
        seed = int(json.loads(wf.meta.get("config", "{}")).get("seed", 0))
    except (TypeError, ValueError):
        seed = 0
    train_src, _ = synthetic_sources(seed, synthetic_from_meta(wf.meta))

    def draw(stream, n):
        rng = np.random.default_rng([seed, stream])
        xs = []
        for i in range(n):
            img, _ = train_src.frame(rng)
            xs.append(preprocess(img, wf.input_size))
            if (i + 1) % 50 == 0:
                print(f"fit-segmenter-domain: {i + 1} of {n} frames", file=sys.stderr)
        return np.stack(xs) if xs else np.zeros((0, *wf.input_size), np.float32)

    fit_x = draw(DOMAIN_STREAM, args.frames)
    held_x = draw(DOMAIN_HELDOUT_STREAM, args.held_out)
    meta = {
        "command": "rsv fit-segmenter-domain",
        "weights": weights.name,
        "weights_sha256": sha256_of(weights),
        "seed": seed,
        "frames": args.frames,
        "source": "training source (rsv_drake.segmentation.data.make_sources)",
        "input_size": list(wf.input_size),
    }
    domain = fit_domain(fit_x, meta=meta)
    held = [domain.distance(x) for x in held_x]
    domain.meta["held_out"] = {
        "frames": len(held),
        "outside": int(sum(d > domain.threshold for d in held)),
        "max_distance": float(max(held)) if held else None,
    }
    domain.save(out)
    print(
        f"fit-segmenter-domain: {args.frames} frames, distances median "
        f"{domain.fit_distances['q50']:.2f}, max {domain.fit_distances['max']:.2f}; threshold "
        f"{domain.threshold:.2f}; held-out frames outside {domain.meta['held_out']['outside']} "
        f"of {len(held)}; wrote {out}"
    )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(domain.to_dict() | {"out": str(out)}, indent=2) + "\n")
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
