"""Is a frame like the frames the segmenter was trained on?

QuickNAT learned thyroid from synthesized B-mode frames of a neck (:mod:`rsv_drake.segmentation.
data`): skin, fat, strap muscles, the lobes, the trachea's shadow, the carotid, seen through our
linear probe. On a frame of something else (a spine phantom, a liver, a frame grabber showing a
menu) it still answers, and what it marks is not thyroid. :class:`TrainingDomain` says how far a
frame lies from the training frames, so that such frames are reported and left unsegmented rather
than turned silently into thyroid.

Features (:func:`frame_features`, on the network's input: the frame resampled to the training
geometry and scaled to [0, 1]): mean and spread of the grey levels in eight depth bands (the
layered anatomy of a neck has its own depth profile), grey-level quantiles, the dark and saturated
fractions, the speckle's mean gradients along both axes, and how much the column means vary
(shadows, bright vertical structures). A frame's distance is the Mahalanobis distance of its
features from those of frames drawn as training draws them (the training source, its domain
randomization, the weights' seed), with a covariance shrunk toward its diagonal so that a few
hundred frames estimate 26 features stably, and every feature's spread at least
:data:`MIN_FEATURE_STD`. A frame is in the domain when its distance is at most the
``threshold``: the largest distance among the fitting frames times ``margin`` (1.25), so that
held-out training-like frames and our scans' frames pass (RESULTS.md gives the measured rates).

The statistics live beside the weights (``<weights>.domain.json``, written by
``rsv fit-segmenter-domain``); weights without them are segmented unchecked, and the output says so.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rsv_drake.errors import FileFormatError, RsvError

FORMAT = "rsv_segmenter_domain"
VERSION = 1
DEPTH_BANDS = 8
QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)
DARK_LEVEL = 0.03  # grey / 255 below which a pixel counts as dark (no echo)
BRIGHT_LEVEL = 0.9  # ... above which as saturated
SHRINKAGE = 0.1  # covariance shrunk this far toward its diagonal
# Smallest spread of a feature: the training frames never saturate (bright_fraction is 0 in all),
# and a zero variance would make one bright pixel an infinite distance. 1e-3 is 0.1 % of a
# frame's pixels for the fractions, a quarter grey level for the means.
MIN_FEATURE_STD = 1e-3
DEFAULT_MARGIN = 1.25

FEATURE_NAMES = (
    [f"band{i}_mean" for i in range(DEPTH_BANDS)]
    + [f"band{i}_std" for i in range(DEPTH_BANDS)]
    + [f"q{int(q * 100):02d}" for q in QUANTILES]
    + ["dark_fraction", "bright_fraction", "grad_lateral", "grad_axial", "column_mean_std"]
)


def frame_features(x: np.ndarray) -> np.ndarray:
    """The domain features of one network input ``x`` ((h, w) float in [0, 1]); float64."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] < DEPTH_BANDS or x.shape[1] < 2:
        raise RsvError(f"domain features need a 2-D network input, got shape {x.shape}")
    bands = np.array_split(x, DEPTH_BANDS, axis=0)
    feats = [b.mean() for b in bands] + [b.std() for b in bands]
    feats += list(np.quantile(x, QUANTILES))
    feats += [
        float((x < DARK_LEVEL).mean()),
        float((x > BRIGHT_LEVEL).mean()),
        float(np.abs(np.diff(x, axis=1)).mean()),
        float(np.abs(np.diff(x, axis=0)).mean()),
        float(x.mean(axis=0).std()),
    ]
    return np.asarray(feats, dtype=np.float64)


