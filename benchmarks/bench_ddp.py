"""Benchmark: training images per second, one process against torchrun's DistributedDataParallel
with gloo processes on this CPU, in the same run.

A simulated sequence (``shapes`` under rotation, ``duration_s`` seconds, 200 Hz ground truth) is
trained with ``splstm-compact`` at its native 180 x 240, global batch ``batch_size``, for
``epochs`` epochs: by one process with 1 torch thread, by one process with ``processes`` threads
(the same cores used as intra-op threads), and by ``torchrun --nproc_per_node processes`` (one
thread each, torchrun's default). The figure is metrics.csv's ``images_per_s`` of the last
epoch (the first pays for warm-up): the global batch's images over the epoch's wall time, the
gradients' all-reduce included, start-up and validation not.

    python -m benchmarks.bench_ddp [--quick] [--processes 2]

It prints the rows (BENCHMARKS.md's columns); it is not part of ``python -m benchmarks``'s
default run and writes no section itself.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from benchmarks.common import Row, finish_rows, format_rows, load_average
from eventpose.runs.folder import RunFolder, read_metrics_csv

SRC = Path(__file__).resolve().parents[1] / "src"


def _train(data: Path, out: Path, processes: int, threads: int, overrides: list[str]) -> float:
    """The last epoch's images per second of one training (``processes`` > 1: under torchrun)."""
    env = {**os.environ, "OMP_NUM_THREADS": str(threads),
           "PYTHONPATH": os.pathsep.join(p for p in (str(SRC), os.environ.get("PYTHONPATH", "")) if p)}
    for key in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        env.pop(key, None)
    launcher = ([sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={processes}"]
                if processes > 1 else [sys.executable])
    cmd = [*launcher, "-m", "eventpose", "train", "--data", str(data), "--out", str(out), "--no-progress",
           "--force", f"threads={threads}", *overrides]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"training failed ({' '.join(cmd)}):\n{done.stderr[-2000:]}")
    return float(read_metrics_csv(RunFolder.of(out).metrics)["images_per_s"][-1])


def bench_ddp(duration_s: float = 3.0, batch_size: int = 32, epochs: int = 2, processes: int = 2,
              model_options: tuple[str, ...] = ()) -> list[Row]:
    """The rows: 1 process x 1 thread (the baseline), 1 process x ``processes`` threads, and
    ``processes`` gloo processes x 1 thread, all on the same sequence and global batch."""
    from eventpose.simulate import write_simulated_sequence

    overrides = [f"optim.epochs={epochs}", f"optim.batch_size={batch_size}", "model.name=\"splstm-compact\"",
                 *model_options]
    with tempfile.TemporaryDirectory(prefix="bench-ddp-") as tmp:
        data = write_simulated_sequence(Path(tmp) / "seq", "shapes", "rotation", duration_s, seed=0)
        load = load_average()
        single = _train(data, Path(tmp) / "one", 1, 1, overrides)
        threaded = _train(data, Path(tmp) / "threads", 1, processes, overrides)
        ddp = _train(data, Path(tmp) / "ddp", processes, 1, overrides)
    what = (f"splstm-compact {' '.join(model_options) or '180 x 240'}, global batch {batch_size}, "
            f"{duration_s:g} s simulated ({int(duration_s * 200)} windows, 70 % train), epoch {epochs} of {epochs}")
    note = f"{what}; load average {load:.2f} before" if load is not None else what
    return [
        Row("train, 1 process x 1 thread", single, "images/s", note=note),
        Row(f"train, 1 process x {processes} threads", threaded, "images/s", single, "1 process x 1 thread",
            note=note),
        Row(f"train, torchrun {processes} gloo processes x 1 thread (DDP)", ddp, "images/s", single,
            "1 process x 1 thread", note=f"{note}; {processes} x 1 thread against 1 x {processes}: "
                                         f"{ddp / threaded:.2f}x" if threaded else note),
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_ddp", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a tiny model and sequence: seconds, to check it runs")
    parser.add_argument("--processes", type=int, default=2)
    parser.add_argument("--duration", type=float, default=3.0, help="simulated seconds (200 windows a second)")
    args = parser.parse_args(argv)
    if args.quick:
        rows = bench_ddp(0.3, batch_size=8, epochs=2, processes=args.processes,
                         model_options=("model.options.input_size=[45, 60]", "model.options.channels=[8, 8, 16]"))
    else:
        rows = bench_ddp(args.duration, processes=args.processes)
    print(format_rows(finish_rows(rows)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
