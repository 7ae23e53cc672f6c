"""PoseNet (Kendall, Grimes & Cipolla 2015) and Bayesian PoseNet (Kendall & Cipolla 2016) on a
GoogLeNet / Inception v1 backbone (Szegedy et al. 2015, Table 1) in plain torch.

Backbone, at 224 x 224: conv 7x7/2 64 -> max-pool 3x3/2 -> LRN -> conv 1x1 64 -> conv 3x3 192 ->
LRN -> max-pool 3x3/2 -> inception 3a, 3b -> max-pool -> 4a, 4b, 4c, 4d, 4e -> max-pool -> 5a, 5b
-> global average pool (1024). Max-pools round up (Caffe's ceil mode), so the maps are 112, 56,
28, 14, 7. The 5x5 branch is a real 5x5 conv, as in the paper. LRN (size 5, alpha 1e-4, beta
0.75, as in the original Caffe model) can be switched off with ``lrn=False``.

PoseNet's regressor replaces the classifiers: FC 2048 + ReLU -> dropout 0.5 -> FC 3 (position)
and FC 4 (quaternion), concatenated to (B, 7). With ``aux_heads=True`` the two auxiliary
regressors of PoseNet (after 4a and 4d: avg-pool 5x5/3 -> conv 1x1 128 -> FC 1024 + ReLU ->
dropout 0.7 -> FC 3 and FC 4) are built too, and **in training mode only** ``forward`` returns
the tuple ``(main, aux1, aux2)``, each (B, 7); in ``eval()`` it always returns ``main`` alone.
:mod:`eventpose.training.losses` accepts both (aux weight 0.3 each, as in PoseNet).

PoseNet was fine-tuned from ImageNet/Places weights; eventpose has no pretrained weights to load,
so these models train from scratch: Kaiming (fan-in) init for convs, which keeps the activations
at unit scale through the nine blocks (fan-out lets them grow ~30x), Xavier for FC layers.
"""

from __future__ import annotations

import math
from collections import OrderedDict

import torch
from torch import nn

from eventpose.models.mc_dropout import MCDropout
from eventpose.models.registry import register_model, register_variant

#: Szegedy et al. 2015, Table 1: in, #1x1, #3x3 reduce, #3x3, #5x5 reduce, #5x5, pool proj
INCEPTION_V1 = OrderedDict(
    [
        ("3a", (192, 64, 96, 128, 16, 32, 32)),
        ("3b", (256, 128, 128, 192, 32, 96, 64)),
        ("4a", (480, 192, 96, 208, 16, 48, 64)),
        ("4b", (512, 160, 112, 224, 24, 64, 64)),
        ("4c", (512, 128, 128, 256, 24, 64, 64)),
        ("4d", (512, 112, 144, 288, 32, 64, 64)),
        ("4e", (528, 256, 160, 320, 32, 128, 128)),
        ("5a", (832, 256, 160, 320, 32, 128, 128)),
        ("5b", (832, 384, 192, 384, 48, 128, 128)),
    ]
)
#: a 3x3/2 max-pool follows these inception blocks
POOL_AFTER = ("3b", "4e")
#: the auxiliary regressors read these blocks' outputs
AUX_AFTER = ("4a", "4d")
#: Bayesian PoseNet: dropout after the 5th and 9th inception layers (and before the regressors)
BAYESIAN_DROPOUT_AFTER = ("4c", "5b")


