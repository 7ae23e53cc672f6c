"""Self-describing checkpoints: everything needed to rebuild a model and its data pipeline.

A checkpoint is a dict of plain types and tensors saved with ``torch.save`` and loaded with
``torch.load(weights_only=True)``, so opening one never runs pickled code. What train writes::

    format            "eventpose-checkpoint/1"
    model_args        {"name": ..., every builder argument}  -> create_model(**model_args)
    model_state       the model's state_dict
    config            TrainConfig.to_dict()
    normalizer        PoseNormalizer.to_dict()
    sequences         one per training sequence: {"name", "path" (absolute, or None), "width",
                      "height" (the sensor, pixels), "window_s" (the median ground-truth interval,
                      s, or None), "split_seed", "split": Split.to_dict(), and "groundtruth"
                      (absolute) when its poses came from a separate file, with
                      "groundtruth_topic" when a pose topic of that bag was asked for};
                      the split's "train" holds the windows that trained (older checkpoints lack width, height,
                      window_s, split_seed and the split's thinning keys: read as defaults)
    epoch             last finished epoch (1-based; 0 before training)
    optimizer_state, scheduler_state, loss_state (learned loss weights, or None)
    rng_state         rank 0's torch RNG state; rng_states: every process's (older: absent)
    world_size        how many processes trained the last epoch (torchrun's; older: absent, 1)
    best_val          best validation score so far (lower is better), metrics (last epoch's row)

:func:`load_checkpoint` adds "path" (the file it read). Everything downstream of a checkpoint
starts here: :func:`find_checkpoint` (which file a run folder means), :func:`checkpoint_sensor_shape`
and :func:`checkpoint_window_s` (the images and windows the model takes), and
:func:`pipeline_from_checkpoint` (the model with its normaliser, representation and channels,
the one rebuild that evaluate, the predictors and export share).

torch is imported inside the functions that need it, so reading what a checkpoint says of its
sensor and window (or an ONNX export's predictor) costs no torch import.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from eventpose.atomic import atomic_path
from eventpose.errors import InputError
from eventpose.types import DEFAULT_HEIGHT, DEFAULT_WIDTH

if TYPE_CHECKING:
    import torch

    from eventpose.config import TrainConfig
    from eventpose.data.datasets import PoseNormalizer

FORMAT = "eventpose-checkpoint/1"
#: the default window for a checkpoint that does not record its ground-truth interval: the
#: Event Camera Dataset's 200 Hz motion capture
DEFAULT_WINDOW_S = 0.005
#: where a run folder keeps its checkpoint, in the order tried: the one chosen on validation, else
#: the last one; then the folder as a checkpoints/ folder itself
CHECKPOINT_CANDIDATES = ("checkpoints/best.pt", "checkpoints/last.pt", "best.pt")


def find_checkpoint(run: str | os.PathLike) -> tuple[Path, Path]:
    """``(run folder, checkpoint file)`` for a run folder (the first of
    :data:`CHECKPOINT_CANDIDATES` in it) or a checkpoint file (its run folder is the one above
    ``checkpoints/``). InputError naming the path when there is none."""
    path = Path(run)
    if path.is_file():
        folder = path.parent.parent if path.parent.name == "checkpoints" else path.parent
        return folder, path
    if not path.exists():
        raise InputError("no such run folder or checkpoint", path=path)
    for candidate in CHECKPOINT_CANDIDATES:
        if (path / candidate).is_file():
            return path, path / candidate
    raise InputError("not a run folder: no checkpoints/best.pt or checkpoints/last.pt", path=path)


def save_checkpoint(state: dict, path: str | os.PathLike) -> Path:
    """Write ``state`` atomically (a killed run never leaves a truncated checkpoint)."""
    import torch

    with atomic_path(path) as tmp:
        torch.save({"format": FORMAT, **state}, tmp)
    return Path(path)


def load_checkpoint(path: str | os.PathLike, *, map_location: str | torch.device = "cpu") -> dict:
    """Read a checkpoint file, or a run folder's (:func:`find_checkpoint`), with
    ``weights_only=True``; InputError naming the file if it is not one (FileNotFoundError when
    there is no such file)."""
    import torch

    path = Path(path)
    if path.is_dir():
        path = find_checkpoint(path)[1]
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


def checkpoint_window_s(ckpt: dict) -> float:
    """The window length in seconds a checkpoint was trained on: the median of its sequences'
    ground-truth intervals (recorded as ``window_s`` since training records it), else
    :data:`DEFAULT_WINDOW_S`.

    >>> checkpoint_window_s({"sequences": [{"window_s": 0.004}, {"window_s": 0.006}, {}]})
    0.005
    >>> checkpoint_window_s({"sequences": [{"name": "older"}]})
    0.005
    """
    import numpy as np

    values = [float(e["window_s"]) for e in ckpt.get("sequences") or [] if e.get("window_s")]
    values = [v for v in values if math.isfinite(v) and v > 0]
    return float(np.median(values)) if values else DEFAULT_WINDOW_S


def checkpoint_sensor_shape(ckpt: dict) -> tuple[int, int]:
    """(height, width) of the sensor a checkpoint's sequences came from (240 x 180 when it does
    not say); InputError when they differ (one model, one image size)."""
    shapes = {(int(e["height"]), int(e["width"])) for e in ckpt.get("sequences") or []
              if e.get("height") and e.get("width")}
    if len(shapes) > 1:
        raise InputError(f"the run's sequences have different sensor sizes {sorted(shapes)}",
                         path=ckpt.get("path"))
    return shapes.pop() if shapes else (DEFAULT_HEIGHT, DEFAULT_WIDTH)


@dataclass(frozen=True, eq=False)
class Pipeline:
    """What a checkpoint does to a window's event image, rebuilt (:func:`pipeline_from_checkpoint`).

    ``model``: the network with its weights, in eval mode, on the device asked for; it takes
    (B, ``channels``, *``input_size``) float32 images (the event image resized nearest-neighbour
    to ``input_size`` and its channels replicated to ``channels``). ``normalizer``: the
    training split's PoseNormalizer (model outputs -> metres). ``representation`` and
    ``representation_options``: how event images are made (:func:`eventpose.data.representations.represent`).
    ``config``: the run's TrainConfig.
    """

    model: torch.nn.Module
    normalizer: PoseNormalizer
    representation: str
    representation_options: dict
    channels: int
    config: TrainConfig

    @property
    def input_size(self) -> tuple[int, int]:
        """(height, width) of the model's input, pixels."""
        return tuple(self.model.input_size)


