"""Pose regression losses in torch. Predictions and targets are (B, 7) = [p (3, m), q (4, qx qy
qz qw)]; targets are unit and canonical (qw >= 0), predictions raw network outputs.

- ``pose_loss``: the SP-LSTM paper's ||p^ - p||_2 + beta ||q^ - q||_2, per-sample Euclidean norms
  (not squared, not MSE) averaged over the batch. The orientation term is sign invariant,
  min(||q^ - q||, ||q^ + q||), because canonical targets jump where a path crosses qw = 0.
  beta = 1 is the paper's; PoseNet's beta-weighted loss (Kendall 2015, e.g. beta = 500 indoors)
  is the same function with another beta.
- ``LearnedPoseLoss``: Kendall & Cipolla 2017's learned weighting,
  L = Lp e^{-s_x} + s_x + Lq e^{-s_q} + s_q, with s_x, s_q trainable (add the loss module's
  parameters to the optimiser).
- Models with auxiliary heads return ``(main, aux1, aux2)`` in training; every loss here accepts
  that tuple and weighs the auxiliary outputs by ``aux_weights`` (0.3 each, as in PoseNet).

>>> import torch
>>> target = torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]])
>>> pred = torch.tensor([[3.0, 4.0, 0.0, 0.0, 0.0, 0.0, -1.0]])
>>> float(pose_loss(pred, target))  # ||(3, 4, 0)|| + 0 (q^ = -q is the same rotation)
5.0
"""

from __future__ import annotations

import torch
from torch import nn

#: PoseNet's weights for the two auxiliary regressors (the main one weighs 1)
AUX_WEIGHTS = (0.3, 0.3)

Outputs = torch.Tensor | tuple[torch.Tensor, ...] | list[torch.Tensor]


def _check(pred: torch.Tensor, target: torch.Tensor) -> None:
    if pred.dim() != 2 or pred.shape[-1] != 7 or pred.shape != target.shape:
        raise ValueError(f"pred and target must both be (B, 7), got {tuple(pred.shape)} and {tuple(target.shape)}")


def pose_error_terms(pred: torch.Tensor, target: torch.Tensor, normalize: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-sample ``(||p^ - p||_2, min(||q^ - q||_2, ||q^ + q||_2))``, each (B,).

    ``normalize`` divides q^ by its norm first (the paper regresses raw q, so it is off by
    default). The gradient is finite even where an error is exactly zero.
    """
    _check(pred, target)
    position = torch.linalg.vector_norm(pred[:, :3] - target[:, :3], dim=1)
    q = pred[:, 3:]
    if normalize:
        q = q / torch.linalg.vector_norm(q, dim=1, keepdim=True).clamp_min(1e-8)
    minus = torch.linalg.vector_norm(q - target[:, 3:], dim=1)
    plus = torch.linalg.vector_norm(q + target[:, 3:], dim=1)
    return position, torch.minimum(minus, plus)


def combined_error_terms(
    outputs: Outputs,
    target: torch.Tensor,
    normalize: bool = False,
    aux_weights: tuple[float, ...] = AUX_WEIGHTS,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Batch-mean position and orientation terms (two scalars) of ``outputs``: one (B, 7) tensor,
    or ``(main, *aux)`` where aux output i weighs ``aux_weights[i]`` and ``main`` weighs 1."""
    if isinstance(outputs, torch.Tensor):
        outputs, weights = (outputs,), (1.0,)
    else:
        outputs = tuple(outputs)
        if len(outputs) - 1 > len(aux_weights):
            raise ValueError(f"{len(outputs) - 1} auxiliary outputs but only {len(aux_weights)} aux_weights")
        weights = (1.0, *aux_weights[: len(outputs) - 1])
    position = orientation = 0.0
    for weight, pred in zip(weights, outputs):
        p, q = pose_error_terms(pred, target, normalize)
        position = position + weight * p.mean()
        orientation = orientation + weight * q.mean()
    return position, orientation


def pose_loss(
    pred: Outputs,
    target: torch.Tensor,
    beta: float = 1.0,
    normalize: bool = False,
    aux_weights: tuple[float, ...] = AUX_WEIGHTS,
) -> torch.Tensor:
    """Scalar mean over the batch of ||p^ - p||_2 + beta * min(||q^ - q||_2, ||q^ + q||_2).

    ``pred`` (B, 7) or a ``(main, *aux)`` tuple (see :func:`combined_error_terms`);
    ``target`` (B, 7) with unit quaternions.
    """
    position, orientation = combined_error_terms(pred, target, normalize, aux_weights)
    return position + beta * orientation


class PoseLoss(nn.Module):
    """:func:`pose_loss` as a module with fixed ``beta``, ``normalize`` and ``aux_weights``."""

    def __init__(self, beta: float = 1.0, normalize: bool = False, aux_weights: tuple[float, ...] = AUX_WEIGHTS) -> None:
        super().__init__()
        self.beta = float(beta)
        self.normalize = normalize
        self.aux_weights = tuple(aux_weights)

    def forward(self, pred: Outputs, target: torch.Tensor) -> torch.Tensor:
        return pose_loss(pred, target, self.beta, self.normalize, self.aux_weights)

    def extra_repr(self) -> str:
        return f"beta={self.beta}, normalize={self.normalize}"


class LearnedPoseLoss(nn.Module):
    """Kendall & Cipolla 2017: L = Lp e^{-s_x} + s_x + Lq e^{-s_q} + s_q (Lp, Lq as in pose_loss).

    ``position_log_weight`` (s_x) and ``orientation_log_weight`` (s_q) are trainable scalars,
    initialised to 0 and -3 as the paper suggests.
    """

    def __init__(
        self,
        init_position_log_weight: float = 0.0,
        init_orientation_log_weight: float = -3.0,
        normalize: bool = False,
        aux_weights: tuple[float, ...] = AUX_WEIGHTS,
    ) -> None:
        super().__init__()
        self.position_log_weight = nn.Parameter(torch.tensor(float(init_position_log_weight)))
        self.orientation_log_weight = nn.Parameter(torch.tensor(float(init_orientation_log_weight)))
        self.normalize = normalize
        self.aux_weights = tuple(aux_weights)

    def forward(self, pred: Outputs, target: torch.Tensor) -> torch.Tensor:
        position, orientation = combined_error_terms(pred, target, self.normalize, self.aux_weights)
        s_x, s_q = self.position_log_weight, self.orientation_log_weight
        return position * torch.exp(-s_x) + s_x + orientation * torch.exp(-s_q) + s_q


#: name -> (class, default keyword arguments)
LOSSES = {
    "paper": (PoseLoss, {"beta": 1.0}),
    "beta": (PoseLoss, {"beta": 500.0}),
    "learned": (LearnedPoseLoss, {}),
}


def build_loss(name: str = "paper", **kwargs) -> nn.Module:
    """A loss module ``loss(pred_or_tuple, target) -> scalar`` by name.

    "paper" (default): ||dp|| + ||dq||; "beta": PoseNet's ||dp|| + beta ||dq|| (beta 500 unless
    given); "learned": :class:`LearnedPoseLoss` (it has parameters: optimise them too).
    ``kwargs`` go to the class (beta, normalize, aux_weights, init_*_log_weight).
    Raises ValueError for an unknown name or keyword.
    """
    if name not in LOSSES:
        raise ValueError(f"unknown loss {name!r}; known losses: {', '.join(LOSSES)}")
    cls, defaults = LOSSES[name]
    try:
        return cls(**{**defaults, **kwargs})
    except TypeError as err:
        raise ValueError(f"loss {name!r}: {err}") from None
