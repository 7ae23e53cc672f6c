"""GPU benchmark: the paper's SP-LSTM (splstm-vgg16) on one accelerator, in one prepared run.

Measures, on ``--device`` (default: cuda when available, else cpu):

- training throughput, images/s: full steps (forward under bf16 autocast, the paper's loss,
  backward, SGD with momentum 0.9 and weight decay 1e-6 as in the paper) at ``--batch``, timed for
  ``--train-seconds`` after ``--warmup`` steps; the same in fp32 as the baseline;
- inference latency per image at batch 1, ms: eval mode, fp32 and bf16 autocast, medians of
  ``--repeats`` synchronised forwards; against the paper's 5 ms per image on a Tesla P100
  (quoted, not measured);
- inference throughput at batch ``--batch`` (bf16), images/s.

Each measurement has its own time limit, so the whole run stays inside ``--budget-s`` (default
420 s, under the 8-minute slot; a measurement that would start past the budget is skipped and
says so). ``--quick`` is a tiny CPU-sized run (batch 2, a few steps, a smaller input) that
tests this script anywhere. Results go to ``--json`` (default ``$OUT/gpu.json`` when ``$OUT`` is
set) and, with ``--out BENCHMARKS.md``, into that file's ``gpu`` section; ``--merge FILE.json``
writes an earlier run's rows there (for results fetched back from a GPU machine).

    bash benchmarks/gpu.sh                      # on the GPU machine; rows in $OUT/gpu.json
    python -m benchmarks.gpu --merge gpu.json --out BENCHMARKS.md
    python -m benchmarks.gpu --quick --device cpu
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make `benchmarks` and `eventpose` importable
    _root = Path(__file__).resolve().parent.parent
    sys.path[:0] = [str(_root), str(_root / "src")]

import torch  # noqa: E402

from benchmarks.common import (  # noqa: E402
    Row,
    command_line,
    finish_rows,
    section_text,
    write_section,
)
from eventpose.models import count_parameters, create_model  # noqa: E402
from eventpose.training.losses import build_loss  # noqa: E402

PAPER_MS_PER_IMAGE = 5.0
MODEL = "splstm-vgg16"


def device_label(device: torch.device) -> str:
    """'NVIDIA H100 ..., 16 cores, torch 2.x+cuXX' (or the CPU's model)."""
    from benchmarks.common import cpu_model

    if device.type == "cuda":
        name = torch.cuda.get_device_name(device)
        return f"{name}, {os.cpu_count()} CPU cores, torch {torch.__version__} (CUDA {torch.version.cuda})"
    return f"{os.cpu_count()} cores, {cpu_model()}, torch {torch.__version__}"


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _autocast(device: torch.device, enabled: bool):
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=enabled)


def _images(batch: int, size, device) -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    codes = torch.multinomial(torch.tensor([0.05, 0.9, 0.05]), batch * size[0] * size[1], replacement=True, generator=g)
    return (codes.float() * 0.5).reshape(batch, 1, *size).to(device)


