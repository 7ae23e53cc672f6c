"""Compact real-time models at the sensor's native 180 x 240 (the paper's future work: real time
on a CPU): a small strided CNN with BatchNorm, then either the SP-LSTM head (``splstm-compact``)
or the plain FC head (``posenet-compact``) on the same feature, so the LSTM's contribution is
measured on equal footing.

Backbone: ``len(channels)`` blocks of conv 3x3 stride 2 + BatchNorm (or GroupNorm: ``norm``) + ReLU
(channels scaled by ``width``), each but the first followed by a conv 3x3 stride 1 block when ``depth`` is 2; the last
map (``ceil(H / 2^n)`` x ``ceil(W / 2^n)``, 6 x 8 at 180 x 240 with 5 blocks) is flattened, so the
feature keeps where things are in the image, and an FC + ReLU maps it to ``feature_dim``.

``branches=2`` builds two such networks, one for the position and one for the orientation
(:class:`~eventpose.models.splstm.TwoBranchRegressor`): twice the cost, and the two targets no
longer compete for one backbone's features.
"""

from __future__ import annotations

import math
from typing import Callable

import torch
from torch import nn

from eventpose.models.registry import register_model
from eventpose.models.splstm import (
    FCPoseHead,
    PoseRegressor,
    SpatialLSTMHead,
    build_branches,
)

DEFAULT_CHANNELS = (16, 32, 64, 64, 128)


#: the normalisation after each conv: BatchNorm (statistics of the batch, per process under
#: torchrun unless sync_batchnorm) or GroupNorm (of each image alone, in groups of channels:
#: the same whatever the batch and the number of processes)
NORMS = ("batch", "group")


def _conv_bn_relu(cin: int, cout: int, stride: int, norm: str = "batch") -> nn.Sequential:
    layer = nn.BatchNorm2d(cout) if norm == "batch" else nn.GroupNorm(math.gcd(cout, 8), cout)
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, padding=1, bias=False), layer, nn.ReLU(inplace=True))


class CompactBackbone(nn.Module):
    """``(B, in_channels, H, W)`` -> ``(B, feature_dim)``; see the module docstring."""

    def __init__(self, in_channels: int, input_size: tuple[int, int], channels: tuple[int, ...], width: float,
                 depth: int, feature_dim: int, norm: str) -> None:
        super().__init__()
        if depth not in (1, 2):
            raise ValueError(f"depth must be 1 or 2, got {depth}")
        if norm not in NORMS:
            raise ValueError(f"norm must be one of {', '.join(NORMS)}, got {norm!r}")
        widths = [max(4, int(round(c * width))) for c in channels]
        layers: list[nn.Module] = []
        cin = in_channels
        h, w = input_size
        for i, cout in enumerate(widths):
            layers.append(_conv_bn_relu(cin, cout, 2, norm))
            if depth == 2 and i > 0:
                layers.append(_conv_bn_relu(cout, cout, 1, norm))
            cin = cout
            h, w = math.ceil(h / 2), math.ceil(w / 2)
        self.features = nn.Sequential(*layers)
        self.feature_map_size = (h, w)
        self.fc = nn.Sequential(nn.Linear(cin * h * w, feature_dim), nn.ReLU(inplace=True))
        self.feature_dim = feature_dim
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.Linear):
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` (B, C, H, W) -> (B, feature_dim)."""
        return self.fc(torch.flatten(self.features(x), 1))


def _compact_model(make_head: Callable[[], nn.Module], in_channels, input_size, channels, width, depth, feature_dim,
                   norm, branches) -> nn.Module:
    """The compact backbone under the head ``make_head`` builds: the one network both compact
    models are, so they differ in the head alone (``branches`` 2: two of them)."""
    def build() -> PoseRegressor:
        backbone = CompactBackbone(in_channels, input_size, tuple(channels), width, depth, feature_dim, norm)
        return PoseRegressor(backbone, make_head(), input_size)
    return build_branches(build, branches)


@register_model("splstm-compact")
def splstm_compact(
    in_channels: int = 1,
    input_size: tuple[int, int] = (180, 240),
    channels: tuple[int, ...] = DEFAULT_CHANNELS,
    width: float = 1.0,
    depth: int = 1,
    feature_dim: int = 512,
    num_rows: int = 16,
    hidden_size: int = 128,
    num_layers: int = 2,
    fc_dim: int = 256,
    dropout: float = 0.2,
    branches: int = 1,
    norm: str = "batch",
) -> nn.Module:
    """SP-LSTM head on a small strided CNN at native 180 x 240: real time on a CPU.

    ``(B, in_channels, 180, 240)`` -> ``(B, 7)``; the feature (``feature_dim``) is read as
    ``num_rows`` sentences of ``feature_dim // num_rows`` words; ``branches`` 2: one network for
    the position, one for the orientation. ``norm``: "batch" or "group" (:data:`NORMS`).
    """
    return _compact_model(lambda: SpatialLSTMHead(feature_dim, num_rows, hidden_size, num_layers, fc_dim, dropout),
                          in_channels, input_size, channels, width, depth, feature_dim, norm, branches)


@register_model("posenet-compact")
def posenet_compact(
    in_channels: int = 1,
    input_size: tuple[int, int] = (180, 240),
    channels: tuple[int, ...] = DEFAULT_CHANNELS,
    width: float = 1.0,
    depth: int = 1,
    feature_dim: int = 512,
    fc_dim: int = 256,
    dropout: float = 0.2,
    branches: int = 1,
    norm: str = "batch",
) -> nn.Module:
    """The splstm-compact backbone with a plain FC head (no LSTM): the LSTM's ablation.

    ``(B, in_channels, 180, 240)`` -> ``(B, 7)``; ``branches`` and ``norm`` as for splstm-compact.
    """
    return _compact_model(lambda: FCPoseHead(feature_dim, fc_dim, dropout),
                          in_channels, input_size, channels, width, depth, feature_dim, norm, branches)
