"""Segmenter latency: per-frame QuickNAT inference on the CPU, batch 1, at the deployed size.

:func:`run_bench_segment` (``rsv bench segment``) measures

- the deployed configuration (the shipped weights' width and input size, or the training
  defaults when no weights are shipped) end to end: ``ThyroidSegmenter.predict`` on a full-size
  uint8 frame, i.e. resize to the network input, network, resize of the scores back, threshold;
  this is ``latency_ms``;
- the inference techniques on that configuration (network only): eager eval mode, channels_last,
  batch-norm folding, TorchScript + freeze, and their combinations;
- the width x input-size grid with the deployed technique (network only).

Every figure is the median of repeated runs after warm-up, with ``torch.set_num_threads(threads)``
(2 by default, the target machine). Random weights are used where no trained weights exist: the
latency of a dense network does not depend on its weight values.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from rsv_drake.machine import describe_machine, machine_info
from rsv_drake.segmentation.inference import ThyroidSegmenter, optimize_for_cpu
from rsv_drake.segmentation.quicknat import QuickNAT

DEFAULT_FRAME_SHAPE = (450, 254)  # (depth, lateral) pixels when the synthesizer is absent
WIDTHS = (64, 32, 16, 8)
SIZES = ((256, 128), (224, 128), (192, 112), (160, 96), (128, 64))
TECHNIQUES: dict[str, dict[str, bool]] = {
    "eager": {"fold_bn": False, "channels_last": False, "script": False},
    "eager+channels_last": {"fold_bn": False, "channels_last": True, "script": False},
    "bn_fold": {"fold_bn": True, "channels_last": False, "script": False},
    "script+freeze": {"fold_bn": False, "channels_last": False, "script": True},
    "bn_fold+script+freeze": {"fold_bn": True, "channels_last": False, "script": True},
    "bn_fold+script+freeze+channels_last": {"fold_bn": True, "channels_last": True, "script": True},
}
DEPLOYED_TECHNIQUE = "bn_fold+script+freeze+channels_last"  # what ThyroidSegmenter uses


def _median_ms(fn: Callable[[], object], budget_s: float, min_runs: int, max_runs: int) -> dict:
    """Median / p90 wall time (ms) of ``fn`` after 3 warm-up calls."""
    for _ in range(3):
        fn()
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    n = int(np.clip(budget_s / max(first, 1e-4), min_runs, max_runs))
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    t = np.array(times) * 1e3
    return {"median_ms": float(np.median(t)), "p90_ms": float(np.percentile(t, 90)), "runs": n}


def _bn_statistics(model: QuickNAT, seed: int = 0) -> QuickNAT:
    """Give random weights plausible BN statistics (positive scales) so folding applies."""
    g = torch.Generator().manual_seed(seed)
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.copy_(torch.rand(m.num_features, generator=g) - 0.5)
            m.running_var.copy_(torch.rand(m.num_features, generator=g) + 0.5)
            m.weight.data.copy_(torch.rand(m.num_features, generator=g) + 0.5)
    return model.eval()


def network_latency(
    filters: int,
    input_size: tuple[int, int],
    technique: str,
    *,
    kernel: int = 5,
    budget_s: float = 1.5,
    max_runs: int = 50,
) -> dict:
    """Median batch-1 latency (ms) of the network alone with one technique of :data:`TECHNIQUES`."""
    torch.manual_seed(0)
    model = _bn_statistics(QuickNAT(filters=filters, kernel=kernel))
    opts = TECHNIQUES[technique]
    net, cl = optimize_for_cpu(model, input_size, **opts)
    x = torch.rand(1, 1, *input_size)
    if cl:
        x = x.contiguous(memory_format=torch.channels_last)

    def call():
        with torch.inference_mode():
            return net(x)

    return _median_ms(call, budget_s, 5, max_runs)


def onnxruntime_latency(
    filters: int, input_size: tuple[int, int], threads: int, *, budget_s: float = 1.5
) -> dict | None:
    """Latency with ONNX Runtime (BN-folded model, torch.onnx dynamo export); None if absent."""
    import tempfile
    import warnings

    try:
        import onnxruntime as ort
    except ImportError:
        return None
    torch.manual_seed(0)
    from rsv_drake.segmentation.inference import fold_batchnorm

    model = fold_batchnorm(_bn_statistics(QuickNAT(filters=filters)))
    x = torch.rand(1, 1, *input_size)
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        path = Path(tmp) / "quicknat.onnx"
        try:
            torch.onnx.export(model, (x,), dynamo=True, verbose=False).save(str(path))
        except Exception as exc:  # noqa: BLE001 - report, do not fail the benchmark
            return {"error": f"{type(exc).__name__}: {str(exc).splitlines()[0][:100]}"}
        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
        sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    xn = x.numpy()
    return _median_ms(lambda: sess.run(None, {name: xn}), budget_s, 5, 50)


def compile_latency(
    filters: int, input_size: tuple[int, int], *, budget_s: float = 1.5
) -> dict | None:
    """Latency with torch.compile (inductor) of the BN-folded model; None if it fails."""
    from rsv_drake.segmentation.inference import fold_batchnorm

    torch.manual_seed(0)
    model = fold_batchnorm(_bn_statistics(QuickNAT(filters=filters)))
    x = torch.rand(1, 1, *input_size)
    try:
        net = torch.compile(model, dynamic=False)
        t0 = time.perf_counter()
        with torch.inference_mode():
            net(x)
        compile_s = time.perf_counter() - t0
    except Exception as exc:  # noqa: BLE001 - report, do not fail the benchmark
        return {"error": f"{type(exc).__name__}: {str(exc).splitlines()[0][:100]}"}

    def call():
        with torch.inference_mode():
            return net(x)

    return _median_ms(call, budget_s, 5, 50) | {"compile_s": compile_s}


def _frame_shape() -> tuple[int, int]:
    try:
        from rsv_drake.imaging.probe import ProbeConfig

        return tuple(ProbeConfig().shape)
    except (ImportError, AttributeError):
        return DEFAULT_FRAME_SHAPE


def _deployed() -> tuple[int, tuple[int, int], str]:
    """(width, input size, source) of the deployed network."""
    from rsv_drake.errors import RsvError
    from rsv_drake.segmentation.config import TrainConfig
    from rsv_drake.segmentation.weights import DEFAULT_WEIGHTS, read_weights

    try:
        wf = read_weights(DEFAULT_WEIGHTS)
        return int(wf.hyper_parameters["filters"]), wf.input_size, "shipped weights"
    except RsvError:
        cfg = TrainConfig()
        return cfg.filters, cfg.input_size, "training defaults (no shipped weights)"


def run_bench_segment(
    json_out: Path | str | None = None,
    *,
    threads: int = 2,
    widths: tuple[int, ...] = WIDTHS,
    sizes: tuple[tuple[int, int], ...] = SIZES,
    grid: bool = True,
    extra: bool = False,
    deployed: tuple[int, tuple[int, int]] | None = None,
    budget_s: float = 1.5,
    log=sys.stdout,
) -> dict:
    """Measure segmenter latency; print tables; return (and optionally write) the figures.

    Returns:
        {"latency_ms": deployed end-to-end median, "deployed": {...}, "techniques": [...],
         "grid": [...], "machine": {...}}.
    """
    torch.set_num_threads(int(threads))
    if deployed is None:
        width, size, source = _deployed()
    else:
        width, size, source = int(deployed[0]), tuple(deployed[1]), "given"
    frame_shape = _frame_shape()

    def say(text: str = "") -> None:
        if log is not None:
            print(text, file=log, flush=True)

    say(
        f"segmenter latency, batch 1, torch {torch.__version__}, {threads} threads, "
        f"on {describe_machine()}"
    )
    say(f"deployed: QuickNAT width {width}, input {size[0]}x{size[1]} ({source})")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    say(f"load average at start: {load:.2f} (other processes on these cores inflate the figures)")

    torch.manual_seed(0)
    model = _bn_statistics(QuickNAT(filters=width))
    seg = ThyroidSegmenter(model=model, input_size=size)
    frame = np.random.default_rng(0).integers(0, 256, size=frame_shape, dtype=np.uint8)
    e2e = _median_ms(lambda: seg.predict(frame), 2 * budget_s, 20, 100)
    say(
        f"end to end (predict on a {frame_shape[0]}x{frame_shape[1]} frame, "
        f"{DEPLOYED_TECHNIQUE}): median {e2e['median_ms']:.1f} ms, p90 {e2e['p90_ms']:.1f} ms "
        f"({e2e['runs']} runs)"
    )

    say("\ntechniques (network only, deployed width and size):")
    say(f"  {'technique':<38} {'median ms':>10} {'p90 ms':>8}")
    techniques = []
    for name in TECHNIQUES:
        r = network_latency(width, size, name, budget_s=budget_s)
        techniques.append({"technique": name} | r)
        say(f"  {name:<38} {r['median_ms']:>10.1f} {r['p90_ms']:>8.1f}")
    if extra:
        for name, r in (
            (
                "onnxruntime (bn_fold, dynamo export)",
                onnxruntime_latency(width, size, threads, budget_s=budget_s),
            ),
            ("torch.compile (bn_fold, inductor)", compile_latency(width, size, budget_s=budget_s)),
        ):
            if r is None:
                say(f"  {name:<38} {'not installed':>10}")
            elif "error" in r:
                say(f"  {name:<38} failed: {r['error']}")
            else:
                say(f"  {name:<38} {r['median_ms']:>10.1f} {r['p90_ms']:>8.1f}")
            techniques.append({"technique": name} | (r or {"error": "not installed"}))

    rows = []
    if grid:
        say(f"\nwidth x input size ({DEPLOYED_TECHNIQUE}, network only, median ms):")
        say("  width " + "".join(f"{f'{h}x{w}':>10}" for h, w in sizes))
        for f in widths:
            cells = []
            for s in sizes:
                budget = budget_s * (0.6 if f < 64 else 0.3)
                r = network_latency(f, s, DEPLOYED_TECHNIQUE, budget_s=budget, max_runs=30)
                rows.append({"width": f, "input_size": list(s)} | r)
                cells.append(r["median_ms"])
            say(f"  {f:>5} " + "".join(f"{c:>10.1f}" for c in cells))
    result = {
        "latency_ms": e2e["median_ms"],
        "latency_p90_ms": e2e["p90_ms"],
        "target_ms": 1000.0 / 30.0,
        "deployed": {
            "width": width,
            "input_size": list(size),
            "frame_shape": list(frame_shape),
            "technique": DEPLOYED_TECHNIQUE,
            "source": source,
        },
        "techniques": techniques,
        "grid": rows,
        "machine": machine_info() | {"threads": threads, "load_average_start": load},
    }
    if json_out is not None:
        path = Path(json_out)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=2) + "\n")
        say(f"\nwrote {path}")
    return result
