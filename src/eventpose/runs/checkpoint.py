"""Self-describing checkpoints: everything needed to rebuild a model and its data pipeline.

A checkpoint is a :class:`~eventpose.runs.records.Checkpoint` (its keys and their upgrade from
older files: :mod:`eventpose.runs.records`), saved with ``torch.save`` as plain types and tensors
and loaded with ``torch.load(weights_only=True)``, so opening one never runs pickled code.
It carries ``content_hash``, a blake2b digest of everything else it holds (:func:`state_digest`:
every tensor's bytes, dtype and shape, every plain value), checked on load: a file damaged
after it was written (flipped bytes that torch still reads) is one InputError naming it. A
checkpoint of before the hash loads unchecked (:func:`~eventpose.runs.records.upgrade_checkpoint`).
:func:`load_checkpoint` reads a file or a run folder's (:func:`eventpose.runs.folder.find_checkpoint`)
into the record, with the path it read. Everything downstream of a checkpoint starts here:
:func:`checkpoint_sensor_shape`, :func:`checkpoint_window_s` and :func:`checkpoint_window_events` (the images and windows the
model takes), and :func:`pipeline_from_checkpoint` (the model with its normaliser,
representation and channels, the one rebuild that evaluate, the predictors and export share).

torch is imported inside the functions that need it, so reading what a checkpoint says of its
sensor and window (or an ONNX export's predictor) costs no torch import.
"""

from __future__ import annotations

import math
import os
import re
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from eventpose.atomic import atomic_path, refuse_link_loop
from eventpose.errors import InputError
from eventpose.runs.folder import find_checkpoint
from eventpose.runs.records import CHECKPOINT_FORMAT, Checkpoint
from eventpose.types import DEFAULT_HEIGHT, DEFAULT_WIDTH

if TYPE_CHECKING:
    import torch

    from eventpose.config import TrainConfig
    from eventpose.data.datasets import PoseNormalizer

#: the default window for a checkpoint that does not record its ground-truth interval: the
#: Event Camera Dataset's 200 Hz motion capture
DEFAULT_WINDOW_S = 0.005


def save_checkpoint(ckpt: Checkpoint | dict, path: str | os.PathLike) -> Path:
    """Write ``ckpt`` atomically (a killed run never leaves a truncated checkpoint): a record as
    its ``to_dict()``, a dict as it is (with the format added; how tests write older files)."""
    import torch

    state = ckpt.to_dict() if isinstance(ckpt, Checkpoint) else {"format": CHECKPOINT_FORMAT, **ckpt}
    state = {k: v for k, v in state.items() if k != CONTENT_HASH_KEY}
    state[CONTENT_HASH_KEY] = state_digest(state)
    # through a Python file object, whose OSError (ENOSPC, EFBIG) torch's own RuntimeError
    # follows, so that atomic_path tells a full disk (NoSpaceError naming ``path``); written to
    # a path, torch's C++ stream keeps no errno
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        torch.save(state, f)
    return Path(path)