def _conv_relu(cin: int, cout: int, kernel: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, kernel, stride, padding=kernel // 2), nn.ReLU(inplace=True))


def _max_pool() -> nn.MaxPool2d:
    return nn.MaxPool2d(3, 2, ceil_mode=True)


class Inception(nn.Module):
    """Inception v1 block: (B, cin, H, W) -> (B, n1 + n3 + n5 + npool, H, W)."""

    def __init__(self, cin: int, n1: int, n3r: int, n3: int, n5r: int, n5: int, npool: int) -> None:
        super().__init__()
        self.branch1 = _conv_relu(cin, n1, 1)
        self.branch3 = nn.Sequential(_conv_relu(cin, n3r, 1), _conv_relu(n3r, n3, 3))
        self.branch5 = nn.Sequential(_conv_relu(cin, n5r, 1), _conv_relu(n5r, n5, 5))
        self.branch_pool = nn.Sequential(nn.MaxPool2d(3, 1, padding=1), _conv_relu(cin, npool, 1))
        self.out_channels = n1 + n3 + n5 + npool

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat([self.branch1(x), self.branch3(x), self.branch5(x), self.branch_pool(x)], 1)


class PoseRegression(nn.Module):
    """(B, F) -> [FC hidden + ReLU -> dropout -> FC 3 | FC 4] -> (B, 7)."""

    def __init__(self, feature_dim: int, hidden: int, dropout: nn.Module) -> None:
        super().__init__()
        self.fc = nn.Sequential(nn.Linear(feature_dim, hidden), nn.ReLU(inplace=True))
        self.dropout = dropout
        self.position = nn.Linear(hidden, 3)
        self.quaternion = nn.Linear(hidden, 4)

    def forward(self, feature: torch.Tensor) -> torch.Tensor:
        h = self.dropout(self.fc(feature))
        return torch.cat([self.position(h), self.quaternion(h)], 1)


class AuxHead(nn.Module):
    """PoseNet's auxiliary regressor: (B, C, 14, 14) -> avg-pool 5x5/3 -> conv 1x1 128 ->
    FC 1024 -> dropout 0.7 -> (B, 7)."""

    def __init__(self, cin: int, spatial: int) -> None:
        super().__init__()
        pooled = (spatial - 5) // 3 + 1
        if pooled < 1:
            raise ValueError(f"auxiliary head needs a >= 5 x 5 map, got {spatial} x {spatial}")
        self.pool = nn.AvgPool2d(5, 3)
        self.conv = _conv_relu(cin, 128, 1)
        self.regression = PoseRegression(128 * pooled * pooled, 1024, nn.Dropout(0.7))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.regression(torch.flatten(self.conv(self.pool(x)), 1))


def _pooled(size: int) -> int:
    return math.ceil((size - 3) / 2) + 1


class PoseNet(nn.Module):
    """GoogLeNet + PoseNet regressor: ``(B, in_channels, 224, 224)`` -> ``(B, 7)``.

    ``(main, aux1, aux2)``, each (B, 7), in training when ``aux_heads``; see the module docstring.
    ``mc_dropout_after`` names inception blocks followed by :class:`MCDropout` (``p`` =
    ``dropout``); when it is non-empty (Bayesian PoseNet) the regressor's dropout is an
    MCDropout too, and :func:`eventpose.models.predict_mc` samples all of them.
    """

    def __init__(self, in_channels: int, input_size: tuple[int, int], fc_dim: int, dropout: float, aux_heads: bool,
                 lrn: bool, mc_dropout_after: tuple[str, ...]) -> None:
        super().__init__()
        unknown = set(mc_dropout_after) - set(INCEPTION_V1)
        if unknown:
            raise ValueError(f"no inception block {sorted(unknown)}; blocks: {list(INCEPTION_V1)}")
        self.input_size = tuple(input_size)
        self.aux_heads = aux_heads

        def norm() -> nn.Module:
            return nn.LocalResponseNorm(5, alpha=1e-4, beta=0.75, k=1.0) if lrn else nn.Identity()

        stages: OrderedDict[str, nn.Module] = OrderedDict()
        stages["stem"] = nn.Sequential(
            _conv_relu(in_channels, 64, 7, 2), _max_pool(), norm(),
            _conv_relu(64, 64, 1), _conv_relu(64, 192, 3), norm(), _max_pool(),
        )
        for name, spec in INCEPTION_V1.items():
            stages[f"inception{name}"] = Inception(*spec)
            if name in mc_dropout_after:
                stages[f"dropout{name}"] = MCDropout(dropout)
            if name in POOL_AFTER:
                stages[f"pool{name}"] = _max_pool()
        self.stages = nn.ModuleDict(stages)
        self.pool = nn.AdaptiveAvgPool2d(1)
        head_dropout = MCDropout(dropout) if mc_dropout_after else nn.Dropout(dropout)
        num_features = sum(INCEPTION_V1["5b"][i] for i in (1, 3, 5, 6))
        self.regression = PoseRegression(num_features, fc_dim, head_dropout)
        self._first_mc = next((i for i, m in enumerate(self.stages.values()) if isinstance(m, MCDropout)), None)
        if aux_heads:
            h = (min(input_size) + 1) // 2  # conv1 7x7/2
            for _ in range(3):  # pool1, pool2, pool3: the map size at 4a and 4d (14 at 224)
                h = _pooled(h)
            self.aux1 = AuxHead(512, h)
            self.aux2 = AuxHead(528, h)
        self._init_weights()

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu")  # fan_in: keeps the forward scale
                nn.init.zeros_(m.bias)
            elif isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)

    def _run(self, h: torch.Tensor, start: int = 0) -> tuple[torch.Tensor, list[torch.Tensor]]:
        taps = []
        for i, (name, stage) in enumerate(self.stages.items()):
            if i < start:
                continue
            h = stage(h)
            if self.aux_heads and self.training and name in ("inception4a", "inception4d"):
                taps.append(h)
        return self.regression(torch.flatten(self.pool(h), 1)), taps

    def forward(self, x: torch.Tensor) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``x`` (B, C, H, W) -> (B, 7); ``(main, aux1, aux2)`` in training with ``aux_heads``."""
        main, taps = self._run(x)
        if taps:
            return main, self.aux1(taps[0]), self.aux2(taps[1])
        return main

    def mc_prefix(self, x: torch.Tensor) -> torch.Tensor:
        """The deterministic stages before the first MCDropout (the whole model if none)."""
        stop = len(self.stages) if self._first_mc is None else self._first_mc
        for stage in list(self.stages.values())[:stop]:
            x = stage(x)
        return x

    def mc_suffix(self, h: torch.Tensor) -> torch.Tensor:
        """The rest of the eval-mode forward after :meth:`mc_prefix`: -> (B, 7)."""
        start = len(self.stages) if self._first_mc is None else self._first_mc
        return self._run(h, start)[0]


@register_model("posenet")
def posenet(
    in_channels: int = 1,
    input_size: tuple[int, int] = (224, 224),
    fc_dim: int = 2048,
    dropout: float = 0.5,
    aux_heads: bool = False,
    lrn: bool = True,
    mc_dropout_after: tuple[str, ...] = (),
) -> nn.Module:
    """PoseNet (Kendall 2015): GoogLeNet -> FC 2048 -> dropout -> FC 3 | FC 4; aux heads optional.

    ``(B, in_channels, 224, 224)`` -> ``(B, 7)``; in training with ``aux_heads`` a tuple of three.
    ``mc_dropout_after``: inception blocks followed by MC dropout (Bayesian PoseNet's).
    """
    return PoseNet(in_channels, input_size, fc_dim, dropout, aux_heads, lrn, tuple(mc_dropout_after))


bayesian_posenet = register_variant(
    "bayesian-posenet", posenet,
    """Bayesian PoseNet (Kendall 2016): PoseNet + MC dropout after inception 4c, 5b and the FC; use predict_mc.

    ``(B, in_channels, 224, 224)`` -> ``(B, 7)``; deterministic (dropout off) in ``eval()``.
    """,
    mc_dropout_after=BAYESIAN_DROPOUT_AFTER)