def input_channels(data_channels: int | None, model_args: dict) -> int:
    """The channels of the images a model reads: the config's ``data.channels`` (a one-channel
    representation replicated), else the model's ``in_channels`` (1 when unrecorded)."""
    return int(data_channels or model_args.get("in_channels", 1))


def pipeline_from_checkpoint(ckpt: dict, *, device: str | torch.device = "cpu") -> Pipeline:
    """The :class:`Pipeline` of a loaded checkpoint (:func:`load_checkpoint`), its model on
    ``device`` (a name as :func:`eventpose.device.torch_device` takes, or a torch.device).
    InputError for a config, device or model the checkpoint cannot rebuild. For example::

        pipeline = pipeline_from_checkpoint(load_checkpoint("runs/demo"), device="cuda")
        outputs = pipeline.model(x)  # x (B, pipeline.channels, *pipeline.input_size) -> (B, 7)
        poses = outputs_to_poses(outputs.cpu().numpy(), pipeline.normalizer)  # metres, unit q
    """
    from eventpose.config import TrainConfig
    from eventpose.data.datasets import PoseNormalizer
    from eventpose.device import torch_device

    config = TrainConfig.from_dict(ckpt["config"], source=str(ckpt.get("path", "checkpoint")))
    model = model_from_checkpoint(ckpt, device=torch_device(device))
    return Pipeline(model=model, normalizer=PoseNormalizer.from_dict(ckpt["normalizer"]),
                    representation=config.data.representation,
                    representation_options=dict(config.data.representation_options),
                    channels=input_channels(config.data.channels, ckpt["model_args"]),
                    config=config)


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