@dataclass
class TrainingDomain:
    """Feature statistics of training-like frames and the distance that bounds the domain.

    Attributes:
        mean: (F,) feature means of the fitting frames.
        precision: (F, F) inverse of their shrunk covariance.
        threshold: frames at a larger Mahalanobis distance are outside the domain.
        fit_distances: summary of the fitting frames' own distances (max, quantiles).
        meta: how the statistics were made (frames, seed, source, weights).
    """

    mean: np.ndarray
    precision: np.ndarray
    threshold: float
    fit_distances: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    def distance(self, x: np.ndarray) -> float:
        """Mahalanobis distance of a network input's features from the training frames'."""
        d = frame_features(x) - self.mean
        return float(np.sqrt(max(float(d @ self.precision @ d), 0.0)))

    def contains(self, x: np.ndarray) -> bool:
        return self.distance(x) <= self.threshold

    def to_dict(self) -> dict:
        return {
            "format": FORMAT,
            "version": VERSION,
            "features": list(FEATURE_NAMES),
            "mean": self.mean.tolist(),
            "precision": self.precision.tolist(),
            "threshold": float(self.threshold),
            "fit_distances": self.fit_distances,
            "meta": self.meta,
        }

    def save(self, path: str | Path) -> Path:
        """Write the statistics as JSON; refuses to overwrite an existing file."""
        path = Path(path)
        if path.exists():
            raise RsvError(f"{path} exists; remove it or choose another --out")
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=1) + "\n")
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> TrainingDomain:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except OSError as exc:
            raise FileFormatError(f"cannot read {path}: {exc.strerror}") from None
        except json.JSONDecodeError as exc:
            raise FileFormatError(
                f"{path} is not JSON ({exc.msg}); regenerate it with rsv fit-segmenter-domain"
            ) from None
        if data.get("format") != FORMAT or data.get("features") != list(FEATURE_NAMES):
            raise FileFormatError(
                f"{path} holds no segmenter domain statistics of this version; regenerate it "
                "with rsv fit-segmenter-domain"
            )
        return cls(
            mean=np.asarray(data["mean"], dtype=float),
            precision=np.asarray(data["precision"], dtype=float),
            threshold=float(data["threshold"]),
            fit_distances=dict(data.get("fit_distances", {})),
            meta=dict(data.get("meta", {})),
        )


def fit_domain(
    inputs: np.ndarray, *, margin: float = DEFAULT_MARGIN, meta: dict | None = None
) -> TrainingDomain:
    """Fit the domain to network inputs of training-like frames ((n, h, w) floats in [0, 1]).

    Raises:
        RsvError: too few frames for the features (fewer than twice as many as features).
    """
    inputs = np.asarray(inputs)
    n = inputs.shape[0]
    k = len(FEATURE_NAMES)
    if n < 2 * k:
        raise RsvError(f"fitting the training domain needs at least {2 * k} frames, got {n}")
    if not (np.isfinite(margin) and margin >= 1.0):
        raise RsvError(f"domain margin must be at least 1, got {margin}")
    feats = np.stack([frame_features(x) for x in inputs])
    mean = feats.mean(axis=0)
    cov = np.cov(feats, rowvar=False)
    diag = np.diag(np.diag(cov))
    shrunk = (1.0 - SHRINKAGE) * cov + SHRINKAGE * diag + MIN_FEATURE_STD**2 * np.eye(k)
    precision = np.linalg.inv(shrunk)
    d = feats - mean
    dist = np.sqrt(np.maximum(np.einsum("ni,ij,nj->n", d, precision, d), 0.0))
    summary = {
        "frames": int(n),
        "max": float(dist.max()),
        "q50": float(np.quantile(dist, 0.5)),
        "q95": float(np.quantile(dist, 0.95)),
        "q99": float(np.quantile(dist, 0.99)),
        "margin": float(margin),
    }
    return TrainingDomain(mean, precision, float(dist.max() * margin), summary, dict(meta or {}))


def domain_path(weights: str | Path) -> Path:
    """Where the domain statistics of a weights file live: ``<weights stem>.domain.json``."""
    weights = Path(weights)
    return weights.with_name(weights.stem + ".domain.json")


def load_domain(weights: str | Path) -> TrainingDomain | None:
    """The domain statistics beside ``weights``, or None when there are none."""
    path = domain_path(weights)
    return TrainingDomain.load(path) if path.is_file() else None
