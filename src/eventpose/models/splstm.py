"""Regression heads and the backbone + head wrapper that every eventpose model is.

The Stacked Spatial LSTM head of Nguyen et al.: a feature vector ``(B, F)`` is reshaped to
``(B, num_rows, F // num_rows)``, ``num_rows`` "sentences" of ``F // num_rows`` "words", read in
order by stacked LSTMs; the last hidden state of the top LSTM goes through FC ``fc_dim`` (ReLU)
and FC 7. The plain head (PoseNet style) maps the feature through the same FC layers without the
LSTM, so the LSTM's contribution can be measured on equal footing.
"""

from __future__ import annotations

from typing import Callable

import torch
from torch import nn

POSE_DIM = 7  # [px, py, pz, qx, qy, qz, qw]


def init_lstm_(lstm: nn.LSTM, forget_bias: float = 1.0) -> None:
    """In place: Xavier input weights, orthogonal recurrent weights, zero biases except the
    forget gate's (``forget_bias``, on ``bias_ih`` only). PyTorch's gate order is i, f, g, o."""
    hidden = lstm.hidden_size
    for name, param in lstm.named_parameters():
        if name.startswith("weight_ih"):
            for k in range(4):
                nn.init.xavier_uniform_(param.data[k * hidden:(k + 1) * hidden])
        elif name.startswith("weight_hh"):
            for k in range(4):
                nn.init.orthogonal_(param.data[k * hidden:(k + 1) * hidden])
        elif name.startswith("bias"):
            nn.init.zeros_(param)
            if name.startswith("bias_ih"):
                param.data[hidden:2 * hidden] = forget_bias


def run_lstm(lstm: nn.LSTM, x: torch.Tensor) -> torch.Tensor:
    """``lstm``'s output sequence for ``x`` ((B, T, F), batch first), computed in float32 with
    autocast off, whatever autocast the caller runs under: cuDNN's RNN autocast path has cast to
    float16 whatever dtype was asked for, and fp16 without loss scaling loses small gradients.
    The output is float32 (the layers after it cast it as their autocast says); gradients flow
    through the casts.

    >>> lstm = nn.LSTM(4, 3, batch_first=True)
    >>> with torch.autocast("cpu", dtype=torch.bfloat16):
    ...     out = run_lstm(lstm, torch.zeros(2, 5, 4, dtype=torch.bfloat16))
    >>> tuple(out.shape), out.dtype
    ((2, 5, 3), torch.float32)
    """
    with torch.autocast(device_type=x.device.type, enabled=False):
        return lstm(x.float())[0]


class SpatialLSTMHead(nn.Module):
    """SP-LSTM head: ``(B, feature_dim)`` -> ``(B, 7)``.

    dropout(p) on the feature -> reshape ``(B, num_rows, feature_dim // num_rows)`` ->
    ``num_layers`` stacked LSTMs of ``hidden_size`` over the rows -> last hidden state of the top
    LSTM -> FC ``fc_dim`` + ReLU -> FC 7. The paper: feature 4096, 64 rows, 2 x 256, FC 512.
    """

    def __init__(self, feature_dim: int, num_rows: int, hidden_size: int, num_layers: int, fc_dim: int,
                 dropout: float) -> None:
        super().__init__()
        if feature_dim % num_rows:
            raise ValueError(f"feature_dim {feature_dim} is not a multiple of num_rows {num_rows}")
        self.num_rows = num_rows
        self.row_dim = feature_dim // num_rows
        self.dropout = nn.Dropout(dropout)
        self.lstm = nn.LSTM(self.row_dim, hidden_size, num_layers=num_layers, batch_first=True)
        self.fc = nn.Linear(hidden_size, fc_dim)
        self.relu = nn.ReLU(inplace=True)
        self.out = nn.Linear(fc_dim, POSE_DIM)
        init_lstm_(self.lstm)

    def forward(self, feature: torch.Tensor) -> torch.Tensor:
        """``feature`` (B, feature_dim) -> (B, 7)."""
        rows = self.dropout(feature).reshape(feature.shape[0], self.num_rows, self.row_dim)
        hidden = run_lstm(self.lstm, rows)  # (B, num_rows, hidden_size), float32
        return self.out(self.relu(self.fc(hidden[:, -1])))


class FCPoseHead(nn.Module):
    """Plain regression head: ``(B, feature_dim)`` -> dropout(p) -> FC ``fc_dim`` + ReLU -> FC 7."""

    def __init__(self, feature_dim: int, fc_dim: int, dropout: float) -> None:
        super().__init__()
        self.dropout = nn.Dropout(dropout)
        self.fc = nn.Linear(feature_dim, fc_dim)
        self.relu = nn.ReLU(inplace=True)
        self.out = nn.Linear(fc_dim, POSE_DIM)

    def forward(self, feature: torch.Tensor) -> torch.Tensor:
        """``feature`` (B, feature_dim) -> (B, 7)."""
        return self.out(self.relu(self.fc(self.dropout(feature))))


class PoseRegressor(nn.Module):
    """``backbone`` ((B, C, H, W) -> (B, F)) followed by ``head`` ((B, F) -> (B, 7)).

    ``input_size`` (H, W) is the image size the model expects; the data pipeline resizes to it.
    A point model's is ``(N,)``: it reads (B, C, N) point sets, and its backbone may hand the
    head any feature shape the head takes.
    """

    def __init__(self, backbone: nn.Module, head: nn.Module, input_size: tuple[int, int]) -> None:
        super().__init__()
        self.backbone = backbone
        self.head = head
        self.input_size = tuple(input_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` (B, C, H, W) float -> (B, 7) = [p (3), q (4, unnormalised)]."""
        return self.head(self.backbone(x))


class TwoBranchRegressor(nn.Module):
    """Position from one :class:`PoseRegressor`, orientation from another: ``(B, C, H, W)`` ->
    ``(B, 7)`` = [first's p (3), second's q (4)], so the two targets share no weight and neither
    one's gradients shape the other's features (where one barely moves, fitting its jitter does
    not cost the other). Each branch's unused outputs are ignored."""

    def __init__(self, position: PoseRegressor, orientation: PoseRegressor) -> None:
        super().__init__()
        if tuple(position.input_size) != tuple(orientation.input_size):
            raise ValueError(f"the branches read different sizes: {position.input_size} and {orientation.input_size}")
        self.position = position
        self.orientation = orientation
        self.input_size = tuple(position.input_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` (B, C, H, W) float -> (B, 7) = [p (3), q (4, unnormalised)]."""
        return torch.cat([self.position(x)[:, :3], self.orientation(x)[:, 3:]], dim=1)


def build_branches(build: Callable[[], PoseRegressor], branches: int) -> nn.Module:
    """One network ``build()`` (``branches`` 1) or a position and an orientation network (2,
    :class:`TwoBranchRegressor`)."""
    if branches not in (1, 2):
        raise ValueError(f"branches must be 1 or 2, got {branches}")
    return build() if branches == 1 else TwoBranchRegressor(build(), build())
