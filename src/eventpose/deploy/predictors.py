"""Predictors: poses from event images, by torch from a checkpoint or by ONNX Runtime from an export.

A *predictor* is any object with

- ``representation`` (str) and ``representation_options`` (dict): how event images are made;
- ``sensor_shape`` (H, W): the size of the images it takes;
- ``window_s`` (float): the window length it was trained on (the default window);
- ``window_events`` (int or None, optional): the events per window of a model trained on count
  windows (``data.window = "count"``), None for time windows (and where the attribute is absent);
- ``predict(images)``: (B, C, H, W) float32 event images at sensor size, with the
  representation's own channels -> (B, 7) float64 poses [p (m), unit quaternion qx qy qz qw,
  qw >= 0].

:class:`TorchPredictor` runs a checkpoint (the pipeline of
:func:`eventpose.runs.checkpoint.pipeline_from_checkpoint`), :class:`OnnxPredictor` a file written by
:func:`eventpose.deploy.export.export_onnx`; :func:`load_predictor` picks one by the path. The
streaming relocalizer (:mod:`eventpose.deploy.stream`) takes either::

    predictor = load_predictor("runs/shapes/checkpoints/best.pt")   # or "shapes.onnx"
    poses = predictor.predict(images)                                # (B, 7)

ONNX Runtime is imported only by :class:`OnnxPredictor` (the ``onnx`` extra: without it, one
:class:`~eventpose.errors.MissingExtraError` line naming it), torch only by
:class:`TorchPredictor`: relocalizing with an ONNX export needs no torch import.
"""

from __future__ import annotations

import json
import math
import os
import re
import time
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from eventpose.device import torch_device
from eventpose.errors import InputError, one_line, require_extra
from eventpose.runs.checkpoint import (
    checkpoint_sensor_shape,
    checkpoint_window_events,
    checkpoint_window_s,
    load_checkpoint,
    pipeline_from_checkpoint,
)
from eventpose.runs.records import Checkpoint

__all__ = ["INPUT_NAME", "ONNX_FORMAT", "OUTPUT_NAME", "OnnxPredictor", "Predictor", "TorchPredictor",
           "load_predictor", "read_onnx_metadata"]

#: what an exported file's metadata says it is, and its graph's input and output names
ONNX_FORMAT = "eventpose-onnx/1"
INPUT_NAME = "event_images"
OUTPUT_NAME = "poses"


@runtime_checkable
class Predictor(Protocol):
    """What the relocalizer needs of a model (see the module docstring)."""

    representation: str
    representation_options: dict
    sensor_shape: tuple[int, int]
    window_s: float

    def predict(self, images: np.ndarray) -> np.ndarray:
        """(B, C, H, W) float32 event images (point sets: (B, C, N)) -> (B, 7) float64 poses
        (m, unit canonical q)."""
        ...


