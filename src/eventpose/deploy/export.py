"""ONNX export of a trained checkpoint, checked against eager torch.

The exported graph is the whole pose pipeline after the event image, so a robot needs only ONNX
Runtime and the event images::

    event_images (B, C, H, W) float32   the representation at sensor size (the paper's: C = 1,
                                        180 x 240, values in {0, 0.5, 1}); for a point model
                                        (B, C, N) point sets of the "points" representation
      -> nearest-neighbour resize to the model's input (224 x 224 for PoseNet) and channel
         replication, as training did
      -> the network
      -> positions back in metres (the training split's normalisation), quaternion normalised and
         made canonical (qw >= 0)
    poses (B, 7) float32                [px py pz (m), qx qy qz qw]

The batch axis is dynamic. Dropout is off (eval mode): a Bayesian PoseNet exports its
deterministic pass; Monte-Carlo sampling stays a torch feature. The file carries its own
description in ONNX metadata (``eventpose.*`` keys: the model, representation, sensor size,
window length, normalisation), which :class:`eventpose.deploy.predictors.OnnxPredictor` reads back.

Exporting needs the ``onnx`` extra (onnx, onnxscript: torch's exporter writes with it; onnxruntime
for the check), imported only when used; without it, one
:class:`~eventpose.errors.MissingExtraError` line naming the extra.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from eventpose.atomic import atomic_path, check_output
from eventpose.data.datasets import PoseNormalizer, model_input
from eventpose.data.representations import num_channels, represent, sample_size
from eventpose.data.windows import windows_fixed_count
from eventpose.deploy.predictors import (  # the reading side of the format
    INPUT_NAME,
    ONNX_FORMAT,
    OUTPUT_NAME,
    OnnxPredictor,
)
from eventpose.errors import InputError, require_extra
from eventpose.geometry import canonicalize_quaternion, quaternion_angle_deg
from eventpose.models.inference import outputs_to_poses, time_inference
from eventpose.progress import progress_bar
from eventpose.runs.checkpoint import (
    DEFAULT_WINDOW_S,
    Pipeline,
    checkpoint_sensor_shape,
    checkpoint_window_events,
    checkpoint_window_s,
    load_checkpoint,
    pipeline_from_checkpoint,
)
from eventpose.runs.records import Checkpoint
from eventpose.types import EventArray

__all__ = ["DEFAULT_OPSET", "FORMAT", "MIN_OPSET", "ExportReport",
           "PoseGraph", "describe_checkpoint", "export_onnx", "pose_graph", "sample_event_images",
           "supported_opsets"]

FORMAT = ONNX_FORMAT
DEFAULT_OPSET = 18
#: the oldest opset an export can have: torch's exporter builds the graph from torchlib's opset-18
#: functions and cannot convert it down (asked for less, it keeps 18 and says so only in a log)
MIN_OPSET = 18

# parity between ONNX Runtime and eager torch, on float32 graphs: far below any pose error
POSITION_TOLERANCE_M = 1e-4
ORIENTATION_TOLERANCE_DEG = 0.01


class PoseGraph(nn.Module):
    """A trained model wrapped into the exported pipeline: sensor-size event images -> poses."""

    def __init__(self, model: nn.Module, position_mean, position_std, channels: int) -> None:
        super().__init__()
        self.model = model
        self.input_size = tuple(model.input_size)
        self.channels = int(channels)
        self.register_buffer("position_mean", torch.tensor(position_mean, dtype=torch.float32))
        self.register_buffer("position_std", torch.tensor(position_std, dtype=torch.float32))
        self.register_buffer("identity", torch.tensor([0.0, 0.0, 0.0, 1.0]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() == 4 and tuple(x.shape[-2:]) != self.input_size:  # point sets (B, C, N) pass as they are
            x = F.interpolate(x, size=self.input_size, mode="nearest")
        if x.shape[1] != self.channels:
            x = x.expand(-1, self.channels, -1, -1)
        y = self.model(x).float()
        position = y[:, :3] * self.position_std + self.position_mean
        q = y[:, 3:]
        norm = torch.linalg.vector_norm(q, dim=1, keepdim=True)
        q = torch.where(norm > 0, q / norm.clamp_min(1e-12), self.identity)  # zero output: no rotation
        q = canonicalize_quaternion(q)
        return torch.cat([position, q], dim=1)


@dataclass
class ExportReport:
    """What :func:`export_onnx` wrote and how well ONNX Runtime agrees with eager torch."""

    path: str
    model: str
    input_shape: tuple[int, ...]  # (C, H, W) of one event image, (C, N) of one point set
    opset: int
    size_bytes: int
    export_s: float
    checked: bool
    check_samples: int = 0
    max_position_diff_m: float | None = None
    max_orientation_diff_deg: float | None = None
    torch_ms: float | None = None  # batch-1 latency, eager torch (this process's threads)
    onnxruntime_ms: float | None = None  # batch-1 latency, ONNX Runtime

    def to_dict(self) -> dict:
        return asdict(self)


def describe_checkpoint(ckpt: Checkpoint, pipeline: Pipeline | None = None) -> dict:
    """The facts an exported graph carries about its pipeline (all JSON-serialisable);
    ``pipeline``: the checkpoint's (:func:`~eventpose.runs.checkpoint.pipeline_from_checkpoint`),
    rebuilt here when not given."""

    pipeline = pipeline_from_checkpoint(ckpt) if pipeline is None else pipeline
    height, width = checkpoint_sensor_shape(ckpt)
    return {
        "format": FORMAT,
        "model_args": dict(ckpt.model_args),
        "representation": pipeline.representation,
        "representation_options": dict(pipeline.representation_options),
        "sensor_shape": [height, width],
        "channels": num_channels(pipeline.representation, **pipeline.representation_options),
        "model_channels": pipeline.channels,
        "window_s": checkpoint_window_s(ckpt),
        "window_events": checkpoint_window_events(ckpt),
        "normalizer": dict(ckpt.normalizer),
        "epoch": ckpt.epoch,
        "sequences": [e.name for e in ckpt.sequences],
        "split": pipeline.config.split,
    }


def pose_graph(ckpt: Checkpoint) -> tuple[PoseGraph, dict]:
    """The checkpoint's model wrapped into the exported pipeline, in eval mode, and its description."""
    pipeline = pipeline_from_checkpoint(ckpt)
    info = describe_checkpoint(ckpt, pipeline)
    norm = pipeline.normalizer
    graph = PoseGraph(pipeline.model, norm.position_mean, norm.position_std, pipeline.channels).eval()
    return graph, info