def load_checkpoint(path: str | os.PathLike, *, map_location: str | torch.device = "cpu") -> Checkpoint:
    """The :class:`~eventpose.runs.records.Checkpoint` in a file, or a run folder's
    (:func:`~eventpose.runs.folder.find_checkpoint`), read with ``weights_only=True`` and upgraded
    to the current schema; InputError naming the file if it is not one (FileNotFoundError when
    there is no such file)."""
    import torch

    refuse_link_loop(path)
    path = Path(path)
    if path.exists():  # a run folder's checkpoint; a run's config.toml (or split, metrics) refused
        path = find_checkpoint(path)[1]
    try:
        with warnings.catch_warnings():  # "Detected pickle protocol 4": about a file that is no checkpoint
            warnings.filterwarnings("ignore", category=UserWarning, module=r"torch\._weights_only_unpickler")
            state = torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as err:  # torch raises many types for a bad file; all mean "not a checkpoint"
        blocked = _blocked_global(err)
        if blocked is not None:
            raise InputError("the file asks to run code when loaded, and is refused (only weights are loaded); "
                             "the blocked global", path=path, value=blocked) from None
        kind = _file_kind(path)
        if kind is not None:
            raise InputError(f"not an eventpose checkpoint: {kind}", path=path) from None
        # torch's messages run to many lines and advise loading unsafely: its own reason only
        found = re.search(r"WeightsUnpickler error:\s*(\S[^\n]*)", str(err))
        reason = found.group(1) if found else (str(err).strip().splitlines() or [""])[0]
        raise InputError(f"not a readable eventpose checkpoint: {err.__class__.__name__}: {reason[:200]}",
                         path=path) from None
    if isinstance(state, dict) and CONTENT_HASH_KEY in state:
        stored = state.pop(CONTENT_HASH_KEY)
        try:
            found = state_digest(state)
        except Exception as err:  # a value no checkpoint holds: the damage turned it into another
            found = f"unhashable {type(err).__name__}"
        if stored != found:
            raise InputError("a damaged checkpoint: its content does not match the hash it was saved with "
                             "(the file changed after it was written)", path=path,
                             value=f"{CONTENT_HASH_KEY} {str(stored)[:24]}, content {found[:24]}") from None
    return Checkpoint.from_dict(state, path=str(path))


#: the key of a checkpoint's hash of the rest of its content
CONTENT_HASH_KEY = "content_hash"


def state_digest(state) -> str:
    """``"blake2b:HEX"`` of a checkpoint's content, as saved and as loaded alike: dict keys in
    order, lists and tuples, every tensor's dtype, shape and bytes (on the CPU), plain values by
    their repr (floats exactly)."""
    import hashlib

    digest = hashlib.blake2b(digest_size=16)
    _digest_into(digest, state)
    return "blake2b:" + digest.hexdigest()


def _digest_into(digest, value) -> None:
    import numpy as np
    import torch

    if isinstance(value, torch.Tensor):
        t = value.detach().cpu().contiguous()
        digest.update(f"T{t.dtype}{tuple(t.shape)}:".encode())
        if t.numel():
            digest.update(t.reshape(-1).view(torch.uint8).numpy().data if t.dtype != torch.bool
                          else t.to(torch.uint8).numpy().data)
    elif isinstance(value, np.ndarray):
        a = np.ascontiguousarray(value)
        digest.update(f"A{a.dtype.str}{a.shape}:".encode())
        digest.update(a.tobytes() if a.dtype.hasobject else a.data)
    elif isinstance(value, dict):
        digest.update(f"D{len(value)}:".encode())
        for k, v in value.items():
            _digest_into(digest, k)
            _digest_into(digest, v)
    elif isinstance(value, (list, tuple)):
        digest.update(f"{'L' if isinstance(value, list) else 'U'}{len(value)}:".encode())
        for v in value:
            _digest_into(digest, v)
    elif value is None or isinstance(value, (bool, int, float, complex, str, bytes, torch.dtype, torch.device)):
        text = repr(value).encode()
        digest.update(f"{type(value).__name__}{len(text)}:".encode() + text)
    else:  # another type weights_only lets through: its name (its repr may hold an address)
        digest.update(f"O{type(value).__qualname__};".encode())


def _file_kind(path: Path) -> str | None:
    """What a file that torch could not load is, when it is plainly something else: an ONNX
    export, a numpy array, a pickle (not torch.save's archive), text, nothing; else None."""
    try:
        with open(path, "rb") as f:
            head = f.read(512)
    except OSError:
        return None
    if path.suffix.lower() == ".onnx":
        return "an ONNX export (relocalize runs one; evaluate and export take a checkpoint or a run folder)"
    if not head:
        return "an empty file"
    if head.startswith(b"\x93NUMPY"):
        return "a numpy array file"
    if head.startswith(b"PK\x03\x04"):
        return None  # an archive, as torch.save writes: torch's reason says what is wrong with it
    if head[:1] == b"\x80" and head[1:2] in (b"\x02", b"\x03", b"\x04", b"\x05"):
        return "a pickle, not torch.save's archive (it is not loaded: a pickle can run code)"
    text = head.decode("utf-8", errors="replace")[:-3]  # the last character may be cut
    return "a text file" if all(c.isprintable() or c in "\t\r\n" for c in text) and "\ufffd" not in text else None


