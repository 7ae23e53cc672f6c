"""Benchmark: the streaming relocalizer, end to end from an events.txt, torch and ONNX Runtime.

A simulated recording (shapes / 6dof, DAVIS240C, ``duration_s`` seconds) is written as an
events.txt; a model (untrained weights: speed does not depend on them) is saved as a checkpoint
and exported to ONNX. For each backend the relocalizer runs what ``eventpose relocalize`` runs,
in this process: :func:`eventpose.io.iter_event_chunks` reads and validates the file in
blocks, :class:`~eventpose.deploy.stream.Relocalizer` closes 5 ms windows (the dataset's 200 Hz) and
predicts them in batches of 16, one intra-op thread. The figure is windows per second, with the
real-time factor (seconds of events per wall second) in the note.

Baseline, in the same run with the same predictor: the batch path, ``read_events`` of the whole
file, ``windows_fixed_duration`` + ``represent`` over all of it, then ``predict`` in batches of
16: what a user without the streaming relocalizer would write. The ONNX Runtime row also
compares with the torch relocalizer. Medians of ``repeats`` runs.

    python -m benchmarks --only stream
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

from benchmarks.common import Row, load_average

WINDOW_S = 0.005
BATCH = 16


def _predictor(kind: str, name: str, folder: Path):
    """A predictor for model ``name`` with seeded, untrained weights: torch or ONNX Runtime."""
    import dataclasses

    import torch

    from benchmarks.bench_models import _bench_checkpoint, _seeded_model
    from eventpose.deploy.export import export_onnx
    from eventpose.deploy.predictors import OnnxPredictor, TorchPredictor
    from eventpose.runs.checkpoint import save_checkpoint
    from eventpose.runs.records import SequenceEntry

    ckpt = dataclasses.replace(_bench_checkpoint(_seeded_model(name)),
                               sequences=(SequenceEntry("bench", width=240, height=180, window_s=WINDOW_S),))
    if kind == "torch":
        torch.set_num_threads(1)
        path = save_checkpoint(ckpt, folder / f"{name}.pt")
        return TorchPredictor(path)
    path = folder / f"{name}.onnx"
    if not path.exists():
        export_onnx(ckpt, path, check=False)
    return OnnxPredictor(path, threads=1)


def _stream_once(predictor, events_txt: Path) -> tuple[float, int, float]:
    """(wall s, windows, seconds of events) of one relocalization of ``events_txt``."""
    from eventpose.deploy.stream import Relocalizer, relocalize_chunks
    from eventpose.io.sources import iter_event_chunks

    relocalizer = Relocalizer(predictor, window_s=WINDOW_S, batch_size=BATCH)
    t0 = time.perf_counter()
    num = 0
    for poses in relocalize_chunks(relocalizer, iter_event_chunks(events_txt, sensor_size=(240, 180))):
        num += len(poses.t)
    return time.perf_counter() - t0, num, relocalizer.duration_s


def _batch_once(predictor, events_txt: Path) -> tuple[float, int]:
    """(wall s, windows) of the batch path over the whole file."""
    import numpy as np

    from eventpose.data.representations import represent
    from eventpose.data.windows import windows_fixed_duration
    from eventpose.io import read_events

    t0 = time.perf_counter()
    events, (width, height) = read_events(events_txt)
    windows = windows_fixed_duration(events.t, WINDOW_S)
    for start in range(0, len(windows), BATCH):
        part = windows.take(np.arange(start, min(start + BATCH, len(windows))))
        predictor.predict(represent(predictor.representation, events, part, (height, width),
                                    **predictor.representation_options))
    return time.perf_counter() - t0, len(windows)


def bench_stream(duration_s: float = 4.0, repeats: int = 3,
                 cases: tuple[tuple[str, str], ...] = (("splstm-compact", "torch"), ("splstm-compact", "onnx"),
                                                        ("posenet", "onnx"))) -> list[Row]:
    """Rows for each (model, backend) in ``cases``; see the module doc."""
    import torch

    from eventpose.io import write_sequence
    from eventpose.simulate import simulate_sequence

    threads_before = torch.get_num_threads()
    rows: list[Row] = []
    streamed: dict[str, float] = {}
    try:
        with tempfile.TemporaryDirectory(prefix="eventpose-bench-stream-") as tmp:
            folder = Path(tmp)
            seq = simulate_sequence("shapes", "6dof", duration_s, seed=0)
            write_sequence(folder / "seq", seq)
            events_txt = folder / "seq" / "events.txt"
            size_mb = events_txt.stat().st_size / 2**20
            for name, kind in cases:
                predictor = _predictor(kind, name, folder)
                load = load_average()
                _stream_once(predictor, events_txt)  # warm up (page cache, first forward)
                runs = [_stream_once(predictor, events_txt) for _ in range(repeats)]
                batch = [_batch_once(predictor, events_txt) for _ in range(repeats)]
                wall = statistics.median(r[0] for r in runs)
                windows, seconds = runs[0][1], runs[0][2]
                rate = windows / wall
                batch_rate = batch[0][1] / statistics.median(b[0] for b in batch)
                backend = "torch" if kind == "torch" else "ONNX Runtime"
                note = (f"{windows} windows of 5 ms from {len(seq.events)} events ({size_mb:.0f} MiB events.txt, "
                        f"{duration_s:g} s simulated shapes/6dof); real-time factor {seconds / wall:.2f}; "
                        f"{1e3 * wall / windows:.2f} ms per window; median of {repeats}; "
                        f"{'load n/a' if load is None else f'load {load:.2f}'}")
                rows.append(Row(f"relocalize {name}, {backend}, 1 thread, events.txt", rate, "windows/s", batch_rate,
                                "the batch path (read all, window all, predict), same predictor", note=note))
                streamed[f"{name}/{kind}"] = rate
                if kind == "onnx" and f"{name}/torch" in streamed:
                    rows.append(Row(f"relocalize {name}, ONNX Runtime vs torch", rate, "windows/s",
                                    streamed[f"{name}/torch"], "the torch relocalizer, same run",
                                    note="ratio > 1: ONNX Runtime relocalizes faster"))
    finally:
        torch.set_num_threads(threads_before)
    return rows
