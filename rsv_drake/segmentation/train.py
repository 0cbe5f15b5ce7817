"""Training loop for the thyroid QuickNAT over a pluggable source of labelled frames.

A :class:`FrameSource` is any callable ``source(rng, n) -> (images, masks)`` returning ``n`` frames
(uint8 (n, H, W), depth x lateral) and their thyroid masks (uint8 (n, H, W), non-zero = thyroid).
:mod:`rsv_drake.segmentation.data` provides the synthesized-sweep source; :mod:`.toy` a test source.

Determinism: the batch at step k is drawn with ``numpy.random.default_rng([seed, k])``, the network
is initialised after ``torch.manual_seed(seed)``, and the validation frames come from
``default_rng([seed, VAL_STREAM])`` of the validation source; so a run is a function of its seed
and configuration, and a resumed run repeats an uninterrupted one (the checkpoint holds model,
optimizer, scheduler, torch RNG state, step and best-so-far weights).

Frame pool: with ``pool_size > 0`` the training frames are synthesized once, in chunks of
``pool_chunk`` drawn with ``default_rng([seed, POOL_STREAM, chunk])``, stored at the network input
size under ``<checkpoint_dir>/pool/`` (so an interrupted run does not synthesize them again), and
each step samples its batch from the pool; synthesis then costs once instead of every step.

Checkpoints: ``<checkpoint_dir>/checkpoint.pt`` (written atomically every ``checkpoint_every``
steps, at every validation and at the end; read back with ``torch.load(weights_only=True)``).
Progress is one line per ``log_every`` steps on stderr.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TextIO

import numpy as np
import torch

from rsv_drake.errors import RsvError
from rsv_drake.segmentation.config import TrainConfig
from rsv_drake.segmentation.evaluate import evaluate_frames
from rsv_drake.segmentation.inference import ThyroidSegmenter, preprocess, resize_labels
from rsv_drake.segmentation.losses import (
    class_frequencies,
    median_frequency_weights,
    quicknat_loss,
)
from rsv_drake.segmentation.quicknat import QuickNAT

CHECKPOINT_NAME = "checkpoint.pt"
VAL_STREAM = 1_000_003  # rng stream id of the validation frames
CLASS_FREQ_STREAM = 1_000_033  # rng stream id of the class-frequency estimate
POOL_STREAM = 1_000_037  # rng stream id of the frame pool


class FrameSource(Protocol):
    """callable(rng, n) -> (images uint8 (n, H, W), masks uint8 (n, H, W))."""

    def __call__(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass
class TrainResult:
    """What a training run produced."""

    model: QuickNAT  # best-validation network, eval mode
    step: int  # optimizer steps done
    finished: bool  # False when stopped by ``stop_after`` (resume to continue)
    stopped_early: bool  # True when validation Dice stopped improving
    best_val: dict[str, float]  # validation metrics of the best model
    history: list[dict[str, float]] = field(default_factory=list)  # one entry per log line / val
    export_path: Path | None = None  # weights file written, if any


def prepare_batch(
    images: np.ndarray,
    masks: np.ndarray,
    input_size: tuple[int, int],
    flip: np.ndarray | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Frames and masks at their own size -> network tensors (n, 1, h, w) float, (n, h, w) long."""
    images = np.asarray(images)
    masks = np.asarray(masks)
    if images.ndim != 3 or images.shape != masks.shape:
        raise RsvError(
            f"frame source must return images and masks (n, H, W) of equal shape, got "
            f"{images.shape} and {masks.shape}"
        )
    x = np.stack([preprocess(img, input_size) for img in images])
    y = np.stack([resize_labels((m > 0).astype(np.uint8), input_size) for m in masks])
    if flip is not None:
        x[flip] = x[flip][:, :, ::-1]
        y[flip] = y[flip][:, :, ::-1]
    return (
        torch.from_numpy(np.ascontiguousarray(x))[:, None],
        torch.from_numpy(np.ascontiguousarray(y)).long(),
    )


