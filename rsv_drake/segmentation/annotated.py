"""Annotated recordings as training and evaluation frames: a FrameSource over a directory.

``rsv train-segmenter --source sequences DIR`` and ``rsv eval-segmenter --source sequences DIR``
read every annotated recording below ``DIR`` (sub-folders included):

- **Sequence pairs** (PLUS / 3D Slicer sequence files ``.igs.mha``, ``.seq.mha``, ``.mha``,
  ``.seq.nrrd``, ``.igs.nrrd``): a B-mode sweep ``X.<ext>`` (or ``X_bmode.<ext>``,
  ``X_image.<ext>``) and its label sweep ``X_mask.<ext>`` (or ``_label``, ``_labels``,
  ``_labelmap``, ``_segmentation``, ``_seg``, also with ``-``) in the same folder, one label
  frame per B-mode frame, of the same size. ``rsv scan --out DIR`` writes its sweeps this way
  (``DIR/sweeps/right_bmode.igs.mha`` + ``right_mask.igs.mha``). Frames whose image status is
  INVALID, and blank frames, are left out. Plain ``.nrrd`` files are volumes, not sequences,
  and are not read.
- **PNG pairs**: ``name.png`` + ``name_mask.png`` (any label suffix above) in one folder, or
  ``images/name.png`` + ``masks/name.png`` (or ``labels/``). PNGs whose names differ only in a
  trailing frame number (``sweep3_0001.png``, ``sweep3_0002.png``) are one recording.

Label > 0 is thyroid. Pixel spacing: for a sequence, from its Image-to-Probe calibration (per-frame
``ImageToProbe`` transforms, or a PLUS configuration beside it: ``X_config.xml``, ``X.xml``, or
the folder's only ``.xml``), else its ElementSpacing when that is not ``1 1 1``; for PNGs, and to
override, ``--pixel-spacing-mm LATERAL AXIAL``. The configuration's clip rectangle, when given,
is the image region. Row 0 is the transducer face.

Every frame is mapped into the geometry the network was trained on exactly as ``rsv segment``
maps it (:func:`~rsv_drake.segmentation.sweep_segmentation.plan_segmentation` and
:func:`~rsv_drake.segmentation.sweep_segmentation.training_frames`): cut into windows of 38 mm x
37-55 mm (narrower frames padded with black, wider ones tiled, deeper ones cut at 45 mm), each
window resampled to the synthesizer's frame size (:data:`FRAME_SHAPE`), the label map
nearest-neighbour. A frame of another spacing thus becomes what a synthesized training frame is.

Held-out split: by recording, never by frame (neighbouring frames of a sweep are near copies).
:func:`split_recordings` takes explicit names or a fraction; with a fraction the recordings are
ordered by the SHA-256 of their names (deterministic, independent of the seed and of the
order the files are found in; adding a recording moves at most one other).
"""

from __future__ import annotations

import hashlib
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rsv_drake.errors import RsvError

SEQUENCE_EXTENSIONS = (".igs.mha", ".seq.mha", ".seq.nrrd", ".igs.nrrd", ".mha")
PNG_EXTENSIONS = (".png",)
LABEL_SUFFIXES = ("mask", "masks", "label", "labels", "labelmap", "segmentation", "seg")
BMODE_SUFFIXES = ("bmode", "image", "img")
IMAGE_FOLDERS = ("images", "image", "bmode")
MASK_FOLDERS = ("masks", "mask", "labels", "label")
NAMING_HELP = (
    "name a B-mode sweep X.igs.mha (or X_bmode.igs.mha) and its labels X_mask.igs.mha (or "
    "_label, _segmentation), or a PNG name.png and name_mask.png"
)


def _frame_shape() -> tuple[int, int]:
    from rsv_drake.imaging.probe import ProbeConfig

    return tuple(int(v) for v in ProbeConfig().shape)


FRAME_SHAPE: tuple[int, int] = (900, 254)  # the synthesizer's frame (depth x lateral pixels)


@dataclass(frozen=True)
class AnnotatedPair:
    """One B-mode file (a sweep or a PNG) and its label file."""

    recording: str  # the split unit: sweep path relative to DIR, or a PNG group
    image: Path
    label: Path
    kind: str  # "sequence" or "png"
    config: Path | None = None  # PLUS configuration beside a sweep


