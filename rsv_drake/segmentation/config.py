"""Training settings of the thyroid QuickNAT (no torch import: the CLI reads the defaults)."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from rsv_drake.errors import RsvError


@dataclass
class TrainConfig:
    """Training settings; everything that changes the result is here."""

    seed: int = 0  # the one seed all randomness flows from
    steps: int = 6000  # optimizer steps (upper bound when early stopping)
    batch_size: int = 8  # frames per step
    filters: int = 16  # QuickNAT width (published: 64)
    kernel: int = 5  # QuickNAT dense-conv kernel (published: 5)
    drop_rate: float = 0.1  # channel dropout after each dense block
    input_size: tuple[int, int] = (160, 96)  # network input (H, W), depth x lateral pixels
    lr: float = 2e-3  # Adam learning rate at the start
    lr_final_fraction: float = 0.05  # cosine decay to this fraction of lr at the last step
    weight_decay: float = 1e-5  # Adam L2 penalty
    flip: bool = True  # mirror frames left-right at random (left and right lobes mirror)
    gain_jitter: float = 0.1  # multiply each training frame by U(1 - j, 1 + j) (0: off)
    pool_size: int = 6000  # frames synthesized once and reused (0: fresh frames every step)
    pool_chunk: int = 64  # frames per cached pool chunk (resumable pool synthesis)
    class_weight_frames: int = 64  # frames drawn to estimate median-frequency class weights
    val_every: int = 250  # steps between validations (0: validate only at the end)
    val_frames: int = 96  # validation frames drawn once from the validation source
    patience: int = 8  # validations without Dice improvement before stopping (0: never stop)
    checkpoint_every: int = 50  # steps between checkpoints
    log_every: int = 10  # steps between progress lines
    min_area_px: int = 200  # presence rule used in validation (pixels at frame resolution)
    threads: int | None = 2  # torch intra-op threads (None: leave torch's setting)
    init_weights_sha256: str | None = None  # fine-tuned from these weights (None: from scratch)
    data_sha256: str | None = None  # the annotated recordings and their split (None: synthetic)

    def __post_init__(self) -> None:
        self.input_size = (int(self.input_size[0]), int(self.input_size[1]))
        for name in ("steps", "batch_size", "val_frames", "checkpoint_every", "log_every"):
            if int(getattr(self, name)) < 1:
                raise RsvError(f"train config {name} must be at least 1, got {getattr(self, name)}")
        if self.lr <= 0:
            raise RsvError(f"train config lr must be positive, got {self.lr}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["input_size"] = list(self.input_size)
        return d