def sample_event_images(info: dict, count: int, *, seed: int = 0, events_per_image: int = 2000) -> np.ndarray:
    """``count`` event images (count, C, H, W) float32 of the graph's representation, made from
    random events (uniform pixels, random polarity): real inputs, not random pixel values."""

    rng = np.random.default_rng(seed)
    height, width = info["sensor_shape"]
    n = count * events_per_image
    events = EventArray(
        t=np.sort(rng.uniform(0.0, count * DEFAULT_WINDOW_S, n)),
        x=rng.integers(0, width, n).astype(np.uint16),
        y=rng.integers(0, height, n).astype(np.uint16),
        p=rng.choice(np.array([-1, 1], dtype=np.int8), n),
    )
    windows = windows_fixed_count(events.t, events_per_image)
    return represent(info["representation"], events, windows, (height, width),
                     **info["representation_options"]).astype(np.float32, copy=False)


@contextlib.contextmanager
def _quiet_exporter():
    """torch.onnx's dynamo exporter talks a lot (deprecation warnings, torchvision notices)."""
    loggers = [logging.getLogger(name) for name in ("torch.onnx", "torch._dynamo", "torch.export", "torch._export")]
    levels = [lg.level for lg in loggers]
    try:
        for lg in loggers:
            lg.setLevel(logging.ERROR)
        with warnings.catch_warnings(), contextlib.redirect_stdout(open(os.devnull, "w")) as devnull:
            warnings.simplefilter("ignore")
            try:
                yield
            finally:
                devnull.close()
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


def _require_exporter(*, check: bool = False):
    """The ``onnx`` module, once onnxscript (which torch's exporter imports) and, with ``check``,
    onnxruntime are known to import; MissingExtraError naming the ``onnx`` extra else."""
    onnx = require_extra("onnx", "onnx", "ONNX export")
    require_extra("onnxscript", "onnx", "ONNX export")
    if check:
        require_extra("onnxruntime", "onnx", "checking an ONNX export against torch")
    return onnx


def supported_opsets() -> range:
    """The ONNX opsets :func:`export_onnx` writes: :data:`MIN_OPSET` up to the newest the installed
    onnx knows (torch's exporter converts its opset-18 graph up with onnx's version converter)."""
    onnx = require_extra("onnx", "onnx", "ONNX export")
    return range(MIN_OPSET, int(onnx.defs.onnx_opset_version()) + 1)


def _check_opset(opset) -> int:
    """``opset`` as an int; InputError naming the supported range when the exporter cannot write it."""
    onnx = require_extra("onnx", "onnx", "ONNX export")
    opsets = supported_opsets()
    if isinstance(opset, bool) or not isinstance(opset, (int, np.integer)) or int(opset) not in opsets:
        raise InputError(f"the ONNX opset must be {opsets.start} to {opsets.stop - 1}: torch's exporter writes "
                         f"opset {opsets.start} graphs and converts them up to the newest this onnx "
                         f"{onnx.__version__} knows", value=opset)
    return int(opset)


def _exported_opset(proto) -> int | None:
    """The default-domain (ai.onnx) opset a model proto imports."""
    return next((int(o.version) for o in proto.opset_import if o.domain in ("", "ai.onnx")), None)


