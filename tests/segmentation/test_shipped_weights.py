"""The shipped QuickNAT weights on held-out phantom frames: Dice >= 0.92, presence >= 0.98.

The frames are those of ``rsv eval-segmenter`` with its defaults, fewer of them: the random test
variants of cirs074 (``make_eval_sources``, seed stream ``TEST_VARIANT_STREAM``) at the weights'
training seed, frames drawn with ``default_rng([seed, EVAL_STREAM, i])`` for phantom ``i``. A
source draws its frames one after another from that generator, so the frames here are the first
``FRAMES_PER_PHANTOM`` of each phantom's 200 in the full evaluation.

Dice is :func:`rsv_drake.segmentation.evaluate.evaluate_frames`'s: the mean over frames that
contain thyroid of each frame's Dice, over all phantoms' frames together (the ``dice`` key of
``rsv eval-segmenter --json``, its "all" row); presence accuracy is the fraction of all frames
whose predicted presence matches the truth.

Held out: ``test_frames_are_held_out`` rebuilds what ``rsv train-segmenter`` trained on and
selected the model with, from the training configuration and the synthetic data (phantoms,
random variants, sampled populations) stored in the weights file, and checks
that no test phantom is one of them and that no test frame generator starts in the state of a
generator training or validation drew frames or batches from. That these are the shipped weights'
phantoms was checked once: ``make_sources(0)`` reproduces the class weights and edge weight stored
in the file (64 training frames) and the stored best validation figures (96 frames) exactly.

Measured (seed 0; Dice / presence) with the weights fine-tuned on sampled necks (2b894d95...):
the full evaluation, 600 frames, 0.9570 / 0.9917; these 120 frames 0.9552 / 0.9917 (1 wrong).
The cirs074-only weights before them (50ee9efa...) had 0.9596 / 0.9900 and 0.9696 / 0.9917, and
presence at other eval seeds down to 0.975: the presence claim holds with a margin of one frame
in these 120, not more. On sampled adult necks (the last test) the earlier weights scored
0.905 / 0.896 over 2000 frames of 40 held-out necks, these 0.947 / 0.979.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from rsv_drake.segmentation.weights import DEFAULT_WEIGHTS

DICE_MIN = 0.92  # the claim: Dice on held-out phantom frames
PRESENCE_MIN = 0.98  # the claim: thyroid-presence accuracy on held-out phantom frames
FRAMES_PER_PHANTOM = 40  # rsv eval-segmenter: 200; 120 frames, about a minute of CPU

pytestmark = pytest.mark.skipif(
    not DEFAULT_WEIGHTS.is_file(),
    reason=f"shipped weights {DEFAULT_WEIGHTS} are absent (rsv train-segmenter --install)",
)


def _train_config():
    from rsv_drake.segmentation.config import TrainConfig
    from rsv_drake.segmentation.weights import read_weights

    return TrainConfig(**json.loads(read_weights(DEFAULT_WEIGHTS).meta["config"]))


def _cli_defaults(command: str):
    from rsv_drake.cli import build_parser

    return build_parser().parse_args([command])


def _state(entropy: list[int]) -> tuple[int, ...]:
    # SeedSequence ignores trailing zeros ([s, k, 0] == [s, k]): compare states, not lists.
    return tuple(np.random.SeedSequence(entropy).generate_state(4).tolist())


def _definition(phantom) -> dict:
    return {k: v for k, v in phantom.definition.resolved.items() if k != "name"}


@pytest.mark.slow  # builds 16 phantoms and imports torch: 15 s on a busy 2-core machine
def test_frames_are_held_out():
    from rsv_drake.segmentation.cli import EVAL_STREAM
    from rsv_drake.segmentation.data import (
        make_eval_sources,
        synthetic_from_meta,
        synthetic_sources,
    )
    from rsv_drake.segmentation.train import CLASS_FREQ_STREAM, POOL_STREAM, VAL_STREAM
    from rsv_drake.segmentation.weights import read_weights

    cfg = _train_config()
    data = synthetic_from_meta(read_weights(DEFAULT_WEIGHTS).meta)
    ev = _cli_defaults("eval-segmenter")
    train_src, val_src = synthetic_sources(cfg.seed, data)
    test = make_eval_sources(cfg.seed, ev.phantoms, ev.random_variants)
    seen = train_src.phantoms + val_src.phantoms
    necks = sum(p[1] for p in (data["train_population"], data["val_population"]) if p)
    named = len(data["train_phantoms"]) + len(data["val_phantoms"])
    assert len(seen) == named + data["random_train_variants"] + data["random_val_variants"] + necks
    assert len(test) == len(ev.phantoms) + ev.random_variants > 0
    for name, src in test.items():
        (ph,) = src.phantoms
        assert name not in {p.name for p in seen}
        assert all(_definition(ph) != _definition(p) for p in seen), name

    # Every generator training drew frames or batches from (train.py's module docstring).
    chunks = math.ceil(cfg.pool_size / cfg.pool_chunk)
    used = {_state([cfg.seed, k]) for k in range(cfg.steps)}
    used |= {_state([cfg.seed, POOL_STREAM, k]) for k in range(chunks)}
    used |= {_state([cfg.seed, VAL_STREAM]), _state([cfg.seed, CLASS_FREQ_STREAM])}
    assert len(used) == cfg.steps + chunks + 2
    assert not used & {_state([cfg.seed, EVAL_STREAM, i]) for i in range(len(test))}


@pytest.mark.slow
def test_shipped_weights_on_held_out_frames():
    from rsv_drake.segmentation.cli import EVAL_STREAM
    from rsv_drake.segmentation.data import make_eval_sources
    from rsv_drake.segmentation.evaluate import evaluate_frames
    from rsv_drake.segmentation.inference import ThyroidSegmenter
    from rsv_drake.segmentation.system import DEFAULT_MIN_AREA_PX

    seed = _train_config().seed  # rsv eval-segmenter's default seed
    ev = _cli_defaults("eval-segmenter")
    seg = ThyroidSegmenter(threads=ev.threads)
    sources = make_eval_sources(seed, ev.phantoms, ev.random_variants)
    rows = {}
    for i, (name, src) in enumerate(sources.items()):
        images, masks = src(np.random.default_rng([seed, EVAL_STREAM, i]), FRAMES_PER_PHANTOM)
        rows[name] = evaluate_frames(seg.predict, images, masks, DEFAULT_MIN_AREA_PX)
    # The pooled figures of rsv eval-segmenter: per-frame means over all phantoms' frames.
    with_thyroid = sum(r["frames_with_thyroid"] for r in rows.values())
    frames = sum(r["frames"] for r in rows.values())
    dice = sum(r["dice"] * r["frames_with_thyroid"] for r in rows.values()) / with_thyroid
    presence = sum(r["presence_accuracy"] * r["frames"] for r in rows.values()) / frames
    table = "; ".join(
        f"{n}: dice {r['dice']:.4f} over {r['frames_with_thyroid']}, "
        f"presence {r['presence_accuracy']:.4f} over {r['frames']}"
        for n, r in rows.items()
    )
    assert frames == FRAMES_PER_PHANTOM * len(rows) and 0 < with_thyroid < frames, table
    assert dice >= DICE_MIN, f"dice {dice:.4f} < {DICE_MIN} ({table})"
    assert presence >= PRESENCE_MIN, f"presence {presence:.4f} < {PRESENCE_MIN} ({table})"


POPULATION_SEED = 200  # held out: the RESULTS table's population (rsv phantom sample --seed 200)
POPULATION_NECKS = 10  # its first necks; 20 frames each, 200 frames
POPULATION_FRAMES = 20
POPULATION_PRESENCE_MIN = 0.95  # measured 0.979 over 2000 frames of 40 necks: the claim is 0.97


@pytest.mark.slow  # draws 10 necks and synthesizes 200 frames: about a minute
def test_shipped_weights_on_held_out_sampled_necks():
    """Necks drawn across the adult range (not cirs074's family), from a population seed the
    weights neither trained nor were chosen on; the frames are the first 20 of each neck's in
    ``rsv eval-segmenter --population`` of that seed's folder."""
    from rsv_drake.segmentation.cli import EVAL_STREAM
    from rsv_drake.segmentation.data import (
        SynthesizedSweepSource,
        population_phantoms,
        synthetic_from_meta,
    )
    from rsv_drake.segmentation.evaluate import combine, evaluate_frames
    from rsv_drake.segmentation.inference import ThyroidSegmenter
    from rsv_drake.segmentation.system import DEFAULT_MIN_AREA_PX
    from rsv_drake.segmentation.weights import read_weights

    data = synthetic_from_meta(read_weights(DEFAULT_WEIGHTS).meta)
    used = {int(p[0]) for p in (data["train_population"], data["val_population"]) if p}
    assert POPULATION_SEED not in used
    seed = _train_config().seed
    seg = ThyroidSegmenter(threads=2)
    rows = []
    for i, ph in enumerate(population_phantoms((POPULATION_SEED, POPULATION_NECKS))):
        src = SynthesizedSweepSource([ph])
        images, masks = src(np.random.default_rng([seed, EVAL_STREAM, i]), POPULATION_FRAMES)
        rows.append(evaluate_frames(seg.predict, images, masks, DEFAULT_MIN_AREA_PX))
    pooled = combine(rows)
    table = ", ".join(f"{r['dice']:.3f}/{r['presence_accuracy']:.2f}" for r in rows)
    assert pooled["frames"] == POPULATION_NECKS * POPULATION_FRAMES
    assert pooled["dice"] >= DICE_MIN, f"dice {pooled['dice']:.4f} (per neck {table})"
    assert pooled["presence_accuracy"] >= POPULATION_PRESENCE_MIN, (
        f"presence {pooled['presence_accuracy']:.4f} (per neck {table})"
    )
    print(f"sampled necks: dice {pooled['dice']:.4f}, presence {pooled['presence_accuracy']:.4f}")
