"""Segmenter weight files: save with a SHA-256 checksum, load safely, fail with the fix.

A weights file is ``torch.save`` of a plain dict (no pickled classes)::

    {"format": "rsv_quicknat", "version": 1,
     "hyper_parameters": QuickNAT constructor arguments,
     "input_size": [H, W]  (the network input the weights were trained at),
     "state_dict": {name: tensor}, "meta": {free-form str/int/float/list/dict}}

read back with ``torch.load(..., weights_only=True)`` (which refuses arbitrary code). Beside it a
``<file>.sha256`` holds ``<hex digest>  <file name>`` (the ``sha256sum`` format); a file whose
digest does not match is refused before it is unpickled. The shipped weights live at
:data:`DEFAULT_WEIGHTS` inside the package.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rsv_drake.errors import FileFormatError, RsvError

DEFAULT_WEIGHTS = Path(__file__).resolve().parent / "weights" / "quicknat_thyroid.pt"
FORMAT = "rsv_quicknat"
VERSION = 1


def regenerate_command(path: Path | str = DEFAULT_WEIGHTS) -> str:
    """The command that trains and writes a weights file at ``path``."""
    path = Path(path)
    if path.resolve() == DEFAULT_WEIGHTS:
        return "rsv train-segmenter --install"
    return f"rsv train-segmenter --export {path}"


def sha256_of(path: Path | str) -> str:
    """Hex SHA-256 digest of a file."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def checksum_path(path: Path | str) -> Path:
    path = Path(path)
    return path.with_name(path.name + ".sha256")


@dataclass
class WeightsFile:
    """Contents of a weights file."""

    hyper_parameters: dict[str, Any]  # QuickNAT constructor arguments
    input_size: tuple[int, int]  # network input (H, W) in pixels
    state_dict: dict[str, Any]  # parameter and buffer tensors
    meta: dict[str, Any] = field(default_factory=dict)  # training provenance


def save_weights(
    path: Path | str,
    model,
    input_size: tuple[int, int],
    meta: dict[str, Any] | None = None,
) -> Path:
    """Write ``model``'s weights and the ``.sha256`` file beside them; return the path.

    The file is written to a temporary name first and renamed, so an interrupted save never leaves
    a half-written file under the final name.
    """
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "hyper_parameters": dict(model.hyper_parameters()),
        "input_size": [int(input_size[0]), int(input_size[1])],
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        "meta": dict(meta or {}),
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    digest = sha256_of(tmp)
    tmp.replace(path)
    checksum_path(path).write_text(f"{digest}  {path.name}\n")
    return path


def read_weights(path: Path | str = DEFAULT_WEIGHTS, verify_checksum: bool = True) -> WeightsFile:
    """Read and check a weights file.

    Raises:
        RsvError: missing file or checksum file; FileFormatError: checksum mismatch, unreadable
        or foreign content. Every message names the command that regenerates the file.
    """
    import torch

    path = Path(path)
    fix = f"regenerate it with `{regenerate_command(path)}`"
    if not path.is_file():
        raise RsvError(f"segmenter weights not found at {path}: {fix}")
    if verify_checksum:
        sums = checksum_path(path)
        if not sums.is_file():
            raise RsvError(f"segmenter weights checksum {sums} is missing: {fix}")
        expected = sums.read_text().split()[0] if sums.read_text().split() else ""
        actual = sha256_of(path)
        if expected.lower() != actual:
            raise FileFormatError(
                f"segmenter weights {path} are corrupt (SHA-256 {actual[:12]}... does not match "
                f"{sums.name}): {fix}"
            )
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure means a bad file
        lines = [ln for ln in str(exc).splitlines() if ln.strip()] or [type(exc).__name__]
        # The safe unpickler's useful line names the refused global; else take the first line.
        msg = next((ln for ln in lines if "Unsupported global" in ln), lines[0]).strip()[:160]
        raise FileFormatError(f"segmenter weights {path} cannot be read ({msg}): {fix}") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise FileFormatError(f"{path} is not an rsv_drake QuickNAT weights file: {fix}")
    if payload.get("version") != VERSION:
        raise FileFormatError(
            f"{path} has weights format version {payload.get('version')}, this code reads "
            f"version {VERSION}: {fix}"
        )
    try:
        hp = dict(payload["hyper_parameters"])
        h, w = (int(v) for v in payload["input_size"])
        state = dict(payload["state_dict"])
    except (KeyError, TypeError, ValueError):
        raise FileFormatError(
            f"{path} lacks hyper_parameters/input_size/state_dict: {fix}"
        ) from None
    return WeightsFile(hp, (h, w), state, dict(payload.get("meta", {})))


def load_model(path: Path | str = DEFAULT_WEIGHTS, verify_checksum: bool = True):
    """Build the QuickNAT a weights file describes, load its weights, return (model, file).

    The model is returned in eval mode on the CPU.
    """
    from rsv_drake.segmentation.quicknat import QuickNAT

    wf = read_weights(path, verify_checksum=verify_checksum)
    fix = f"regenerate it with `{regenerate_command(path)}`"
    try:
        model = QuickNAT(**wf.hyper_parameters)
    except (TypeError, ValueError) as exc:
        raise FileFormatError(f"{path} holds invalid network settings ({exc}): {fix}") from None
    try:
        model.load_state_dict(wf.state_dict, strict=True)
    except RuntimeError as exc:
        first = str(exc).splitlines()[0][:160]
        raise FileFormatError(
            f"{path} does not match the QuickNAT it describes ({first}): {fix}"
        ) from None
    return model.eval(), wf