def _blocked_global(err: Exception) -> str | None:
    """The global a weights_only load refused (``posix.system``), when that is why it failed."""
    found = re.search(r"unsupported GLOBAL ([\w.]+)|Unsupported global: GLOBAL ([\w.]+)", str(err))
    return None if found is None else next(g for g in found.groups() if g)


def model_from_checkpoint(ckpt: Checkpoint, *, device: str | torch.device = "cpu") -> torch.nn.Module:
    """The checkpoint's model with its weights, in eval mode."""
    from eventpose.models import create_model

    try:
        model = create_model(**ckpt.model_args)
    except (TypeError, ValueError) as err:
        raise InputError(f"the checkpoint's model cannot be built: {err}", path=ckpt.path) from None
    try:
        model.load_state_dict(ckpt.model_state)
    except (RuntimeError, TypeError, AttributeError) as err:
        raise InputError(f"the checkpoint's weights do not fit its model {ckpt.model_name}",
                         path=ckpt.path, value=_state_mismatch(model, ckpt.model_state, err)) from None
    return model.to(device).eval()


def checkpoint_window_s(ckpt: Checkpoint) -> float:
    """The window length in seconds a checkpoint was trained on: the median of its sequences'
    ground-truth intervals (recorded as ``window_s`` since training records it), else
    :data:`DEFAULT_WINDOW_S`.

    >>> from eventpose.runs.records import SequenceEntry
    >>> checkpoint_window_s(Checkpoint(sequences=(SequenceEntry("a", window_s=0.004),
    ...                                           SequenceEntry("b", window_s=0.006), SequenceEntry("c"))))
    0.005
    >>> checkpoint_window_s(Checkpoint(sequences=(SequenceEntry("older"),)))
    0.005
    """
    import numpy as np

    values = [float(e.window_s) for e in ckpt.sequences if e.window_s]
    values = [v for v in values if math.isfinite(v) and v > 0]
    return float(np.median(values)) if values else DEFAULT_WINDOW_S


def checkpoint_window_events(ckpt: Checkpoint) -> int | None:
    """The events per window of a checkpoint trained on count windows (``data.window = "count"``),
    else None (time windows: every checkpoint of before count windows).

    >>> checkpoint_window_events(Checkpoint()) is None
    True
    """
    data = ckpt.config.data
    return int(data.window_events) if data.window == "count" and data.window_events else None


def checkpoint_sensor_shape(ckpt: Checkpoint) -> tuple[int, int]:
    """(height, width) of the sensor a checkpoint's sequences came from (240 x 180 when it does
    not say); InputError when they differ (one model, one image size)."""
    shapes = {(int(e.height), int(e.width)) for e in ckpt.sequences if e.height and e.width}
    if len(shapes) > 1:
        raise InputError(f"the run's sequences have different sensor sizes {sorted(shapes)}", path=ckpt.path)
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


def pipeline_from_checkpoint(ckpt: Checkpoint, *, device: str | torch.device = "cpu") -> Pipeline:
    """The :class:`Pipeline` of a loaded checkpoint (:func:`load_checkpoint`), its model on
    ``device`` (a name as :func:`eventpose.device.torch_device` takes, or a torch.device).
    InputError for a config, device or model the checkpoint cannot rebuild. For example::

        pipeline = pipeline_from_checkpoint(load_checkpoint("runs/demo"), device="cuda")
        outputs = pipeline.model(x)  # x (B, pipeline.channels, *pipeline.input_size) -> (B, 7)
        poses = outputs_to_poses(outputs.cpu().numpy(), pipeline.normalizer)  # metres, unit q
    """
    from eventpose.data.datasets import PoseNormalizer
    from eventpose.device import torch_device

    config = ckpt.config
    model = model_from_checkpoint(ckpt, device=torch_device(device))
    return Pipeline(model=model, normalizer=PoseNormalizer.from_dict(ckpt.normalizer),
                    representation=config.data.representation,
                    representation_options=dict(config.data.representation_options),
                    channels=input_channels(config.data.channels, ckpt.model_args),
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
