"""Self-describing checkpoints: everything needed to rebuild a model and its data pipeline.

A checkpoint is a dict of plain types and tensors saved with ``torch.save`` and loaded with
``torch.load(weights_only=True)``, so opening one never runs pickled code::

    format            "eventpose-checkpoint/1"
    model_args        {"name": ..., every builder argument}  -> create_model(**model_args)
    model_state       the model's state_dict
    config            TrainConfig.to_dict()
    normalizer        PoseNormalizer.to_dict()
    sequences         [{"name", "path", "split_seed", "split": Split.to_dict()}] one per training
                      sequence; the split's "train" holds the windows that trained (older
                      checkpoints lack split_seed and the split's thinning keys: read as defaults)
    epoch             last finished epoch (1-based; 0 before training)
    optimizer_state, scheduler_state, loss_state (learned loss weights, or None)
    best_val          best validation score so far (lower is better), metrics (last epoch's row)
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from eventpose.atomic import atomic_path
from eventpose.errors import InputError

FORMAT = "eventpose-checkpoint/1"


def save_checkpoint(state: dict, path: str | os.PathLike) -> Path:
    """Write ``state`` atomically (a killed run never leaves a truncated checkpoint)."""
    with atomic_path(path) as tmp:
        torch.save({"format": FORMAT, **state}, tmp)
    return Path(path)


def load_checkpoint(path: str | os.PathLike, *, map_location: str | torch.device = "cpu") -> dict:
    """Read a checkpoint with ``weights_only=True``; InputError naming the file if it is not one."""
    path = Path(path)
    if path.is_dir():
        for candidate in (path / "checkpoints" / "best.pt", path / "best.pt", path / "checkpoints" / "last.pt"):
            if candidate.exists():
                path = candidate
                break
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as err:  # torch raises many types for a bad file; all mean "not a checkpoint"
        reason = (str(err).strip().splitlines() or [""])[0][:200]  # torch's messages run to many lines
        raise InputError(f"not a readable eventpose checkpoint: {err.__class__.__name__}: {reason}", path=path) from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise InputError(f"not an eventpose checkpoint (format {FORMAT!r} expected)", path=path)
    ckpt["path"] = str(path)
    return ckpt


def model_from_checkpoint(ckpt: dict, *, device: str | torch.device = "cpu") -> torch.nn.Module:
    """The checkpoint's model with its weights, in eval mode."""
    from eventpose.models import create_model

    model = create_model(**ckpt["model_args"])
    model.load_state_dict(ckpt["model_state"])
    return model.to(device).eval()
