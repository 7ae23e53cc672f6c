"""VGG16 (Simonyan & Zisserman, configuration D) in plain torch, as the SP-LSTM paper uses it:
13 conv 3x3 (same padding) + ReLU, 5 max-pools, fc6 and fc7 with ReLU; the classifier (fc8 and
softmax) is removed, so the output is the 4096 fc7 feature. Trained from scratch."""

from __future__ import annotations

import torch
from torch import nn

from eventpose.models.registry import register_model
from eventpose.models.splstm import PoseRegressor, SpatialLSTMHead

#: configuration D: output channels of each 3x3 conv, "M" a 2x2 / 2 max-pool
VGG16_LAYERS = (64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512, "M")


def pooled_size(size: tuple[int, int], num_pools: int) -> tuple[int, int]:
    """(H, W) after ``num_pools`` 2x2 / 2 max-pools (floor)."""
    h, w = size
    for _ in range(num_pools):
        h, w = h // 2, w // 2
    return h, w


class VGG16Backbone(nn.Module):
    """``(B, in_channels, H, W)`` -> ``(B, 4096)`` fc7 feature (after ReLU).

    fc6 reads the flattened last pool, ``512 * (H // 32) * (W // 32)`` values: 25088 at 224 x 224.
    """

    def __init__(self, in_channels: int, input_size: tuple[int, int], fc_dim: int) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        channels = in_channels
        for spec in VGG16_LAYERS:
            if spec == "M":
                layers.append(nn.MaxPool2d(2, 2))
            else:
                layers += [nn.Conv2d(channels, spec, 3, padding=1), nn.ReLU(inplace=True)]
                channels = spec
        self.features = nn.Sequential(*layers)
        h, w = pooled_size(input_size, VGG16_LAYERS.count("M"))
        if h < 1 or w < 1:
            raise ValueError(f"input_size {tuple(input_size)} is too small for VGG16 (needs >= 32 x 32)")
        self.fc6 = nn.Linear(channels * h * w, fc_dim)
        self.fc7 = nn.Linear(fc_dim, fc_dim)
        self.relu = nn.ReLU(inplace=True)
        self.feature_dim = fc_dim
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu")  # fan_in: keeps the forward scale
                nn.init.zeros_(m.bias)
            elif isinstance(m, nn.Linear):
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` (B, C, H, W) -> (B, 4096)."""
        x = torch.flatten(self.features(x), 1)
        return self.relu(self.fc7(self.relu(self.fc6(x))))


@register_model("splstm-vgg16")
def splstm_vgg16(
    in_channels: int = 1,
    input_size: tuple[int, int] = (224, 224),
    feature_dim: int = 4096,
    num_rows: int = 64,
    hidden_size: int = 256,
    num_layers: int = 2,
    fc_dim: int = 512,
    dropout: float = 0.5,
) -> nn.Module:
    """The paper's SP-LSTM: VGG16 fc7 (4096) -> dropout 0.5 -> 64 x 64 -> 2 x LSTM 256 -> FC 512 -> FC 7.

    ``(B, in_channels, 224, 224)`` -> ``(B, 7)``; about 135 M parameters. ``feature_dim`` is the
    width of fc6 and fc7 (4096 in the paper), read as ``num_rows`` rows of ``feature_dim // num_rows``.
    """
    backbone = VGG16Backbone(in_channels, input_size, feature_dim)
    head = SpatialLSTMHead(backbone.feature_dim, num_rows, hidden_size, num_layers, fc_dim, dropout)
    return PoseRegressor(backbone, head, input_size)
