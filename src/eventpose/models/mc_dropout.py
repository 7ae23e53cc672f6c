"""Monte Carlo dropout (Kendall & Cipolla 2016, "Modelling uncertainty in deep learning for camera
relocalization"): dropout kept on at test time, the pose taken as the mean of many stochastic
forward passes and their spread as the uncertainty.

:class:`MCDropout` behaves as ``nn.Dropout`` in training and as the identity in ``eval()`` (so a
deterministic forward, e.g. for ONNX export, has dropout off); :func:`predict_mc` switches it on,
with an explicit seed, for the duration of one call.
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from eventpose.geometry import mean_poses, quaternion_angle_deg


class MCDropout(nn.Module):
    """Dropout with probability ``p`` that :func:`predict_mc` can keep on in ``eval()``.

    In training it is ``F.dropout`` (the global generator, which the training loop seeds); while
    sampling it draws its masks from the generator that :func:`predict_mc` hands it. Shape is kept.
    """

    def __init__(self, p: float = 0.5) -> None:
        super().__init__()
        if not 0.0 <= p < 1.0:
            raise ValueError(f"dropout probability must be in [0, 1), got {p}")
        self.p = p
        self.generator: torch.Generator | None = None  # set only inside predict_mc

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.p == 0.0:
            return x
        if self.generator is not None:
            keep = torch.rand(x.shape, generator=self.generator, dtype=x.dtype, device=x.device) >= self.p
            return x * keep / (1.0 - self.p)
        return F.dropout(x, self.p, self.training)

    def extra_repr(self) -> str:
        return f"p={self.p}"


class MCPrediction(NamedTuple):
    """The result of :func:`predict_mc`.

    pose: (B, 7) [mean position (3, m), mean unit quaternion (4, qx qy qz qw, qw >= 0)].
    position_std_m: (B,) sqrt(trace of the samples' position covariance): the RMS distance of a
    sample from the mean position.
    orientation_std_deg: (B,) RMS geodesic angle of a sample's rotation from the mean rotation.
    samples: (S, B, 7) the raw sampled outputs.
    """

    pose: torch.Tensor
    position_std_m: torch.Tensor
    orientation_std_deg: torch.Tensor
    samples: torch.Tensor


@contextmanager
def _sampling(modules: list[MCDropout], generator: torch.Generator):
    try:
        for m in modules:
            m.generator = generator
        yield
    finally:
        for m in modules:
            m.generator = None


@torch.no_grad()
def predict_mc(
    model: nn.Module,
    x: torch.Tensor,
    num_samples: int = 40,
    seed: int = 0,
    max_batch: int = 64,
) -> MCPrediction:
    """Monte Carlo dropout prediction for ``x`` (B, C, H, W) with ``num_samples`` passes.

    ``model`` must contain at least one :class:`MCDropout` (``bayesian-posenet`` does); it is
    run in ``eval()`` with only those layers sampling, and its mode is restored afterwards. Masks
    come from a generator seeded with ``seed``, so the result is deterministic given the seed.
    If the model has ``mc_prefix``/``mc_suffix`` (the deterministic part before its first
    dropout and the rest), the prefix runs once and only the suffix is sampled, in chunks of at
    most ``max_batch`` rows.
    """
    modules = [m for m in model.modules() if isinstance(m, MCDropout)]
    if not modules:
        raise ValueError(f"{type(model).__name__} has no MCDropout layers to sample")
    if num_samples < 2:
        raise ValueError(f"num_samples must be >= 2, got {num_samples}")
    generator = torch.Generator(device=x.device).manual_seed(seed)
    was_training = model.training
    model.eval()
    try:
        if hasattr(model, "mc_prefix") and hasattr(model, "mc_suffix"):
            prefix, suffix = model.mc_prefix, model.mc_suffix
        else:
            prefix, suffix = (lambda t: t), model
        with _sampling(modules, generator):
            h = prefix(x)
            batch = h.shape[0]
            per_chunk = max(1, max_batch // batch)
            chunks = []
            for start in range(0, num_samples, per_chunk):
                n = min(per_chunk, num_samples - start)
                repeated = h.repeat(n, *([1] * (h.dim() - 1)))  # (n * B, ...), sample-major
                chunks.append(suffix(repeated).reshape(n, batch, -1))
        samples = torch.cat(chunks, 0)  # (S, B, 7)
    finally:
        model.train(was_training)
    return _summarize_samples(samples)


def _summarize_samples(samples: torch.Tensor) -> MCPrediction:
    """The mean pose of ``samples`` (S, B, 7) (:func:`eventpose.geometry.mean_poses`: the mean
    position and Markley's mean rotation, unit, canonical) and their spread, as tensors of the
    samples' dtype and device."""
    s = samples.detach().cpu().double().numpy()
    pose = mean_poses(s)  # (B, 7)
    position_std = np.sqrt(np.square(s[..., :3] - pose[:, :3]).sum(-1).mean(0))
    orientation_std = np.sqrt(np.square(quaternion_angle_deg(s[..., 3:], pose[:, 3:])).mean(0))  # over (S, B)
    pose_t, position_std_t, orientation_std_t = (torch.from_numpy(a).to(samples)
                                                 for a in (pose, position_std, orientation_std))
    return MCPrediction(pose_t, position_std_t, orientation_std_t, samples)
