"""Benchmark: inference and training speed of every registered model, eager torch on the CPU.

Inference: milliseconds per pose at batch 1 and batched (8), each at 1 and 2 torch intra-op
threads (``torch.set_num_threads``), eval mode under ``torch.inference_mode``, on an input of the
model's own ``input_size`` with event-image values (0 / 0.5 / 1), or for a point model
(``pep-compact``, ``pep-tiny``: input_size (N,)) N random points in the representation's ranges. ``bayesian-posenet`` is also
timed with Monte-Carlo dropout (``predict_mc``, ``mc_samples`` passes, the deterministic prefix
run once), which is how it predicts. The paper reports about 5 ms per image for SP-LSTM on a
Tesla P100; that figure is quoted, not measured here, and each batch-1 row says where the model
stands against it and how many poses per second one core sustains.

On a shared 2-core machine two threads can be far slower than one: when the other core is busy,
torch's intra-op threads wait on each other at every op (we have seen 462 ms instead of 3 ms per
image). Both are measured, one after the other, and each row notes the load average.

FLOPs: one forward pass at batch 1 under ``torch.utils.flop_counter.FlopCounterMode`` (2 FLOPs
per multiply-add, the usual convention; ops it has no formula for, such as the point models'
k-nearest-neighbour sort and gathers, are not counted), in each model's first row.

Training: images per second of a full step (forward, the paper's loss, backward, AdamW step) at
a model-sized batch (32 for the compact models, 8 for PoseNet, 2 for VGG16), against the
forward pass alone at the same batch (train mode, no gradient) measured in the same run.

ONNX Runtime: each model goes through ``eventpose.deploy.export.export_onnx`` (the exported pipeline:
the network plus the denormalisation and quaternion normalisation after it; its input is given at
the model's own size, so no resize is timed) and ``OnnxPredictor`` sessions with 1 and 2 intra-op
threads are timed at batch 1 and batched, against eager torch at the same threads and batch,
measured in the same run. Each row notes the parity check of the export (max position and
orientation difference from eager torch on event images). Needs the ``onnx`` extra; without it
the rows say so.

    python -m benchmarks --only models
"""

from __future__ import annotations

import numpy as np
import torch

from benchmarks.common import Row, busy_core, load_average, time_call
from eventpose.models import count_parameters, create_model, list_models, predict_mc
from eventpose.runs.records import Checkpoint, SequenceEntry

#: the paper's SP-LSTM inference time per image on a Tesla P100 (ms), quoted
PAPER_MS_PER_IMAGE = 5.0
BATCHED = 8
#: training batch per model (default for the others: 32)
TRAIN_BATCH = {"splstm-vgg16": 2, "posenet": 8, "bayesian-posenet": 8}
THREADS = (1, 2)