class TorchPredictor:
    """A checkpoint's model as a predictor: what ``evaluate`` does to a window's image, nothing
    else (nearest-neighbour resize to the model's ``input_size``, channel replication to its
    input channels, forward pass, denormalisation with the checkpoint's PoseNormalizer, unit
    canonical quaternion).

    ``checkpoint``: a :class:`~eventpose.runs.records.Checkpoint`
    (:func:`eventpose.runs.checkpoint.load_checkpoint`), a ``.pt`` file or a run folder. A model with Monte-Carlo dropout (``bayesian-posenet``) makes one
    deterministic pass unless ``mc_samples`` >= 2: then the mean of that many sampled passes,
    the k-th image this predictor sees sampled with seed ``seed + k``, so a stream's poses do not
    depend on how it was batched.
    """

    def __init__(self, checkpoint, *, device: str = "cpu", mc_samples: int = 0, seed: int = 0) -> None:
        from eventpose.models.inference import has_mc_dropout

        ckpt = checkpoint if isinstance(checkpoint, Checkpoint) else load_checkpoint(checkpoint)
        pipeline = pipeline_from_checkpoint(ckpt, device=device)
        self.path = ckpt.path
        self.model_name = ckpt.model_name
        self.device = torch_device(device)
        self.model = pipeline.model
        self.input_size = pipeline.input_size
        self.channels = pipeline.channels
        self.normalizer = pipeline.normalizer
        self.representation = pipeline.representation
        self.representation_options = pipeline.representation_options
        self.sensor_shape = checkpoint_sensor_shape(ckpt)
        self.window_s = checkpoint_window_s(ckpt)
        self.window_events = checkpoint_window_events(ckpt)
        mc_samples = int(mc_samples or 0)
        if mc_samples:
            if mc_samples < 2:
                raise InputError("Monte-Carlo sampling needs at least 2 samples; 0 is one deterministic pass",
                                 value=mc_samples)
            if not has_mc_dropout(self.model):
                raise InputError(f"{self.model_name} has no Monte-Carlo dropout to sample (bayesian-posenet has)",
                                 path=ckpt.path)
        self.mc_samples = mc_samples
        self.seed = int(seed)
        self.num_predicted = 0

    def predict(self, images: np.ndarray) -> np.ndarray:
        """(B, C, H, W) float32 event images at ``sensor_shape`` (point sets: (B, C, N)) -> (B, 7)
        float64 poses."""
        import torch

        from eventpose.data.datasets import model_input
        from eventpose.data.representations import sample_size
        from eventpose.models import predict_mc
        from eventpose.models.inference import outputs_to_poses

        images = np.asarray(images, dtype=np.float32)
        size = sample_size(self.representation, self.sensor_shape, **self.representation_options)  # (H, W) or (N,)
        if images.ndim != 2 + len(size) or tuple(images.shape[2:]) != size:
            raise ValueError(f"event images of shape (B, C, {', '.join(map(str, size))}) expected, got {images.shape}")
        if len(images) == 0:
            return np.zeros((0, 7))
        with torch.no_grad():
            x = model_input(torch.from_numpy(np.ascontiguousarray(images)), self.input_size, self.channels)
            x = x.to(self.device)
            if self.mc_samples:
                out = torch.cat([predict_mc(self.model, x[i:i + 1], num_samples=self.mc_samples,
                                            seed=self.seed + self.num_predicted + i).pose
                                 for i in range(len(x))])
            else:
                out = self.model(x)
        self.num_predicted += len(images)
        return outputs_to_poses(out.float().cpu().numpy(), self.normalizer)


# ------------------------------------------------------------------------------------ ONNX
def _onnxruntime(path):
    """The ``onnxruntime`` module; MissingExtraError naming ``path`` and the ``onnx`` extra without it."""
    return require_extra("onnxruntime", "onnx", "running an ONNX model", path=path)


def read_onnx_metadata(path: str | os.PathLike) -> dict:
    """The ``eventpose.*`` metadata of an exported file as plain values (keys without the prefix)."""
    ort = _onnxruntime(path)
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(2, "No such file or directory", os.fspath(path))
    try:
        session = ort.InferenceSession(os.fspath(path), providers=["CPUExecutionProvider"])
    except Exception as err:  # onnxruntime raises its own exception types for unreadable files
        raise _session_error(err, path, ort) from None
    return _metadata(session, path)


_OPSET_TOO_NEW = re.compile(r"Opset (\d+) is under development.*?till opset (\d+)", re.S)
_IR_TOO_NEW = re.compile(r"Unsupported model IR version: (\d+), max supported IR version: (\d+)")
_SOURCE_LOCATION = re.compile(r"^\s*\S+\.(?:cc|h|cpp):\d+ [^()]*\(.*?\)\s", re.S)  # "/src/model.cc:256 f(...) "


