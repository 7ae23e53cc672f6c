"""Benchmark: how fast shards are prepared (1 process against ``processes``, same run), and what
reading a batch costs from a shard, from the events, and from augmented events.

A simulated sequence (``shapes`` under rotation, ``duration_s`` seconds, 200 Hz ground truth,
240 x 180) is read once (the event cache memory-maps its columns), then its shards are prepared
into fresh folders by :func:`eventpose.data.shards.prepare_shards` with 1 process and with
``processes``: windows/s and MB/s of shard written (the file's bytes over the wall time, the
atomic rename included). The reading rows time :meth:`EventWindowDataset.images` on shuffled
batches of ``batch_size`` windows at the sensor's size: from the shard (memory-mapped, warm page
cache), formed from the events, and formed from augmented events (what an augmented training
reads, since its windows cannot be prepared).

    python -m benchmarks.bench_shards [--quick] [--processes 2] [--representation polarity voxel]

It prints the rows (BENCHMARKS.md's columns); it is not part of ``python -m benchmarks``'s
default run and writes no section itself.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import Row, finish_rows, format_rows, load_average


def _prepare_rate(items, spec, folder: Path, jobs: int) -> tuple[float, float, float]:
    """(windows/s, MB/s, seconds) of preparing the shards of ``items`` into the empty ``folder``."""
    from eventpose.data.shards import prepare_shards

    t0 = time.perf_counter()
    paths = prepare_shards(items, spec, shards_dir=folder, jobs=jobs)
    seconds = time.perf_counter() - t0
    num = sum(len(w) for _, w in items)
    size = sum(os.path.getsize(p) for p in paths)
    return num / seconds, size / seconds / 1e6, seconds


def _read_rate(dataset, batch_size: int, augmented: bool, repeats: int = 3) -> float:
    """Images/s of :meth:`images` over shuffled batches of the whole dataset (best of ``repeats``)."""
    rng = np.random.default_rng(0)
    best = 0.0
    for _ in range(repeats):
        order = rng.permutation(len(dataset))
        t0 = time.perf_counter()
        for start in range(0, len(order), batch_size):
            dataset.images(order[start:start + batch_size], rng if augmented else None)
        best = max(best, len(order) / (time.perf_counter() - t0))
    return best


def bench_shards(duration_s: float = 10.0, processes: int = 2, representations: tuple[str, ...] = ("polarity",),
                 batch_size: int = 32) -> list[Row]:
    """The rows, per representation: preparation with 1 process and with ``processes``; batch
    reading from the shard, from the events, and from augmented events."""
    from eventpose.io import read_sequence
    from eventpose.simulate import write_simulated_sequence

    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-shards-") as tmp:
        folder = write_simulated_sequence(Path(tmp) / "seq", "shapes", "rotation", duration_s, seed=0)
        read_sequence(folder, cache_dir=Path(tmp) / "cache")
        seq = read_sequence(folder, cache_dir=Path(tmp) / "cache")  # the columns memory-mapped, as a training reads them
        for representation in representations:
            rows += _representation_rows(seq, representation, Path(tmp) / representation, duration_s, processes,
                                         batch_size)
    return rows


def _representation_rows(seq, representation: str, tmp: Path, duration_s: float, processes: int,
                         batch_size: int) -> list[Row]:
    from eventpose.data.augment import Augmentation
    from eventpose.data.datasets import EventWindowDataset
    from eventpose.data.shards import ShardSpec
    from eventpose.data.windows import sequence_windows

    windows = sequence_windows(seq)
    spec = ShardSpec(representation)
    items = [(seq, windows)]
    load = load_average()
    one = _prepare_rate(items, spec, tmp / "one", 1)
    many = _prepare_rate(items, spec, tmp / "many", processes)
    [shard] = list((tmp / "one").glob("*.npy"))
    kw = dict(representation=representation, max_cache_bytes=0)
    from_shard = _read_rate(EventWindowDataset(seq, windows, shard=shard, **kw), batch_size, False)
    from_events = _read_rate(EventWindowDataset(seq, windows, **kw), batch_size, False)
    augmentation = Augmentation(fraction_min=0.5, drop_max=0.2, noise_events=50)
    augmented = _read_rate(EventWindowDataset(seq, windows, augmentation=augmentation, **kw), batch_size, True)
    row_mb = os.path.getsize(shard) / len(windows) / 1e6
    what = (f"{representation}, {len(windows)} windows of {seq.width} x {seq.height} ({row_mb:.3g} MB each in the "
            f"shard), {len(seq.events) / 1e6:.2f} M events, {duration_s:g} s simulated")
    note = f"{what}; load average {load:.2f} before" if load is not None else what
    return [
        Row(f"shards, prepare {representation}, 1 process", one[0], "windows/s",
            note=f"{note}; {one[1]:.1f} MB/s, {one[2]:.2f} s"),
        Row(f"shards, prepare {representation}, {processes} processes", many[0], "windows/s", one[0], "1 process",
            note=f"{note}; {many[1]:.1f} MB/s, {many[2]:.2f} s"),
        Row(f"read a {representation} batch, from the shard (memory-mapped)", from_shard, "images/s", from_events,
            "formed from events", note=f"batches of {batch_size}, shuffled, native size; {note}"),
        Row(f"read a {representation} batch, formed from the events", from_events, "images/s",
            note=f"batches of {batch_size}, shuffled, native size; {note}"),
        Row(f"read a {representation} batch, formed from augmented events", augmented, "images/s", from_events,
            "formed from events", note=f"what an augmented training reads (no shard can hold it): fraction_min 0.5, "
                                       f"drop_max 0.2, noise_events 50; batches of {batch_size}; {note}"),
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_shards", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a short sequence: seconds, to check it runs")
    parser.add_argument("--processes", type=int, default=2)
    parser.add_argument("--duration", type=float, default=10.0, help="simulated seconds (200 windows a second)")
    parser.add_argument("--representation", nargs="+", default=["polarity"], help="one or more (default polarity)")
    args = parser.parse_args(argv)
    duration = 0.5 if args.quick else args.duration
    print(format_rows(finish_rows(bench_shards(duration, args.processes, tuple(args.representation)))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