def _split_ext(name: str, extensions: tuple[str, ...]) -> tuple[str, str] | None:
    low = name.lower()
    for ext in extensions:
        if low.endswith(ext) and len(name) > len(ext):
            return name[: -len(ext)], ext
    return None


def _strip_suffix(stem: str, suffixes: tuple[str, ...]) -> str | None:
    low = stem.lower()
    for suf in suffixes:
        for sep in ("_", "-", "."):
            tail = sep + suf
            if low.endswith(tail) and len(stem) > len(tail):
                return stem[: -len(tail)]
    return None


def _png_group(rel_stem: str) -> str:
    """A PNG's recording: its name without a trailing frame number."""
    g = re.sub(r"[_\-. ]*\d+$", "", rel_stem)
    return g or rel_stem


def _plus_config_for(image: Path, base: str) -> Path | None:
    folder = image.parent
    for name in (f"{base}_config.xml", f"{base}.xml", f"{image.name.split('.')[0]}_config.xml"):
        if (folder / name).is_file():
            return folder / name
    xmls = sorted(folder.glob("*.xml"))
    return xmls[0] if len(xmls) == 1 else None


def discover(directory: str | Path) -> list[AnnotatedPair]:
    """Every B-mode + label pair below ``directory`` (see the module docstring), sorted.

    Raises:
        RsvError: no directory, no pairs, a B-mode file without its label file (or with two), or
            a label file without its B-mode file; the message names the file and the fix.
    """
    root = Path(directory)
    if not root.is_dir():
        raise RsvError(f"{root} is not a directory: give the folder holding the annotated sweeps")
    files = sorted(p for p in root.rglob("*") if p.is_file())
    pairs: list[AnnotatedPair] = []
    # (folder, base) -> {"image": [paths], "label": [paths]}
    groups: dict[tuple[Path, str], dict[str, list[Path]]] = {}
    for p in files:
        if p.parent.name.lower() in MASK_FOLDERS and _split_ext(p.name, PNG_EXTENSIONS):
            continue  # paired from the images folder below
        if p.parent.name.lower() in IMAGE_FOLDERS and _split_ext(p.name, PNG_EXTENSIONS):
            stem, _ = _split_ext(p.name, PNG_EXTENSIONS)
            masks = [
                p.parent.parent / d / p.name
                for d in MASK_FOLDERS
                if (p.parent.parent / d / p.name).is_file()
            ]
            if not masks:
                raise RsvError(
                    f"{p} has no mask: save it as {p.parent.parent / 'masks' / p.name} "
                    "(same name in a masks/ folder beside images/)"
                )
            rel = p.relative_to(root).with_name(stem).as_posix()
            pairs.append(AnnotatedPair(_png_group(rel), p, masks[0], "png"))
            continue
        split = _split_ext(p.name, SEQUENCE_EXTENSIONS) or _split_ext(p.name, PNG_EXTENSIONS)
        if split is None:
            continue
        stem, _ = split
        label_base = _strip_suffix(stem, LABEL_SUFFIXES)
        if label_base is not None:  # X_mask, and X_bmode_mask too
            label_base = _strip_suffix(label_base, BMODE_SUFFIXES) or label_base
            groups.setdefault((p.parent, label_base), {"image": [], "label": []})["label"].append(p)
            continue
        base = _strip_suffix(stem, BMODE_SUFFIXES) or stem
        groups.setdefault((p.parent, base), {"image": [], "label": []})["image"].append(p)
    for (folder, base), g in sorted(groups.items(), key=lambda kv: (str(kv[0][0]), kv[0][1])):
        images, labels = g["image"], g["label"]
        if not images:
            raise RsvError(
                f"{labels[0]} is a label file without its B-mode file: save the B-mode as "
                f"{folder / base}{_ext_of(labels[0])} beside it ({NAMING_HELP})"
            )
        if len(images) > 1:
            raise RsvError(
                f"{images[0]} and {images[1]} both pair with the label name {base}: rename one "
                f"({NAMING_HELP})"
            )
        image = images[0]
        if not labels:
            raise RsvError(
                f"{image} has no label file beside it: save its segmentation as "
                f"{folder / base}_mask{_ext_of(image)} ({NAMING_HELP})"
            )
        if len(labels) > 1:
            raise RsvError(
                f"{image} has two label files ({labels[0].name}, {labels[1].name}): keep one"
            )
        label = labels[0]
        kinds = {_kind(image), _kind(label)}
        if len(kinds) != 1:
            raise RsvError(
                f"{image} and {label} pair by name but one is a sequence file and the other a "
                "PNG: save both in one format"
            )
        kind = kinds.pop()
        rel_stem = (folder / base).relative_to(root).as_posix()
        if kind == "png":
            pairs.append(AnnotatedPair(_png_group(rel_stem), image, label, "png"))
        else:
            rel = image.relative_to(root).as_posix()
            config = _plus_config_for(image, base)
            pairs.append(AnnotatedPair(rel, image, label, "sequence", config))
    if not pairs:
        raise RsvError(
            f"{root} holds no annotated recordings (B-mode + label sequence files or image/mask "
            f"PNG pairs): {NAMING_HELP}"
        )
    return sorted(pairs, key=lambda p: (p.recording, str(p.image)))


