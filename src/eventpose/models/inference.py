"""Run a trained model over a dataset: poses in metres with unit canonical quaternions."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from eventpose.data.datasets import EventWindowDataset, PoseNormalizer
from eventpose.geometry import canonicalize_quaternion, normalize_quaternion
from eventpose.models import MCDropout, predict_mc
from eventpose.progress import progress_bar


@dataclass(frozen=True)
class Prediction:
    """``poses`` (N, 7) float64 [p (m), unit canonical q]; for Monte-Carlo models also the
    per-pose uncertainty ``position_std_m`` (N,) and ``orientation_std_deg`` (N,), else None."""

    poses: np.ndarray
    position_std_m: np.ndarray | None = None
    orientation_std_deg: np.ndarray | None = None


def has_mc_dropout(model: torch.nn.Module) -> bool:

    return any(isinstance(m, MCDropout) for m in model.modules())


def outputs_to_poses(outputs: np.ndarray, normalizer: PoseNormalizer) -> np.ndarray:
    """Raw (N, 7) network outputs -> poses in metres with unit canonical quaternions."""
    poses = normalizer.denormalize(np.asarray(outputs, dtype=np.float64))
    q = poses[:, 3:]
    q[np.linalg.norm(q, axis=1) == 0] = (0.0, 0.0, 0.0, 1.0)  # a zero output means no rotation
    poses[:, 3:] = canonicalize_quaternion(normalize_quaternion(q))
    return poses


@torch.no_grad()
def predict_poses(
    model: torch.nn.Module,
    dataset: EventWindowDataset,
    *,
    batch_size: int = 64,
    device: str | torch.device = "cpu",
    mc_samples: int | None = None,
    seed: int = 0,
    progress: bool = False,
) -> Prediction:
    """Poses for every sample of ``dataset`` (denormalised with the dataset's normaliser).

    A model with Monte-Carlo dropout (``bayesian-posenet``) is sampled ``mc_samples`` times
    (40 when None; 0 means a deterministic pass) and the mean pose returned with its spread.
    """

    model = model.to(device).eval()
    use_mc = has_mc_dropout(model) and (mc_samples is None or mc_samples > 0)
    num_samples = 40 if mc_samples is None else mc_samples
    outputs, pos_std, ori_std = [], [], []
    starts = range(0, len(dataset), batch_size)
    bar = progress_bar(len(starts), unit="batch", desc="predict", enabled=progress)
    for start in starts:
        positions = np.arange(start, min(start + batch_size, len(dataset)))
        x = dataset.images(positions).to(device)
        if use_mc:
            mc = predict_mc(model, x, num_samples=num_samples, seed=seed + start)
            outputs.append(mc.pose.float().cpu().numpy())
            pos_std.append(mc.position_std_m.cpu().numpy())
            ori_std.append(mc.orientation_std_deg.cpu().numpy())
        else:
            out = model(x)
            outputs.append(out.float().cpu().numpy())
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    raw = np.concatenate(outputs) if outputs else np.zeros((0, 7))
    poses = outputs_to_poses(raw, dataset.normalizer)
    if use_mc:
        # the MC position spread is in normalised units: scale it back by the mean std
        scale = float(np.mean(dataset.normalizer.position_std))
        return Prediction(poses, np.concatenate(pos_std) * scale, np.concatenate(ori_std))
    return Prediction(poses)


@torch.no_grad()
def predict_nearest_poses(model: torch.nn.Module, dataset: EventWindowDataset, *, batch_size: int = 64,
                          device: str | torch.device = "cpu") -> np.ndarray | None:
    """(N, 7) float64 poses (m, unit canonical q) of the indexed training window nearest each
    sample of ``dataset`` by ``model``'s learned descriptor (its ``nearest_poses``: a retrieval
    model, :mod:`eventpose.models.retrieval`); None for a model without one."""
    if not callable(getattr(model, "nearest_poses", None)):
        return None
    model = model.to(device).eval()
    outputs = [model.nearest_poses(dataset.images(np.arange(start, min(start + batch_size, len(dataset)))).to(device))
               .float().cpu().numpy() for start in range(0, len(dataset), batch_size)]
    return outputs_to_poses(np.concatenate(outputs) if outputs else np.zeros((0, 7)), dataset.normalizer)


@torch.no_grad()
def time_inference(model: torch.nn.Module, input_shape: tuple[int, ...], *, batch_size: int = 1,
                   repeats: int = 20, warmup: int = 3, device: str | torch.device = "cpu") -> float:
    """Median milliseconds per forward pass of a (batch_size, *input_shape) zero input."""
    model = model.to(device).eval()
    x = torch.zeros((batch_size, *input_shape), device=device)
    for _ in range(warmup):
        model(x)
    times = []
    for _ in range(repeats):
        if str(device).startswith("cuda"):
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        model(x)
        if str(device).startswith("cuda"):
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)
