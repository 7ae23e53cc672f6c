"""Point-based models on raw events: a window's events as a point cloud (x, y, t[, p]), not an image.

The design follows PEPNet (Ren, Xu, Zhang and Chen, "A Simple and Effective Point-based Network
for Event Camera 6-DOFs Pose Relocalization", CVPR 2024): hierarchical point features, then an
attentive bidirectional LSTM over the window's sub-windows in time. The code is our own, plain
torch with no custom kernels, so it trains on a CPU and exports to ONNX.

Input ``(B, C, N)`` float32 from the ``"points"`` representation
(:func:`~eventpose.data.representations.event_points`): N points of one window in time order, rows
x / W, y / H, normalised t and, with C = 4, the polarity. Output ``(B, 7)`` = [p (3), q (4,
unnormalised)], as every eventpose model. ``input_size`` is ``(N,)``.

1. Sub-windows: the N points are cut into ``num_subwindows`` M runs of N / M consecutive points;
   the points being a uniform sample in time order, these are M consecutive slices of the
   window's events, of equal counts.
2. Per sub-window, a set abstraction stack (PointNet++ style), the same weights for all M:
   each level picks ``centroids`` points (``sampling``: "fps", farthest-point sampling over
   (x, y, t), started from the point farthest from the set's mean, so the picked set does not
   depend on the points' order; or "stride", every (P / Q)-th point of the time-ordered set, a
   uniform sample in time), groups each centroid's ``neighbours`` nearest points (squared
   distances by matrix product, then ``topk``), and runs a shared MLP (1 x 1 conv, BatchNorm,
   ReLU) on [the neighbour's offset from its centroid, the neighbour's features] followed by a
   max over the neighbours. The first level's features are the points' own (absolute) rows, so
   where an event lies is kept; the last level's centroids and features go through a shared MLP
   and a max over all of them: one feature per sub-window.
3. A bidirectional LSTM reads the M features in time order; attention weights (a linear score,
   softmax over the M steps) pool its outputs; dropout, FC ``fc_dim`` + ReLU, FC 7.

Order: the max-pools make each sub-window's feature invariant to the order of its points with
"fps" sampling (up to ties of distances); the sub-windows themselves are formed by time, which
is the point of the temporal head. "stride" sampling reads the time order, by design.

Export: every op is exportable (``argmax``, ``gather``, ``topk``, matrix products; the FPS loop
over centroids unrolls at tracing, one small block per centroid). ``torch.cdist`` is avoided (it
exports as a decomposition that is slower and less exact than the matrix product form).
"""

from __future__ import annotations

import torch
from torch import nn

from eventpose.data.representations import DEFAULT_NUM_POINTS
from eventpose.models.registry import register_model, register_variant
from eventpose.models.splstm import (
    POSE_DIM,
    PoseRegressor,
    build_branches,
    init_lstm_,
    run_lstm,
)

#: how a set abstraction level picks its centroids
SAMPLINGS = ("fps", "stride")
#: the registered point models (they read the "points" representation; configs/points-novel.toml)
POINT_MODELS = ("pep-compact", "pep-tiny")