class FramePool:
    """Training frames synthesized once at the network input size, cached on disk in chunks.

    Args:
        source: the frame source to draw from.
        size: number of frames.
        input_size: network input (h, w); frames are stored preprocessed (float16 in [0, 1]) with
            their nearest-neighbour resized masks.
        seed: run seed; chunk k is drawn with ``default_rng([seed, POOL_STREAM, k])``.
        cache_dir: folder for ``chunk_XXXX.npz`` files (None: keep in memory only).
        chunk: frames per chunk.
    """

    def __init__(
        self,
        source: FrameSource,
        size: int,
        input_size: tuple[int, int],
        seed: int,
        cache_dir: Path | None = None,
        chunk: int = 64,
        log: Callable[[str], None] | None = None,
    ):
        h, w = input_size
        self.x = np.empty((size, h, w), dtype=np.float16)
        self.y = np.empty((size, h, w), dtype=np.uint8)
        n_chunks = -(-size // chunk)
        start = time.monotonic()
        for k in range(n_chunks):
            lo, hi = k * chunk, min(size, (k + 1) * chunk)
            path = None if cache_dir is None else Path(cache_dir) / f"chunk_{k:04d}.npz"
            if path is not None and path.exists():
                with np.load(path) as z:
                    xk, yk = z["x"], z["y"]
                if xk.shape != (hi - lo, h, w):
                    raise RsvError(
                        f"cached pool chunk {path} has shape {xk.shape}, expected "
                        f"{(hi - lo, h, w)}: delete {path.parent} or use another --out folder"
                    )
            else:
                imgs, msks = source(np.random.default_rng([seed, POOL_STREAM, k]), hi - lo)
                xt, yt = prepare_batch(imgs, msks, input_size)
                xk, yk = xt[:, 0].numpy().astype(np.float16), yt.numpy().astype(np.uint8)
                if path is not None:
                    path.parent.mkdir(parents=True, exist_ok=True)
                    tmp = path.with_name(path.stem + ".tmp.npz")
                    np.savez(tmp, x=xk, y=yk)
                    tmp.replace(path)
            self.x[lo:hi], self.y[lo:hi] = xk, yk
            if log is not None:
                rate = (time.monotonic() - start) / (k + 1)
                log(
                    f"train-segmenter: frame pool {hi}/{size} "
                    f"(eta {rate * (n_chunks - k - 1) / 60:.1f} min)"
                )

    def __len__(self) -> int:
        return len(self.x)

    def batch(
        self, idx: np.ndarray, flip: np.ndarray | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.x[idx].astype(np.float32)
        y = self.y[idx].astype(np.int64)
        if flip is not None:
            x[flip] = x[flip][:, :, ::-1]
            y[flip] = y[flip][:, :, ::-1]
        return (
            torch.from_numpy(np.ascontiguousarray(x))[:, None],
            torch.from_numpy(np.ascontiguousarray(y)),
        )


def _atomic_save(obj: Any, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    tmp.replace(path)


def _lr_factor(config: TrainConfig) -> Callable[[int], float]:
    f = config.lr_final_fraction

    def factor(step: int) -> float:
        t = min(step, config.steps) / config.steps
        return float(f + (1.0 - f) * 0.5 * (1.0 + np.cos(np.pi * t)))

    return factor


def validate(model: QuickNAT, images, masks, config: TrainConfig) -> dict[str, float]:
    """Validation metrics of ``model`` (see :mod:`.evaluate`); leaves the model in eval mode."""
    seg = ThyroidSegmenter(model=model, input_size=config.input_size, optimize=False)
    return evaluate_frames(seg.predict, images, masks, config.min_area_px)


def train(
    train_source: FrameSource,
    val_source: FrameSource,
    config: TrainConfig,
    checkpoint_dir: Path | str,
    *,
    resume: bool = False,
    export_path: Path | str | None = None,
    stop_after: int | None = None,
    log: TextIO | None = sys.stderr,
    init_state: dict[str, torch.Tensor] | None = None,
    meta: dict[str, Any] | None = None,
) -> TrainResult:
    """Train QuickNAT; checkpoint, validate, stop early, export the best weights.

    Args:
        train_source: frames to learn from (phantoms used for training).
        val_source: held-out frames (phantoms never seen in training).
        config: settings.
        checkpoint_dir: folder for ``checkpoint.pt`` (created if needed).
        resume: continue from the checkpoint in ``checkpoint_dir``; without it an existing
            checkpoint is an error (it is never overwritten).
        export_path: write the best weights there (plus ``.sha256``) when training finishes.
        stop_after: stop (with a checkpoint) after this many steps in total, as if interrupted.
        log: stream for progress lines (None: silent).
        init_state: start from these weights (fine-tuning; a state dict of a QuickNAT of the
            configuration's width and kernel) instead of a random initialisation; ignored on
            resume (the checkpoint holds the weights). Set ``config.init_weights_sha256``.
        meta: more entries for the exported weights' meta (e.g. the data and split).
    """
    from rsv_drake.segmentation.weights import save_weights

    ckpt_dir = Path(checkpoint_dir)
    ckpt_path = ckpt_dir / CHECKPOINT_NAME
    if ckpt_path.exists() and not resume:
        raise RsvError(
            f"{ckpt_path} exists: pass --resume to continue it, or choose another --out folder"
        )
    if resume and not ckpt_path.exists():
        raise RsvError(f"cannot resume: no checkpoint at {ckpt_path}; run without --resume")
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    if config.threads is not None:
        torch.set_num_threads(int(config.threads))

    def say(text: str) -> None:
        if log is not None:
            print(text, file=log, flush=True)

    torch.manual_seed(config.seed)
    model = QuickNAT(
        filters=config.filters, kernel=config.kernel, drop_rate=config.drop_rate
    ).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, _lr_factor(config))

    step = 0
    history: list[dict[str, float]] = []
    best_state: dict[str, torch.Tensor] | None = None
    best_val: dict[str, float] = {}
    best_dice = -1.0
    bad_rounds = 0
    if resume:
        ck = torch.load(ckpt_path, map_location="cpu", weights_only=True)
        saved = dict(ck["config"])
        mine = config.to_dict()
        diff = [
            k
            for k in mine
            if k not in ("steps", "log_every", "threads") and saved.get(k) != mine[k]
        ]
        if diff:
            raise RsvError(
                f"cannot resume {ckpt_path}: settings {', '.join(diff)} differ from the "
                f"checkpoint's; use the same settings or another --out folder"
            )
        model.load_state_dict(ck["model"])
        optimizer.load_state_dict(ck["optimizer"])
        scheduler.load_state_dict(ck["scheduler"])
        torch.set_rng_state(ck["torch_rng"])
        step = int(ck["step"])
        history = list(ck["history"])
        best_state = ck["best_state"]
        best_val = dict(ck["best_val"])
        best_dice = float(ck["best_dice"])
        bad_rounds = int(ck["bad_rounds"])
        class_weights = ck["class_weights"]
        w0 = float(ck["w0"])
        say(f"train-segmenter: resumed {ckpt_path} at step {step}")
    else:
        if init_state is not None:
            try:
                model.load_state_dict(init_state, strict=True)
            except RuntimeError as exc:
                raise RsvError(
                    f"the initial weights do not fit a QuickNAT of width {config.filters} and "
                    f"kernel {config.kernel} ({str(exc).splitlines()[0][:120]}): take the "
                    "width and kernel from the weights file"
                ) from None
            say("train-segmenter: starting from the given weights (fine-tuning)")
        imgs, msks = train_source(
            np.random.default_rng([config.seed, CLASS_FREQ_STREAM]), config.class_weight_frames
        )
        _, y = prepare_batch(imgs, msks, config.input_size)
        cw, w0 = median_frequency_weights(class_frequencies(y.numpy(), 2))
        class_weights = torch.tensor(cw, dtype=torch.float32)
        say(
            f"train-segmenter: class weights {np.round(cw, 3).tolist()}, edge weight {w0:.2f}, "
            f"QuickNAT width {config.filters}, input {config.input_size}"
        )

    val_images, val_masks = val_source(
        np.random.default_rng([config.seed, VAL_STREAM]), config.val_frames
    )
    pool = None
    if config.pool_size > 0:
        pool = FramePool(
            train_source,
            config.pool_size,
            config.input_size,
            config.seed,
            ckpt_dir / "pool",
            config.pool_chunk,
            say,
        )

    def save_checkpoint() -> None:
        _atomic_save(
            {
                "config": config.to_dict(),
                "step": step,
                "model": model.state_dict(),
                "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict(),
                "torch_rng": torch.get_rng_state(),
                "history": history,
                "best_state": best_state,
                "best_val": best_val,
                "best_dice": best_dice,
                "bad_rounds": bad_rounds,
                "class_weights": class_weights,
                "w0": w0,
            },
            ckpt_path,
        )

    def run_validation() -> bool:
        """Validate; keep the best weights; return True when patience is exhausted."""
        nonlocal best_state, best_val, best_dice, bad_rounds
        metrics = validate(model, val_images, val_masks, config)
        model.train()
        score = metrics["dice"] if np.isfinite(metrics["dice"]) else 0.0
        score = score * metrics["presence_accuracy"]
        if score > best_dice:
            best_dice = score
            best_val = {k: float(v) for k, v in metrics.items()} | {"step": float(step)}
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
            bad_rounds = 0
        else:
            bad_rounds += 1
        history.append({"step": float(step)} | {f"val_{k}": float(v) for k, v in metrics.items()})
        say(
            f"train-segmenter: step {step} validation dice {metrics['dice']:.4f} presence "
            f"{metrics['presence_accuracy']:.4f} (best {best_val.get('dice', float('nan')):.4f} "
            f"at step {int(best_val.get('step', 0))})"
        )
        return config.patience > 0 and bad_rounds >= config.patience

    if init_state is not None and not resume:
        # the starting weights are the first candidate: fine-tuning never exports weights that
        # validate worse than the ones it started from
        run_validation()
        save_checkpoint()
    start = time.monotonic()
    start_step = step
    stopped_early = False
    running: list[float] = []
    limit = config.steps if stop_after is None else min(config.steps, int(stop_after))
    while step < limit:
        rng = np.random.default_rng([config.seed, step])
        if pool is None:
            imgs, msks = train_source(rng, config.batch_size)
            flip = rng.random(config.batch_size) < 0.5 if config.flip else None
            x, y = prepare_batch(imgs, msks, config.input_size, flip)
        else:
            idx = rng.integers(len(pool), size=config.batch_size)
            flip = rng.random(config.batch_size) < 0.5 if config.flip else None
            x, y = pool.batch(idx, flip)
        if config.gain_jitter > 0:
            g = rng.uniform(1 - config.gain_jitter, 1 + config.gain_jitter, config.batch_size)
            x = (x * torch.from_numpy(g.astype(np.float32))[:, None, None, None]).clamp(0, 1)
        optimizer.zero_grad(set_to_none=True)
        loss, parts = quicknat_loss(model(x), y, class_weights, w0)
        loss.backward()
        optimizer.step()
        scheduler.step()
        step += 1
        running.append(float(loss.detach()))
        if step % config.log_every == 0 or step == limit:
            rate = (time.monotonic() - start) / max(1, step - start_step)
            eta = rate * (config.steps - step)
            entry = {"step": float(step), "loss": float(np.mean(running)), "dice": parts["dice"]}
            history.append(entry)
            running = []
            say(
                f"train-segmenter: step {step}/{config.steps} loss {entry['loss']:.4f} "
                f"batch dice {parts['dice']:.3f} lr {scheduler.get_last_lr()[0]:.2e} "
                f"({rate:.2f} s/step, eta {eta / 60:.1f} min)"
            )
        validated = False
        if config.val_every and step % config.val_every == 0:
            stopped_early = run_validation()
            validated = True
        if validated or step % config.checkpoint_every == 0 or step == limit:
            save_checkpoint()
        if stopped_early:
            say(f"train-segmenter: validation Dice has not improved for {config.patience} rounds")
            break

    finished = stopped_early or step >= config.steps
    if finished and (not history or "val_dice" not in history[-1] or history[-1]["step"] != step):
        run_validation()
        save_checkpoint()
    result_model = QuickNAT(
        filters=config.filters, kernel=config.kernel, drop_rate=config.drop_rate
    )
    result_model.load_state_dict(best_state if best_state is not None else model.state_dict())
    result_model.eval()
    written = None
    if finished and export_path is not None:
        meta = {
            "command": "rsv train-segmenter",
            "config": json.dumps(config.to_dict()),
            "steps_done": step,
            "best_val": json.dumps(best_val),
            "class_weights": [float(v) for v in class_weights],
            "w0": float(w0),
            "torch": str(torch.__version__),
        } | dict(meta or {})
        written = save_weights(export_path, result_model, config.input_size, meta=meta)
        say(f"train-segmenter: wrote {written} (+ .sha256)")
    return TrainResult(
        model=result_model,
        step=step,
        finished=finished,
        stopped_early=stopped_early,
        best_val=best_val,
        history=history,
        export_path=written,
    )