def _ext_of(path: Path) -> str:
    split = _split_ext(path.name, SEQUENCE_EXTENSIONS + PNG_EXTENSIONS)
    return split[1] if split else path.suffix


def _kind(path: Path) -> str:
    return "png" if _split_ext(path.name, PNG_EXTENSIONS) else "sequence"


def split_recordings(
    recordings: list[str], val_fraction: float = 0.2, val_names: list[str] | None = None
) -> tuple[list[str], list[str]]:
    """(training, held-out) recordings, split by recording (see the module docstring).

    ``val_names``: explicit held-out recordings (a recording's name, or the file name of its
    B-mode file); else ``round(val_fraction * n)`` of them, at least one when the fraction is
    positive and at most all but one. ``val_fraction`` 0: nothing held out.
    """
    units = sorted(set(recordings))
    if val_names:
        chosen = []
        for name in val_names:
            hit = [u for u in units if u == name or Path(u).name == name or u.startswith(name)]
            if not hit:
                raise RsvError(
                    f"--val-files {name}: no such recording; the recordings are {', '.join(units)}"
                )
            chosen += hit
        val = sorted(set(chosen))
        train = [u for u in units if u not in val]
        if not train:
            raise RsvError("--val-files holds out every recording: leave some to train on")
        return train, val
    if not (0.0 <= val_fraction < 1.0):
        raise RsvError(f"--val-fraction {val_fraction}: give a fraction in [0, 1)")
    if val_fraction == 0.0:
        return units, []
    if len(units) < 2:
        raise RsvError(
            f"only one recording ({units[0]}): a held-out split needs two; add recordings, "
            "or give --val-fraction 0 to validate on the training recording (not held out)"
        )
    k = min(len(units) - 1, max(1, round(val_fraction * len(units))))
    order = sorted(units, key=lambda u: hashlib.sha256(u.encode()).hexdigest())
    val = sorted(order[:k])
    return [u for u in units if u not in val], val


@dataclass
class AnnotatedRecording:
    """One recording's frames in the training geometry."""

    name: str
    images: np.ndarray  # (n, H, W) uint8 at the training frame shape
    masks: np.ndarray  # (n, H, W) uint8 0/1
    info: dict = field(default_factory=dict)  # files, frames read / used / left out, spacing


def _as_uint8(frames: np.ndarray, path: Path) -> np.ndarray:
    frames = np.asarray(frames)
    if frames.dtype == np.uint8:
        return frames
    if frames.dtype.kind in "iuf" and frames.size and np.nanmin(frames) >= 0:
        if np.nanmax(frames) <= 255:
            return np.nan_to_num(frames).astype(np.uint8)
    raise RsvError(
        f"{path}: B-mode frames of type {frames.dtype} outside 0-255; export 8-bit grey B-mode"
    )


def _read_sequence(path: Path):
    from rsv_drake.reconstruction.sequence_io import read_sequence

    try:
        return read_sequence(path)
    except RsvError as exc:
        msg = str(exc)
        raise RsvError(msg if str(path) in msg else f"{path}: {msg}") from None


def _read_png(path: Path, label: bool) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise RsvError(f"cannot read {path} as an image: re-export it as PNG")
    if img.ndim == 3:
        if label:
            img = (img[..., :3] > 0).any(axis=2).astype(np.uint8)
        else:
            img = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2GRAY)
    return img


