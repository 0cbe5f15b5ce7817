"""QuickNAT (Guha Roy, Conjeti, Navab, Wachinger 2019) in torch, as published.

The network is a U-shaped fully convolutional encoder-decoder made of *dense blocks*:

    dense block(x) = conv1x1(BN-PReLU(cat[x, y1, y2]))
        y1 = conv_kxk(BN-PReLU(x)),  y2 = conv_kxk(BN-PReLU(cat[x, y1]))

Four encoder blocks (dense block, then 2x2 max pooling that keeps its indices), a dense bottleneck,
four decoder blocks (max unpooling with the matching encoder's indices, concatenation with that
encoder's dense-block output, dense block) and a 1x1 classifier. The paper uses ``filters=64`` and
``kernel=5``; both are configurable (width-reduced variants keep the topology).

Input height and width must be divisible by 2**depth (16 for the published four levels); callers
such as :class:`rsv_drake.segmentation.inference.ThyroidSegmenter` resize frames to the deployed
network size first. The output is raw class scores (logits), shape (N, num_classes, H, W).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


def _check_positive_int(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"QuickNAT: {name} must be a positive integer, got {value!r}")
    return value


class DenseBlock(nn.Module):
    """QuickNAT dense block: two BN-PReLU-conv(kxk) with dense concatenations, then BN-PReLU-1x1."""

    def __init__(self, in_channels: int, filters: int, kernel: int, drop_rate: float = 0.0):
        super().__init__()
        pad = kernel // 2
        self.bn1 = nn.BatchNorm2d(in_channels)
        self.act1 = nn.PReLU()
        self.conv1 = nn.Conv2d(in_channels, filters, kernel, padding=pad)
        self.bn2 = nn.BatchNorm2d(in_channels + filters)
        self.act2 = nn.PReLU()
        self.conv2 = nn.Conv2d(in_channels + filters, filters, kernel, padding=pad)
        self.bn3 = nn.BatchNorm2d(in_channels + 2 * filters)
        self.act3 = nn.PReLU()
        self.conv3 = nn.Conv2d(in_channels + 2 * filters, filters, 1)
        self.drop = nn.Dropout2d(drop_rate) if drop_rate > 0 else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y1 = self.conv1(self.act1(self.bn1(x)))
        c1 = torch.cat([x, y1], dim=1)
        y2 = self.conv2(self.act2(self.bn2(c1)))
        c2 = torch.cat([x, y1, y2], dim=1)
        return self.drop(self.conv3(self.act3(self.bn3(c2))))


class QuickNAT(nn.Module):
    """QuickNAT segmentation network.

    Args:
        in_channels: image channels (1 for B-mode).
        num_classes: output classes (2: background, thyroid).
        filters: channels produced by every convolution (published: 64).
        kernel: odd spatial kernel size of the dense convolutions (published: 5).
        depth: number of encoder / decoder levels (published: 4).
        drop_rate: channel dropout after every dense block during training (0 disables it).

    Raises:
        ValueError: for non-positive sizes, an even kernel, or a drop rate outside [0, 1).
    """

    def __init__(
        self,
        in_channels: int = 1,
        num_classes: int = 2,
        filters: int = 64,
        kernel: int = 5,
        depth: int = 4,
        drop_rate: float = 0.0,
    ):
        super().__init__()
        _check_positive_int("in_channels", in_channels)
        _check_positive_int("num_classes", num_classes)
        _check_positive_int("filters", filters)
        _check_positive_int("kernel", kernel)
        _check_positive_int("depth", depth)
        if kernel % 2 == 0:
            raise ValueError(f"QuickNAT: kernel must be odd to keep the image size, got {kernel}")
        if num_classes < 2:
            raise ValueError(f"QuickNAT: num_classes must be at least 2, got {num_classes}")
        if not 0.0 <= float(drop_rate) < 1.0:
            raise ValueError(f"QuickNAT: drop_rate must lie in [0, 1), got {drop_rate!r}")
        self.in_channels = in_channels
        self.num_classes = num_classes
        self.filters = filters
        self.kernel = kernel
        self.depth = depth
        self.drop_rate = float(drop_rate)

        self.encoders = nn.ModuleList(
            DenseBlock(in_channels if i == 0 else filters, filters, kernel, drop_rate)
            for i in range(depth)
        )
        self.bottleneck = DenseBlock(filters, filters, kernel, drop_rate)
        self.decoders = nn.ModuleList(
            DenseBlock(2 * filters, filters, kernel, drop_rate) for _ in range(depth)
        )
        self.classifier = nn.Conv2d(filters, num_classes, 1)

    @property
    def size_multiple(self) -> int:
        """Input height and width must be multiples of this (2**depth)."""
        return 1 << self.depth

    def hyper_parameters(self) -> dict[str, int | float]:
        """Constructor arguments, stored with the weights so a file rebuilds its own network."""
        return {
            "in_channels": self.in_channels,
            "num_classes": self.num_classes,
            "filters": self.filters,
            "kernel": self.kernel,
            "depth": self.depth,
            "drop_rate": self.drop_rate,
        }

    def _check_input(self, x: torch.Tensor) -> None:
        if x.dim() != 4 or x.shape[1] != self.in_channels:
            raise ValueError(
                f"QuickNAT: expected input (N, {self.in_channels}, H, W), got {x.shape}"
            )
        m = self.size_multiple
        if x.shape[2] % m != 0 or x.shape[3] % m != 0:
            raise ValueError(
                f"QuickNAT: input height and width must be multiples of {m}, got "
                f"{x.shape[2:]}; resize the image to the network size first"
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not torch.jit.is_tracing():  # shape checks would freeze into a traced/ONNX graph
            self._check_input(x)
        skips: list[torch.Tensor] = []
        indices: list[torch.Tensor] = []
        for encoder in self.encoders:
            x = encoder(x)
            skips.append(x)
            x, idx = F.max_pool2d(x, 2, 2, return_indices=True)
            indices.append(idx)
        x = self.bottleneck(x)
        for i, decoder in enumerate(self.decoders):
            level = self.depth - 1 - i
            skip = skips[level]
            # Inputs are multiples of 2**depth, so unpooling doubles the size exactly.
            x = F.max_unpool2d(x, indices[level], 2, 2)
            x = decoder(torch.cat([x, skip], dim=1))
        return self.classifier(x)