def square_distances(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Squared Euclidean distances ``(S, P, D)``, ``(S, Q, D)`` -> ``(S, P, Q)`` (by matrix
    product; clamped at 0 against rounding)."""
    product = torch.bmm(a, b.transpose(1, 2))
    return ((a * a).sum(-1, keepdim=True) - 2 * product + (b * b).sum(-1).unsqueeze(1)).clamp_min(0.0)


def gather_points(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``values`` (S, P, F) at ``index`` (S, *I) int64 -> (S, *I, F)."""
    s, _, f = values.shape
    flat = index.reshape(s, -1, 1).expand(-1, -1, f)
    return values.gather(1, flat).reshape(*index.shape, f)


def farthest_point_sample(xyz: torch.Tensor, num: int) -> torch.Tensor:
    """Indices (S, num) int64 of ``num`` points of each set ``xyz`` (S, P, D) picked by
    farthest-point sampling: first the point farthest from the set's mean, then each time the
    point farthest from those picked so far. Vectorised over the S sets, a loop over the picks;
    a set with fewer distinct points than ``num`` repeats some (at distance 0).

    >>> xyz = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [0.1, 0.0], [0.0, 2.0]]])
    >>> farthest_point_sample(xyz, 3).tolist()
    [[3, 1, 0]]
    """
    centre = xyz.mean(1, keepdim=True)
    farthest = ((xyz - centre) ** 2).sum(-1).argmax(1)
    nearest = None
    picked = []
    for _ in range(num):
        picked.append(farthest)
        point = gather_points(xyz, farthest[:, None])  # (S, 1, D)
        d = ((xyz - point) ** 2).sum(-1)
        nearest = d if nearest is None else torch.minimum(nearest, d)
        farthest = nearest.argmax(1)
    return torch.stack(picked, 1)


def stride_sample(num_points: int, num: int) -> torch.Tensor:
    """Indices (num,) int64: every (num_points / num)-th point, centred in its stride."""
    return (torch.arange(num) * num_points + num_points // 2) // num


def _mlp(cin: int, widths: tuple[int, ...]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for cout in widths:
        layers += [nn.Conv2d(cin, cout, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]
        cin = cout
    return nn.Sequential(*layers)


class SetAbstraction(nn.Module):
    """One level: ``(xyz (S, P, 3), features (S, P, F))`` -> ``(xyz (S, Q, 3), (S, Q, widths[-1]))``
    (see the module docstring, step 2)."""

    def __init__(self, in_features: int, centroids: int, neighbours: int, widths: tuple[int, ...],
                 sampling: str = "fps", local_norm: bool = False) -> None:
        super().__init__()
        if sampling not in SAMPLINGS:
            raise ValueError(f"sampling must be one of {', '.join(SAMPLINGS)}, got {sampling!r}")
        self.centroids, self.neighbours, self.sampling = int(centroids), int(neighbours), sampling
        self.mlp = _mlp(in_features + 3, tuple(widths))
        self.out_features = int(widths[-1])
        self.local_norm = bool(local_norm)
        if self.local_norm:
            self.offset_scale = nn.Parameter(torch.ones(3))
            self.offset_shift = nn.Parameter(torch.zeros(3))

    def forward(self, xyz: torch.Tensor, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        num_points = xyz.shape[1]
        if self.centroids > num_points or self.neighbours > num_points:
            raise ValueError(f"a set of {num_points} points cannot give {self.centroids} centroids of "
                             f"{self.neighbours} neighbours")
        if self.sampling == "fps":
            centre = gather_points(xyz, farthest_point_sample(xyz, self.centroids))
        else:
            centre = xyz[:, stride_sample(num_points, self.centroids)]
        near = square_distances(centre, xyz).topk(self.neighbours, dim=2, largest=False).indices  # (S, Q, K)
        offset = gather_points(xyz, near) - centre.unsqueeze(2)
        if self.local_norm:  # offsets in units of the set's own RMS offset, then a learned affine
            rms = offset.pow(2).mean(dim=(1, 2, 3), keepdim=True).add(1e-12).sqrt()
            offset = self.offset_scale * offset / rms + self.offset_shift
        grouped = torch.cat([offset, gather_points(features, near)], dim=-1)  # (S, Q, K, 3 + F)
        out = self.mlp(grouped.permute(0, 3, 1, 2)).amax(dim=3)  # (S, F', Q)
        return centre, out.transpose(1, 2)


class PointSetEncoder(nn.Module):
    """A stack of :class:`SetAbstraction` levels and a global MLP + max: point sets
    ``(S, P, C)`` (rows x, y, t[, p]) -> ``(S, feature_dim)``."""

    def __init__(self, in_channels: int, levels: tuple[tuple[int, int, tuple[int, ...]], ...],
                 global_widths: tuple[int, ...], sampling: str = "fps", local_norm: bool = False) -> None:
        super().__init__()
        if in_channels < 3:
            raise ValueError(f"a point model reads point sets of 3 or 4 rows x, y, t[, p], not {in_channels}: "
                             'set data.representation = "points"')
        layers, features = [], in_channels
        for centroids, neighbours, widths in levels:
            layers.append(SetAbstraction(features, centroids, neighbours, tuple(widths), sampling, local_norm))
            features = layers[-1].out_features
        self.levels = nn.ModuleList(layers)
        self.head = _mlp(features + 3, tuple(global_widths))
        self.feature_dim = int(global_widths[-1])

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        """``points`` (S, P, C) -> (S, feature_dim)."""
        xyz, features = points[..., :3], points
        for level in self.levels:
            xyz, features = level(xyz, features)
        grouped = torch.cat([xyz, features], dim=-1).transpose(1, 2).unsqueeze(3)  # (S, 3 + F, Q, 1)
        return self.head(grouped).amax(dim=(2, 3))


class SubwindowEncoder(nn.Module):
    """``(B, C, N)`` points in time order -> ``(B, M, feature_dim)``: the N points cut into M
    runs of N / M, each encoded by one shared :class:`PointSetEncoder`."""

    def __init__(self, encoder: PointSetEncoder, num_points: int, num_subwindows: int) -> None:
        super().__init__()
        if num_subwindows < 1 or num_points % num_subwindows:
            raise ValueError(f"num_points {num_points} is not a multiple of num_subwindows {num_subwindows}")
        self.encoder = encoder
        self.num_points, self.num_subwindows = int(num_points), int(num_subwindows)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` (B, C, N) -> (B, M, feature_dim)."""
        if x.dim() != 3 or x.shape[2] != self.num_points:
            raise ValueError(f"point sets (B, C, {self.num_points}) expected, got {tuple(x.shape)}")
        b, c, _ = x.shape
        runs = x.transpose(1, 2).reshape(b * self.num_subwindows, self.num_points // self.num_subwindows, c)
        return self.encoder(runs).reshape(b, self.num_subwindows, -1)


class AttentiveBiLSTMHead(nn.Module):
    """``(B, M, F)`` -> ``(B, 7)``: a bidirectional LSTM over the M steps, attention pooling
    (linear score, softmax over M), dropout, FC ``fc_dim`` + ReLU, FC 7."""

    def __init__(self, feature_dim: int, hidden_size: int, fc_dim: int, dropout: float) -> None:
        super().__init__()
        self.lstm = nn.LSTM(feature_dim, hidden_size, batch_first=True, bidirectional=True)
        self.score = nn.Linear(2 * hidden_size, 1)
        self.dropout = nn.Dropout(dropout)
        self.fc = nn.Linear(2 * hidden_size, fc_dim)
        self.relu = nn.ReLU(inplace=True)
        self.out = nn.Linear(fc_dim, POSE_DIM)
        init_lstm_(self.lstm)

    def forward(self, steps: torch.Tensor) -> torch.Tensor:
        """``steps`` (B, M, F) -> (B, 7)."""
        hidden = run_lstm(self.lstm, steps)  # (B, M, 2 H), float32
        weights = torch.softmax(self.score(hidden), dim=1)  # (B, M, 1)
        pooled = (weights * hidden).sum(1)
        return self.out(self.relu(self.fc(self.dropout(pooled))))


def _point_model(in_channels, num_points, num_subwindows, levels, global_widths, sampling, hidden_size, fc_dim,
                 dropout, branches, local_norm) -> nn.Module:
    levels = tuple((int(q), int(k), tuple(int(v) for v in widths)) for q, k, widths in levels)

    def build() -> PoseRegressor:
        encoder = PointSetEncoder(in_channels, levels, tuple(global_widths), sampling, local_norm)
        backbone = SubwindowEncoder(encoder, num_points, num_subwindows)
        head = AttentiveBiLSTMHead(encoder.feature_dim, hidden_size, fc_dim, dropout)
        return PoseRegressor(backbone, head, (int(num_points),))

    return build_branches(build, branches)


@register_model("pep-compact")
def pep_compact(
    in_channels: int = 4,
    num_points: int = DEFAULT_NUM_POINTS,
    num_subwindows: int = 8,
    levels: tuple = ((32, 16, (32, 64)), (8, 8, (64, 128))),
    global_widths: tuple[int, ...] = (256,),
    sampling: str = "fps",
    hidden_size: int = 128,
    fc_dim: int = 256,
    dropout: float = 0.2,
    branches: int = 1,
    local_norm: bool = False,
) -> nn.Module:
    """Point model on raw events (PEPNet-style): set abstraction per sub-window, attentive Bi-LSTM.

    ``(B, in_channels, num_points)`` points (the "points" representation) -> ``(B, 7)``;
    ``levels``: (centroids, neighbours, MLP widths) per set abstraction level within each of
    the ``num_subwindows`` runs of points; ``sampling`` "fps" or "stride"; ``branches`` 2: one
    network for the position, one for the orientation.
    """
    return _point_model(in_channels, num_points, num_subwindows, levels, global_widths, sampling, hidden_size,
                        fc_dim, dropout, branches, local_norm)


pep_tiny = register_variant(
    "pep-tiny", pep_compact,
    """The pep-compact design, small and with stride sampling: under 2 ms a pose on one core.

    ``(B, in_channels, num_points)`` -> ``(B, 7)``; the arguments as for pep-compact.
    """,
    levels=((16, 8, (16, 32)), (4, 4, (64,))), global_widths=(128,), sampling="stride", hidden_size=64, fc_dim=128)