def _seeded_model(name: str):
    """``name`` built with seed 0 inside a forked RNG, so runs are comparable and the global RNG is untouched."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        return create_model(name)

def forward_flops(model: torch.nn.Module) -> float:
    """FLOPs of one forward pass of ``model`` at batch 1 in eval mode (2 per multiply-add; the ops
    torch's flop counter knows: convolutions, matrix products, attention)."""
    from torch.utils.flop_counter import FlopCounterMode

    was_training = model.training
    model.eval()
    try:
        with torch.inference_mode(), FlopCounterMode(display=False) as counter:
            model(_input(model, 1))
    finally:
        model.train(was_training)
    return float(counter.get_total_flops())


def event_image_batch(batch: int, channels: int, size: tuple[int, int], seed: int = 0) -> torch.Tensor:
    """(batch, channels, *size) float32 with values in {0, 0.5, 1}, mostly 0.5 like an event image."""
    rng = np.random.default_rng(seed)
    codes = rng.choice(np.array([0, 1, 2], dtype=np.uint8), size=(batch, 1, *size), p=[0.05, 0.9, 0.05])
    return torch.from_numpy(codes.astype(np.float32) * 0.5).expand(-1, channels, -1, -1).contiguous()


def point_batch(batch: int, channels: int, num_points: int, seed: int = 0) -> torch.Tensor:
    """(batch, channels, num_points) float32 like the "points" representation: x, y uniform in
    [0, 1), t sorted in [0, 1], polarity -1 or +1."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.0, 1.0, size=(batch, channels, num_points)).astype(np.float32)
    x[:, 2] = np.sort(x[:, 2], axis=1)
    if channels > 3:
        x[:, 3] = np.where(x[:, 3] < 0.5, -1.0, 1.0)
    return torch.from_numpy(x)


def _input(model: torch.nn.Module, batch: int) -> torch.Tensor:
    channels = int(model.model_args.get("in_channels", 1))
    if len(model.input_size) == 1:  # a point model: (B, C, N) point sets
        return point_batch(batch, channels, int(model.input_size[0]))
    return event_image_batch(batch, channels, tuple(model.input_size))


def inference_ms(model: torch.nn.Module, batch: int, *, repeats: int, warmup: int = 2, mc_samples: int = 0):
    """Timing of one eval-mode forward (or one MC prediction) of a batch."""
    model.eval()
    x = _input(model, batch)
    if mc_samples:
        return time_call(lambda: predict_mc(model, x, num_samples=mc_samples), repeats=repeats, warmup=warmup)

    def forward():
        with torch.inference_mode():
            model(x)

    return time_call(forward, repeats=repeats, warmup=warmup)


def training_rates(model: torch.nn.Module, batch: int, *, steps: int, warmup: int = 1):
    """(step timing, forward-only timing) at ``batch`` in train mode."""
    from eventpose.training.losses import build_loss

    model.train()
    x = _input(model, batch)
    y = torch.zeros(batch, 7)
    y[:, 6] = 1.0
    loss_fn = build_loss("paper")
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4)

    model_loss = getattr(model, "training_loss", None)  # a model with its own loss (retrieval-compact)

    def step():
        loss = model_loss(x, y, loss_fn) if model_loss is not None else loss_fn(model(x), y)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    def forward():
        with torch.no_grad():
            model(x)

    step_timing = time_call(step, repeats=steps, warmup=warmup)
    forward_timing = time_call(forward, repeats=steps, warmup=1)
    return step_timing, forward_timing


def _bench_checkpoint(model: torch.nn.Module) -> Checkpoint:
    """A checkpoint for an untrained ``model`` (speed does not depend on the weights) whose
    'sensor' is the model's own input size, so the exported graph resizes nothing (a point model:
    the "points" representation of its N points, on a 240 x 180 sensor)."""
    from eventpose.config import TrainConfig
    from eventpose.data.datasets import PoseNormalizer

    config = TrainConfig()
    if len(model.input_size) == 1:  # a point model reads the "points" representation at any sensor size
        height, width = 180, 240
        config.data.representation = "points"
        config.data.representation_options = {"num_points": int(model.input_size[0])}
    else:
        height, width = model.input_size
    return Checkpoint(model_args=model.model_args, model_state=model.state_dict(), config=config,
                      normalizer=PoseNormalizer.identity().to_dict(),
                      sequences=(SequenceEntry("bench", width=int(width), height=int(height)),))


def onnx_rows(name: str, model: torch.nn.Module, eager_ms: dict[tuple[int, int], float], *, threads: tuple[int, ...],
              batched: int, repeats: int) -> list[Row]:
    """ONNX Runtime rows for ``model`` against ``eager_ms[(threads, batch)]`` (eager torch, same run)."""
    import tempfile

    from eventpose.deploy.export import export_onnx
    from eventpose.deploy.predictors import OnnxPredictor

    try:
        import onnxruntime  # noqa: F401
        import onnxscript  # noqa: F401
    except ImportError as err:
        return [Row(f"{name} inference, ONNX Runtime", None, "ms/pose", None, "n/a",
                    note=f"not run: pip install 'eventpose[onnx]' ({err})")]
    rows: list[Row] = []
    with tempfile.TemporaryDirectory(prefix="eventpose-bench-onnx-") as tmp:
        path = f"{tmp}/{name}.onnx"
        report = export_onnx(_bench_checkpoint(model), path, check=True, check_samples=2)
        parity = (f"export parity: {report.max_position_diff_m:.1g} m, {report.max_orientation_diff_deg:.1g} deg; "
                  f"{report.size_bytes / 2**20:.0f} MiB, exported in {report.export_s:.0f} s")
        for n in threads:
            predictor = OnnxPredictor(path, threads=n)
            load = load_average()
            for batch in (1, batched):
                ms = predictor.time_inference(batch_size=batch, repeats=repeats, warmup=2) / batch
                base = eager_ms[(n, batch)]
                rows.append(Row(f"{name} inference, ONNX Runtime, batch {batch}, {n} thread{'s' if n > 1 else ''}",
                                ms, "ms/pose", base, f"eager torch, batch {batch}, {n} thread(s), same run",
                                note=f"{1e3 / ms:.0f} poses/s; ratio < 1: ONNX Runtime is faster; {parity}; "
                                     f"{_load(load)}"))
            del predictor
    return rows


def _load(load: float | None) -> str:
    return "load n/a" if load is None else f"load {load:.2f}"


def bench_models(models: tuple[str, ...] | None = None, *, repeats: int = 10, train_steps: int = 3,
                 threads: tuple[int, ...] = THREADS, batched: int = BATCHED, mc_samples: int = 40,
                 train_batch: dict[str, int] | None = None, training: bool = True, onnx: bool = True) -> list[Row]:
    """Rows for each model in ``models`` (default: all registered); see the module doc."""
    models = tuple(models or list_models())
    train_batch = {**TRAIN_BATCH, **(train_batch or {})}
    threads_before = torch.get_num_threads()
    rows: list[Row] = []
    try:
        for name in models:
            model = _seeded_model(name)
            params = count_parameters(model)
            size = "x".join(map(str, model.input_size))
            flops = forward_flops(model)
            big = params > 20_000_000
            reps = max(1, repeats // 3) if big else repeats
            per_pose: dict[tuple[int, int], float] = {}
            for n in threads:
                torch.set_num_threads(n)
                load = load_average()
                for batch in (1, batched):
                    timing = inference_ms(model, batch, repeats=reps)
                    ms = timing.median_s * 1e3 / batch
                    per_pose[(n, batch)] = ms
                    what = f"{name} inference, batch {batch}, {n} thread{'s' if n > 1 else ''}"
                    note = f"{params / 1e6:.1f} M parameters, input {size}; {timing.spread()} per batch; {_load(load)}"
                    if batch == 1 and n == threads[0]:
                        stand = ms / PAPER_MS_PER_IMAGE
                        note += (f"; {flops / 1e9:.3g} GFLOPs per pose; {1e3 / ms:.0f} poses/s on {n} core{'s' if n > 1 else ''}; "
                                 f"{'slower' if stand > 1 else 'faster'} than the paper's P100 figure (x{stand:.2f})")
                        rows.append(Row(what, ms, "ms/pose", PAPER_MS_PER_IMAGE,
                                        "paper: SP-LSTM on a Tesla P100, quoted, not measured", note=note))
                    elif batch == 1:
                        note += f"; {1e3 / ms:.0f} poses/s; ratio < 1: faster than {threads[0]} thread"
                        rows.append(Row(what, ms, "ms/pose", per_pose[(threads[0], 1)],
                                        f"batch 1, {threads[0]} thread", note=note))
                    else:
                        note += f"; {1e3 / ms:.0f} poses/s; ratio < 1: batching pays"
                        rows.append(Row(what, ms, "ms/pose", per_pose[(n, 1)], f"batch 1, {n} thread(s)",
                                        note=note))
                if name == "bayesian-posenet" and mc_samples:
                    timing = inference_ms(model, 1, repeats=max(1, reps // 2), warmup=1, mc_samples=mc_samples)
                    ms = timing.median_s * 1e3
                    rows.append(Row(f"{name} inference with {mc_samples} MC samples, batch 1, {n} thread(s)", ms,
                                    "ms/pose", per_pose[(n, 1)], "one deterministic pass, batch 1",
                                    note=f"predict_mc (prefix once, suffix sampled); {timing.spread()}; "
                                         f"{1e3 / ms:.1f} poses/s"))
            if onnx:
                rows.extend(onnx_rows(name, model, per_pose, threads=threads, batched=batched, repeats=reps))
            if training:
                batch = train_batch.get(name, 32)
                for n in threads:
                    torch.set_num_threads(n)
                    load = load_average()
                    step, forward = training_rates(model, batch, steps=train_steps)
                    rate, forward_rate = batch / step.median_s, batch / forward.median_s
                    rows.append(Row(f"{name} training, batch {batch}, {n} thread{'s' if n > 1 else ''}", rate,
                                    "images/s", forward_rate, "forward pass alone, same batch, train mode",
                                    note=f"AdamW step, the paper's loss; {step.spread()} per step; {_load(load)}"))
            del model
    finally:
        torch.set_num_threads(threads_before)
    return rows


def bench_contention(models: tuple[str, ...] | None = None, *, repeats: int = 10) -> list[Row]:
    """Batch-1 inference of each model with 1 and 2 threads while another process keeps one core
    busy (:func:`benchmarks.common.busy_core`), against 1 thread on the quiet machine, all in
    this run: how torch's intra-op threads behave on a shared 2-core machine."""
    models = tuple(models or list_models())
    threads_before = torch.get_num_threads()
    rows: list[Row] = []
    try:
        for name in models:
            model = _seeded_model(name)
            reps = max(1, repeats // 3) if count_parameters(model) > 20_000_000 else repeats
            torch.set_num_threads(1)
            quiet_load = load_average()
            quiet = inference_ms(model, 1, repeats=reps).median_s * 1e3
            busy = {}
            with busy_core():
                for n in (1, 2):
                    torch.set_num_threads(n)
                    busy[n] = inference_ms(model, 1, repeats=reps)
            one, two = busy[1].median_s * 1e3, busy[2].median_s * 1e3
            rows.append(Row(f"{name} inference, batch 1, 1 thread, other core busy", one, "ms/pose", quiet,
                            "1 thread, quiet machine", note=f"{busy[1].spread()}; {_load(quiet_load)} before the "
                            "spinning process started"))
            rows.append(Row(f"{name} inference, batch 1, 2 threads, other core busy", two, "ms/pose", one,
                            "1 thread, other core busy", note=f"{busy[2].spread()}; ratio > 1: 2 threads are slower "
                            "than 1 (the second waits for the busy core at every op)"))
            del model
    finally:
        torch.set_num_threads(threads_before)
    return rows