def _to_training(
    images: np.ndarray,
    masks: np.ndarray,
    spacing: tuple[float, float],
    clip: tuple[int, int, int, int] | None,
    shape: tuple[int, int],
) -> tuple[np.ndarray, np.ndarray, dict]:
    from rsv_drake.segmentation.sweep_segmentation import plan_segmentation, training_frames

    plan = plan_segmentation(images.shape[1:], spacing, clip_rectangle=clip)
    xs = [training_frames(f, plan, shape) for f in images]
    ys = [training_frames(m, plan, shape, labels=True) for m in masks]
    if not xs:
        return np.zeros((0, *shape), np.uint8), np.zeros((0, *shape), np.uint8), plan.to_dict()
    return np.concatenate(xs), np.concatenate(ys), plan.to_dict()


def load_pair(
    pair: AnnotatedPair,
    *,
    pixel_spacing_mm: tuple[float, float] | None = None,
    frame_step: int = 1,
    shape: tuple[int, int] | None = None,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """(images, masks, info) of one pair in the training geometry; see the module docstring."""
    from rsv_drake.segmentation.inference import is_valid_frame

    shape = shape or FRAME_SHAPE
    if pair.kind == "png":
        img = _read_png(pair.image, False)
        lab = _read_png(pair.label, True)
        if img.shape != lab.shape:
            raise RsvError(
                f"{pair.image} is {img.shape[1]} x {img.shape[0]} pixels but its mask "
                f"{pair.label} is {lab.shape[1]} x {lab.shape[0]}: export both at one size"
            )
        if pixel_spacing_mm is None:
            raise RsvError(
                f"{pair.image}: a PNG carries no pixel spacing; give --pixel-spacing-mm "
                "LATERAL AXIAL (mm per pixel)"
            )
        from rsv_drake.segmentation.sweep_segmentation import sweep_pixel_spacing

        spacing, source = sweep_pixel_spacing(None, None, pixel_spacing_mm)
        ok = is_valid_frame(img)
        xs, ys, plan = _to_training(
            _as_uint8(img, pair.image)[None][:ok], (lab > 0)[None][:ok].astype(np.uint8),
            spacing, None, shape,
        )  # fmt: skip
        info = {"frames_read": 1, "frames_used": int(ok), "blank": int(not ok)}
    else:
        seq = _read_sequence(pair.image)
        lab = _read_sequence(pair.label)
        if seq.frames.ndim != 3 or lab.frames.ndim != 3:
            raise RsvError(f"{pair.image}: expected a sequence of 2D frames")
        if seq.n_frames != lab.n_frames:
            raise RsvError(
                f"{pair.image} has {seq.n_frames} frames but its labels {pair.label} have "
                f"{lab.n_frames}: export the segmentation of every frame of the sweep"
            )
        if seq.frames.shape[1:] != lab.frames.shape[1:]:
            h, w = seq.frames.shape[1:]
            lh, lw = lab.frames.shape[1:]
            raise RsvError(
                f"{pair.image} frames are {w} x {h} pixels but its labels {pair.label} are "
                f"{lw} x {lh}: export the labels on the B-mode's pixel grid"
            )
        static, clip = None, None
        if pair.config is not None:
            from rsv_drake.reconstruction.plus_config import read_plus_config

            cfg = read_plus_config(pair.config)
            static = cfg.transforms
            clip = (*cfg.settings.clip_rectangle_origin, *cfg.settings.clip_rectangle_size)
        from rsv_drake.segmentation.sweep_segmentation import sweep_pixel_spacing

        try:
            spacing, source = sweep_pixel_spacing(seq, static, pixel_spacing_mm)
        except RsvError:
            base = pair.image.name.split(".")[0]
            cfg_name = f"{_strip_suffix(base, BMODE_SUFFIXES) or base}_config.xml"
            raise RsvError(
                f"{pair.image} gives no pixel spacing (no Image-to-Probe calibration, "
                f"ElementSpacing 1 1 1): put its PLUS configuration beside it as {cfg_name} "
                "or give --pixel-spacing-mm LATERAL AXIAL"
            ) from None
        if pair.config is not None and source != "--pixel-spacing-mm":
            source = f"{source} ({pair.config.name})"
        frames = _as_uint8(seq.frames, pair.image)
        ok = np.asarray(seq.image_status, bool) & np.asarray(lab.image_status, bool)
        valid = np.array([is_valid_frame(f) for f in frames])
        use = np.flatnonzero(ok & valid)[:: max(1, int(frame_step))]
        xs, ys, plan = _to_training(
            frames[use], (np.asarray(lab.frames)[use] > 0).astype(np.uint8), spacing, clip, shape
        )
        info = {
            "frames_read": seq.n_frames,
            "frames_used": len(use),
            "invalid": int((~ok).sum()),
            "blank": int((ok & ~valid).sum()),
            "frame_step": int(frame_step),
        }
    info |= {
        "image": str(pair.image),
        "label": str(pair.label),
        "config": str(pair.config) if pair.config else None,
        "pixel_mm": [float(v) for v in spacing],
        "pixel_spacing_source": source,
        "windows_per_frame": len(plan["window_px"]),
        "lateral": plan["lateral"],
        "depth": plan["depth"],
        "training_frames": len(xs),
    }
    return xs, ys, info


def load_recordings(
    pairs: list[AnnotatedPair],
    *,
    pixel_spacing_mm: tuple[float, float] | None = None,
    frame_step: int = 1,
    shape: tuple[int, int] | None = None,
    progress: bool = True,
) -> list[AnnotatedRecording]:
    """Every pair loaded and grouped by recording, in order (``progress``: a line per recording
    on stderr)."""
    if frame_step < 1:
        raise RsvError(f"--frame-step {frame_step}: give a positive step")
    by_rec: dict[str, list] = {}
    for pair in pairs:
        xs, ys, info = load_pair(
            pair, pixel_spacing_mm=pixel_spacing_mm, frame_step=frame_step, shape=shape
        )
        by_rec.setdefault(pair.recording, []).append((xs, ys, info))
    out = []
    for name, parts in by_rec.items():
        images = np.concatenate([p[0] for p in parts])
        masks = np.concatenate([p[1] for p in parts])
        infos = [p[2] for p in parts]
        info = infos[0] if len(infos) == 1 else {"files": infos}
        info = info | {"training_frames": len(images)}
        out.append(AnnotatedRecording(name, images, masks, info))
        if progress:
            with_thyroid = int(np.count_nonzero(masks.reshape(len(masks), -1).any(axis=1)))
            print(
                f"annotated: {name}: {len(images)} training frames ({with_thyroid} with thyroid)",
                file=sys.stderr,
            )
    return out


class _FramePool:
    """Frames held in memory (``images``, ``masks``): ``pool(rng, n)`` draws ``n`` of them at
    random (without replacement when ``n`` is at most the number of frames)."""

    images: np.ndarray
    masks: np.ndarray

    def __len__(self) -> int:
        return len(self.images)

    def __call__(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        idx = rng.choice(len(self), size=n, replace=n > len(self))
        return self.images[idx], self.masks[idx]


class AnnotatedFrameSource(_FramePool):
    """FrameSource over recordings: ``source(rng, n)`` draws ``n`` frames at random (without
    replacement when ``n`` is at most the number of frames)."""

    def __init__(self, recordings: list[AnnotatedRecording]):
        if not recordings:
            raise RsvError("no recordings to draw frames from")
        self.recordings = list(recordings)
        self.images = np.concatenate([r.images for r in recordings])
        self.masks = np.concatenate([r.masks for r in recordings])
        if len(self.images) == 0:
            names = ", ".join(r.name for r in recordings)
            raise RsvError(f"the recordings {names} hold no usable frames (all INVALID or blank)")


class CachedFrames(_FramePool):
    """``n`` frames drawn once from a (slow) source, then drawn from like a recording."""

    def __init__(self, source, n: int, rng: np.random.Generator):
        self.images, self.masks = source(rng, int(n))


class MixedFrameSource:
    """FrameSource drawing each frame from ``other`` with probability ``fraction`` and from
    ``primary`` otherwise (e.g. annotated recordings mixed with the synthesized frames the
    shipped weights learned from, so fine-tuning keeps what they could do)."""

    def __init__(self, primary, other, fraction: float):
        if not (0.0 < fraction < 1.0):
            raise RsvError(f"--mix-synthetic {fraction}: give a fraction between 0 and 1")
        self.primary, self.other, self.fraction = primary, other, float(fraction)

    def __call__(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        k = int(rng.binomial(n, self.fraction))
        parts = [src(rng, m) for src, m in ((self.primary, n - k), (self.other, k)) if m > 0]
        images = np.concatenate([p[0] for p in parts])
        masks = np.concatenate([(p[1] > 0).astype(np.uint8) for p in parts])
        if images.shape[1:] != masks.shape[1:]:
            raise RsvError(f"mixed frame sources disagree in frame shape: {images.shape}")
        return images, masks
