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
    rng_state         rank 0's torch RNG state; rng_states: every process's (older: absent)
    world_size        how many processes trained the last epoch (torchrun's; older: absent, 1)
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
        blocked = _blocked_global(err)
        if blocked is not None:
            raise InputError("the file asks to run code when loaded, and is refused (only weights are loaded); "
                             "the blocked global", path=path, value=blocked) from None
        reason = (str(err).strip().splitlines() or [""])[0][:200]  # torch's messages run to many lines
        raise InputError(f"not a readable eventpose checkpoint: {err.__class__.__name__}: {reason}", path=path) from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise InputError(f"not an eventpose checkpoint (format {FORMAT!r} expected)", path=path)
    missing = [k for k in REQUIRED_KEYS if k not in ckpt]
    if missing or not isinstance(ckpt["model_args"], dict) or "name" not in ckpt["model_args"]:
        raise InputError("an eventpose checkpoint that lacks what rebuilds its model and data", path=path,
                         value=", ".join(missing) or "model_args.name")
    ckpt["path"] = str(path)
    return ckpt


#: what every checkpoint holds (see the module doc)
REQUIRED_KEYS = ("model_args", "model_state", "config", "normalizer", "sequences")


def _blocked_global(err: Exception) -> str | None:
    """The global a weights_only load refused (``posix.system``), when that is why it failed."""
    import re

    found = re.search(r"unsupported GLOBAL ([\w.]+)|Unsupported global: GLOBAL ([\w.]+)", str(err))
    return None if found is None else next(g for g in found.groups() if g)


def model_from_checkpoint(ckpt: dict, *, device: str | torch.device = "cpu") -> torch.nn.Module:
    """The checkpoint's model with its weights, in eval mode."""
    from eventpose.models import create_model

    try:
        model = create_model(**ckpt["model_args"])
    except (TypeError, ValueError) as err:
        raise InputError(f"the checkpoint's model cannot be built: {err}", path=ckpt.get("path")) from None
    try:
        model.load_state_dict(ckpt["model_state"])
    except (RuntimeError, TypeError, AttributeError) as err:
        raise InputError(f"the checkpoint's weights do not fit its model {ckpt['model_args']['name']}",
                         path=ckpt.get("path"), value=_state_mismatch(model, ckpt["model_state"], err)) from None
    return model.to(device).eval()


def _state_mismatch(model: torch.nn.Module, state, err: Exception) -> str:
    """What does not fit, in a few words: missing and unexpected tensor names, shape mismatches."""
    if not isinstance(state, dict):
        return f"model_state is a {type(state).__name__}, not a dict of tensors"
    own = model.state_dict()
    missing = sorted(set(own) - set(state))
    extra = sorted(set(state) - set(own))
    shapes = [f"{k} {tuple(getattr(state[k], 'shape', ()))} for {tuple(own[k].shape)}" for k in own
              if k in state and tuple(getattr(state[k], "shape", ())) != tuple(own[k].shape)]
    parts = [f"{len(missing)} missing ({', '.join(missing[:3])})" if missing else "",
             f"{len(extra)} unexpected ({', '.join(extra[:3])})" if extra else "",
             f"{len(shapes)} of other shapes ({', '.join(shapes[:2])})" if shapes else ""]
    return "; ".join(p for p in parts if p) or (str(err).strip().splitlines() or [""])[0][:200]