def export_onnx(
    checkpoint: str | os.PathLike | dict,
    path: str | os.PathLike,
    *,
    opset: int = DEFAULT_OPSET,
    check: bool = True,
    check_samples: int = 8,
    seed: int = 0,
    progress: bool = False,
    force: bool = False,
) -> ExportReport:
    """Export ``checkpoint`` (a file, a run folder or a loaded :class:`~eventpose.runs.records.Checkpoint`) to the ONNX file ``path``.

    The file is written atomically, with the pipeline's description in its metadata. With
    ``check`` (the default), ONNX Runtime runs ``check_samples`` event images at batch sizes 1
    and ``check_samples`` and its poses are compared with eager torch's; a difference over
    POSITION_TOLERANCE_M or ORIENTATION_TOLERANCE_DEG raises RuntimeError and leaves no file.
    ``opset`` must be one of :func:`supported_opsets` (InputError before anything is read, else);
    a graph the converter leaves at another opset is an InputError too, and writes nothing. An
    existing file at ``path`` is an InputError unless ``force`` (checked before anything is read).
    """
    check_output(path, force=force, kind="file")
    onnx = _require_exporter(check=check)
    opset = _check_opset(opset)
    ckpt = checkpoint if isinstance(checkpoint, Checkpoint) else load_checkpoint(checkpoint)
    path = Path(path)
    steps = ["trace and convert", "write", "check against torch"] if check else ["trace and convert", "write"]
    bar = progress_bar(len(steps), unit="step", desc="export", enabled=progress)

    def step_done(name: str) -> None:
        if bar is not None:
            bar.set_postfix_str(name)
            bar.update(1)

    t0 = time.perf_counter()
    graph, info = pose_graph(ckpt)
    example = torch.from_numpy(sample_event_images(info, 2, seed=seed))
    with _quiet_exporter(), torch.no_grad():
        program = torch.onnx.export(
            graph, (example,), dynamo=True, opset_version=opset, input_names=[INPUT_NAME],
            output_names=[OUTPUT_NAME], dynamic_shapes=({0: torch.export.Dim("batch")},), verbose=False,
        )
    step_done("trace and convert")
    proto = program.model_proto
    if _exported_opset(proto) != opset:
        raise InputError(f"the exporter could not convert the graph to ONNX opset {opset} (it is opset "
                         f"{_exported_opset(proto)}): try another opset", value=opset)
    meta = {"eventpose." + key: json.dumps(value) for key, value in info.items()}
    import eventpose

    meta["eventpose.version"] = json.dumps(eventpose.__version__)
    onnx.helper.set_model_props(proto, meta)

    # (C, H, W) of an event image, (C, N) of a point set
    input_shape = (info["channels"], *sample_size(info["representation"], info["sensor_shape"],
                                                  **info["representation_options"]))
    proto.doc_string = (f"eventpose {info['model_args']['name']}: {INPUT_NAME} (batch, "
                        f"{', '.join(map(str, input_shape))}) -> {OUTPUT_NAME} (batch, 7) [px py pz (m), qx qy qz qw]")
    with atomic_path(path) as tmp:
        onnx.save_model(proto, os.fspath(tmp))
        export_s = time.perf_counter() - t0
        step_done("write")
        report = ExportReport(str(path), info["model_args"]["name"], input_shape, opset, Path(tmp).stat().st_size,
                              export_s, check)
        if check:
            _check_parity(graph, ckpt, info, tmp, check_samples, seed, report)
            step_done("check against torch")
    if bar is not None:
        bar.close()
    return report


def _check_parity(graph: PoseGraph, ckpt: dict, info: dict, onnx_path, samples: int, seed: int,
                  report: ExportReport) -> None:
    """Fill the parity fields of ``report``; RuntimeError if ONNX Runtime and torch disagree."""

    images = sample_event_images(info, samples, seed=seed + 1)
    # eager torch the way evaluation runs it (float64 denormalisation, numpy canonicalisation)
    with torch.no_grad():
        x = model_input(torch.from_numpy(images), graph.input_size, graph.channels)
        expected = outputs_to_poses(graph.model(x).float().numpy(), PoseNormalizer.from_dict(info["normalizer"]))
    predictor = OnnxPredictor(onnx_path, threads=1)
    got = np.concatenate([predictor.predict(images[:1]), predictor.predict(images[1:]) if samples > 1
                          else np.zeros((0, 7))])
    pos = float(np.max(np.linalg.norm(got[:, :3] - expected[:, :3], axis=1)))
    ori = float(np.max(quaternion_angle_deg(got[:, 3:], expected[:, 3:])))
    report.check_samples = samples
    report.max_position_diff_m = pos
    report.max_orientation_diff_deg = ori
    report.torch_ms = time_inference(graph, tuple(images.shape[1:]), repeats=10, warmup=2)
    report.onnxruntime_ms = predictor.time_inference(repeats=10, warmup=2)
    if not (pos <= POSITION_TOLERANCE_M and ori <= ORIENTATION_TOLERANCE_DEG):
        raise RuntimeError(f"ONNX Runtime disagrees with torch on {samples} event images: position "
                           f"{pos:.3g} m (tolerance {POSITION_TOLERANCE_M:g}), orientation {ori:.3g} deg "
                           f"(tolerance {ORIENTATION_TOLERANCE_DEG:g}); nothing was written")