def _session_error(err: Exception, path, ort) -> InputError:
    """What onnxruntime's failure to load ``path`` means, on one line naming the file: an opset
    or IR version newer than this onnxruntime supports (both numbers), else its own reason
    (without its C++ source location), not only its exception type's name ("Fail")."""
    text = str(err)
    version = getattr(ort, "__version__", "?")
    if match := _OPSET_TOO_NEW.search(text):
        return InputError(f"opset {match[1]} is newer than this onnxruntime {version} supports ({match[2]}): "
                          f"export with --opset {match[2]} or older", path=path)
    if match := _IR_TOO_NEW.search(text):
        return InputError(f"ONNX IR version {match[1]} is newer than this onnxruntime {version} supports "
                          f"({match[2]})", path=path)
    reason = text.rsplit(" failed:", 1)[-1] if " failed:" in text else text
    reason = _SOURCE_LOCATION.sub("", reason, count=1)
    return InputError("not a readable ONNX file", path=path, value=f"onnxruntime: {one_line(ValueError(reason))}")


#: the metadata an export carries that reading it needs, and what each must be
_REQUIRED_METADATA = {
    "model_args": ("an object with the model's name", lambda v: isinstance(v, dict) and isinstance(v.get("name"), str)),
    "representation": ("a representation's name", lambda v: isinstance(v, str)),
    "representation_options": ("an object", lambda v: isinstance(v, dict)),
    "sensor_shape": ("[height, width], positive integers",
                     lambda v: isinstance(v, list) and len(v) == 2
                     and all(isinstance(n, int) and not isinstance(n, bool) and n > 0 for n in v)),
    "channels": ("a positive integer", lambda v: isinstance(v, int) and not isinstance(v, bool) and v > 0),
    "window_s": ("a positive number of seconds", lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)
                 and math.isfinite(v) and v > 0),
}


def _metadata(session, path) -> dict:
    """The ``eventpose.*`` metadata of a loaded export, checked: InputError naming the file and
    the key for a graph that is not an eventpose export (no ``eventpose.format``, other inputs or
    outputs), an export of another format, a value that is not JSON or not what it must be."""
    props = session.get_modelmeta().custom_metadata_map
    inputs = [i.name for i in session.get_inputs()]
    outputs = [o.name for o in session.get_outputs()]
    if "eventpose.format" not in props:
        raise InputError(f"not an eventpose export (no metadata key 'eventpose.format'; the graph's inputs: "
                         f"{', '.join(inputs) or 'none'})", path=path)
    if props["eventpose.format"] != json.dumps(ONNX_FORMAT):
        raise InputError(f"not an eventpose ONNX export of this version: metadata key 'eventpose.format' is not "
                         f"{json.dumps(ONNX_FORMAT)}", path=path, value=props["eventpose.format"])
    if inputs != [INPUT_NAME] or OUTPUT_NAME not in outputs:
        raise InputError(f"not an eventpose export: the graph's inputs are {', '.join(inputs) or 'none'} and its "
                         f"outputs {', '.join(outputs) or 'none'} ({INPUT_NAME} -> {OUTPUT_NAME} expected)", path=path)
    metadata = {}
    for key, value in props.items():
        if key.startswith("eventpose."):
            try:
                metadata[key[len("eventpose."):]] = json.loads(value)
            except ValueError:
                raise InputError(f"metadata key '{key}' is not JSON", path=path, value=value) from None
    for name, (what, ok) in _REQUIRED_METADATA.items():
        if name not in metadata:
            raise InputError(f"no metadata key 'eventpose.{name}' ({what})", path=path)
        if not ok(metadata[name]):
            raise InputError(f"metadata key 'eventpose.{name}' must be {what}", path=path,
                             value=props[f"eventpose.{name}"])
    return metadata