def train_throughput(model, batch: int, size, device, *, bf16: bool, warmup: int, seconds: float,
                     max_steps: int) -> dict:
    """images/s over steps run for about ``seconds`` (at least 2, at most ``max_steps``)."""
    model.train()
    x = _images(batch, size, device)
    y = torch.zeros(batch, 7, device=device)
    y[:, 6] = 1
    loss_fn = build_loss("paper")
    opt = torch.optim.SGD(model.parameters(), lr=1e-5, momentum=0.9, weight_decay=1e-6)

    def step():
        with _autocast(device, bf16):
            loss = loss_fn(model(x), y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    for _ in range(warmup):
        step()
    _sync(device)
    times = []
    t_end = time.perf_counter() + seconds
    while len(times) < max_steps and (len(times) < 2 or time.perf_counter() < t_end):
        t0 = time.perf_counter()
        step()
        _sync(device)
        times.append(time.perf_counter() - t0)
    median = statistics.median(times)
    return {"images_per_s": batch / median, "steps": len(times), "median_step_s": median}


@torch.no_grad()
def inference(model, batch: int, size, device, *, bf16: bool, warmup: int, repeats: int, seconds: float) -> dict:
    """Median ms per forward of a batch (eval mode)."""
    model.eval()
    x = _images(batch, size, device)
    for _ in range(warmup):
        with _autocast(device, bf16):
            model(x)
    _sync(device)
    times = []
    t_end = time.perf_counter() + seconds
    while len(times) < repeats and (len(times) < 3 or time.perf_counter() < t_end):
        t0 = time.perf_counter()
        with _autocast(device, bf16):
            model(x)
        _sync(device)
        times.append(time.perf_counter() - t0)
    return {"ms": statistics.median(times) * 1e3, "repeats": len(times)}


def bench_gpu(*, device: str | None = None, quick: bool = False, batch: int | None = None,
              budget_s: float = 420.0, train_seconds: float = 30.0, repeats: int = 200,
              threads: int | None = None, say=lambda s: None) -> list[Row]:
    """Rows of the GPU benchmark (see the module doc); ``threads`` sets torch's intra-op threads
    (on a shared CPU, 1 avoids threads waiting on a busy core)."""
    dev = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    if threads:
        torch.set_num_threads(threads)
    t_start = time.perf_counter()
    if dev.type == "cuda":
        torch.backends.cudnn.benchmark = True
    if quick:
        batch = batch or 2
        options = {"input_size": (64, 64), "feature_dim": 256, "num_rows": 16}
        train_seconds, repeats, warmup = min(train_seconds, 1.0), min(repeats, 3), 1
    else:
        batch = batch or 32
        options, warmup = {}, 5 if dev.type == "cuda" else 1
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        model = create_model(MODEL, **options).to(dev)
    size = tuple(model.input_size)
    params = count_parameters(model)
    setup = (f"{MODEL}, {params / 1e6:.1f} M parameters, input {size[0]}x{size[1]}"
             + (" (quick: a smaller model and input)" if quick else ""))
    rows: list[Row] = []

    def left() -> float:
        return budget_s - (time.perf_counter() - t_start)

    def skipped(name, unit):
        rows.append(Row(name, None, unit, None, "skipped", note=f"skipped: the {budget_s:.0f} s budget was spent"))

    # inference latency at batch 1 first: the figure the paper reports
    lat = {}
    for bf16 in (False, True):
        name = f"{MODEL} inference latency, batch 1, {'bf16 autocast' if bf16 else 'fp32'}"
        if left() < 10:
            skipped(name, "ms/image")
            continue
        say(name)
        r = inference(model, 1, size, dev, bf16=bf16, warmup=warmup * 4, repeats=repeats,
                      seconds=min(30.0, left() / 4))
        lat[bf16] = r["ms"]
        rows.append(Row(name, r["ms"], "ms/image", PAPER_MS_PER_IMAGE, "paper: SP-LSTM on a Tesla P100, quoted",
                        note=f"{setup}; median of {r['repeats']}; {1e3 / r['ms']:.0f} images/s; ratio < 1: faster "
                             "than the paper's figure"))
    name = f"{MODEL} inference throughput, batch {batch}, bf16 autocast"
    if left() < 10:
        skipped(name, "images/s")
    else:
        say(name)
        r = inference(model, batch, size, dev, bf16=True, warmup=warmup, repeats=max(3, repeats // 4),
                      seconds=min(20.0, left() / 4))
        rows.append(Row(name, batch * 1e3 / r["ms"], "images/s",
                        1e3 / lat[True] if True in lat else None, "batch 1, bf16",
                        note=f"{setup}; median of {r['repeats']} batches of {r['ms']:.2f} ms"))
    train = {}
    for bf16 in (True, False):
        name = f"{MODEL} training throughput, batch {batch}, {'bf16 autocast' if bf16 else 'fp32'}"
        if left() < 15:
            skipped(name, "images/s")
            continue
        say(name)
        r = train_throughput(model, batch, size, dev, bf16=bf16, warmup=warmup, seconds=min(train_seconds, left() / 3),
                             max_steps=1000)
        train[bf16] = len(rows)
        rows.append(Row(name, r["images_per_s"], "images/s",
                        note=f"{setup}; SGD momentum 0.9, wd 1e-6, the paper's loss; median of {r['steps']} steps "
                             f"of {r['median_step_s'] * 1e3:.1f} ms"))
    if len(train) == 2:  # bf16 is measured first (it is the figure wanted); fp32 is its baseline
        fast, slow = rows[train[True]], rows[train[False]]
        rows[train[True]] = Row(fast.name, fast.value, fast.unit, slow.value, "fp32, same batch", note=fast.note)
    if dev.type == "cuda":
        peak = torch.cuda.max_memory_allocated(dev) / 2**30
        rows.append(Row("peak GPU memory (allocated) over the run", peak, "GiB", None, "",
                        note=f"torch.cuda.max_memory_allocated; total wall {time.perf_counter() - t_start:.0f} s"))
    finish_rows(rows, machine=device_label(dev), command=command_line())
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default=None, help="cuda, cuda:1, cpu (default: cuda when available)")
    parser.add_argument("--quick", action="store_true", help="tiny sizes, to test the script on a CPU")
    parser.add_argument("--batch", type=int, default=None, help="training / throughput batch (default 32; quick 2)")
    parser.add_argument("--budget-s", type=float, default=420.0, help="stop starting measurements after this")
    parser.add_argument("--train-seconds", type=float, default=30.0, help="time each training measurement for this")
    parser.add_argument("--repeats", type=int, default=200, help="batch-1 forwards per latency figure")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    parser.add_argument("--json", default=None, help="write the rows here (default $OUT/gpu.json when $OUT is set)")
    parser.add_argument("--out", default=None, help="also replace the 'gpu' section of this markdown file")
    parser.add_argument("--merge", default=None, metavar="FILE.json", help="write the rows of an earlier run instead")
    args = parser.parse_args(argv)
    if args.merge:
        rows = [Row(**{k: v for k, v in d.items()}) for d in json.loads(Path(args.merge).read_text())["rows"]]
        meta = json.loads(Path(args.merge).read_text())
    else:
        rows = bench_gpu(device=args.device, quick=args.quick, batch=args.batch, budget_s=args.budget_s,
                         train_seconds=args.train_seconds, repeats=args.repeats, threads=args.threads,
                         say=lambda s: print(s, file=sys.stderr, flush=True))
        meta = {"when": time.strftime("%Y-%m-%d %H:%M %Z"), "host": platform.node(), "quick": args.quick,
                "rows": [r.to_dict() for r in rows]}
        json_path = args.json or (os.path.join(os.environ["OUT"], "gpu.json") if os.environ.get("OUT") else None)
        if json_path:
            Path(json_path).write_text(json.dumps(meta, indent=1))
    from benchmarks.common import format_rows

    print(format_rows(rows))
    if args.out:
        intro = ("**Quick run (tiny sizes): it says the script works, not how fast the GPU is.** " if meta.get("quick") else "")
        intro += ("splstm-vgg16 on one accelerator (benchmarks/gpu.py): training with bf16 autocast and fp32, "
                  "batch-1 latency against the paper's 5 ms per image on a Tesla P100 (quoted).")
        write_section(args.out, "gpu", section_text(rows, intro=intro, when=meta.get("when")), title="GPU")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