class OnnxPredictor:
    """Poses from event images with ONNX Runtime, for a file written by :func:`export_onnx`.

    Follows the :class:`Predictor` protocol: ``representation``,
    ``representation_options``, ``sensor_shape`` (H, W), ``window_s`` and ``predict(images)``,
    (B, C, H, W) float32 event images at sensor size -> (B, 7) float64 poses with unit
    canonical quaternions. ``threads`` sets ONNX Runtime's intra-op threads (None: its default).
    """

    def __init__(self, path: str | os.PathLike, *, threads: int | None = None, providers: list[str] | None = None) -> None:
        ort = _onnxruntime(path)
        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(2, "No such file or directory", os.fspath(self.path))
        options = ort.SessionOptions()
        if threads is not None:
            options.intra_op_num_threads = int(threads)
            options.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(os.fspath(self.path), options,
                                                providers=providers or ["CPUExecutionProvider"])
        except Exception as err:  # onnxruntime raises its own exception types for unreadable files
            raise _session_error(err, self.path, ort) from None
        self.metadata = _metadata(self.session, self.path)
        self.model = self.metadata["model_args"]["name"]
        self.representation = self.metadata["representation"]
        self.representation_options = dict(self.metadata["representation_options"])
        self.sensor_shape = tuple(int(v) for v in self.metadata["sensor_shape"])
        self.channels = int(self.metadata["channels"])
        self.window_s = float(self.metadata["window_s"])
        events = self.metadata.get("window_events")  # absent from exports of before count windows
        self.window_events = None if events is None else int(events)

    @property
    def input_shape(self) -> tuple[int, ...]:
        """(C, H, W) of one event image, (C, N) of one point set."""
        from eventpose.data.representations import sample_size

        return (self.channels, *sample_size(self.representation, self.sensor_shape, **self.representation_options))

    def predict(self, images: np.ndarray) -> np.ndarray:
        from eventpose.geometry import canonicalize_quaternion, normalize_quaternion

        images = np.ascontiguousarray(images, dtype=np.float32)
        if images.ndim == 3 and len(self.input_shape) == 3:  # (N, H, W) one-channel images
            images = images[:, None]
        if images.shape[1:] != self.input_shape:
            raise ValueError(f"{self.path}: event images of shape {self.input_shape} expected, got {images.shape[1:]}")
        if len(images) == 0:
            return np.zeros((0, 7))
        poses = self.session.run([OUTPUT_NAME], {INPUT_NAME: images})[0].astype(np.float64)
        poses[:, 3:] = canonicalize_quaternion(normalize_quaternion(poses[:, 3:]))
        return poses

    def time_inference(self, *, batch_size: int = 1, repeats: int = 20, warmup: int = 3) -> float:
        """Median milliseconds per ``session.run`` of a (batch_size, C, H, W) all-0.5 input."""
        x = np.full((batch_size, *self.input_shape), 0.5, dtype=np.float32)
        for _ in range(warmup):
            self.session.run([OUTPUT_NAME], {INPUT_NAME: x})
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            self.session.run([OUTPUT_NAME], {INPUT_NAME: x})
            times.append(time.perf_counter() - t0)
        return float(np.median(times) * 1e3)


def load_predictor(path: str | os.PathLike, *, device: str = "cpu", threads: int | None = None,
                   mc_samples: int = 0) -> Predictor:
    """The predictor for ``path``: an exported ``.onnx`` file (ONNX Runtime, ``threads``
    intra-op threads) or a checkpoint / run folder (torch on ``device``; ``threads`` sets
    torch's intra-op threads for the process; ``mc_samples`` as in :class:`TorchPredictor`)."""
    if Path(path).suffix.lower() == ".onnx":
        if mc_samples:
            raise InputError("Monte-Carlo sampling needs the checkpoint, not its ONNX export", path=path)
        if device != "cpu":
            raise InputError(f"an ONNX model runs on the CPU here (device {device!r} asked for)", path=path)
        return OnnxPredictor(path, threads=threads)
    if threads:
        import torch

        torch.set_num_threads(int(threads))
    return TorchPredictor(path, device=device, mc_samples=mc_samples)
