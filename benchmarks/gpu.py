"""GPU benchmark and checks: the paper's SP-LSTM (splstm-vgg16) on one accelerator, and every model
family's GPU options tried in a few steps each, in one prepared run that loses nothing.

Parts (``--parts``, in this order; each one's rows are written to the JSON file as soon as they
exist, a part that fails leaves a failure row naming its error and the run goes on, and a part
that would start past ``--budget-s`` leaves a "skipped" row):

- ``dtypes``: each family's forward under bf16 autocast, the dtype its convolutions, linear
  layers and LSTMs really produce (the LSTMs must say float32: they run outside autocast);
- ``latency``: splstm-vgg16 inference at batch 1, ms, fp32 and bf16 autocast, medians of
  ``--repeats`` synchronised forwards, against the paper's 5 ms per image on a Tesla P100
  (quoted, not measured); ``throughput``: inference at ``--batch`` (bf16), images/s;
- ``train``: splstm-vgg16 training steps (the paper's loss and SGD) at ``--batch``, images/s,
  bf16 autocast against fp32 (labelled "TF32 convolutions" where cuDNN's TF32 is on, as it is
  by default);
- ``options``: one epoch of a few steps of :func:`eventpose.training.train.train` per family with
  amp, channels_last (image models; a point model must be refused), pinned-memory workers and
  ``deterministic``, on a simulated sequence, with the dtypes and memory format that ran;
- ``resume``: per family, with ``deterministic``, two epochs against one epoch, a stop and a
  resume: the largest weight difference (0: bit for bit) and whether the CUDA generators were saved;
- ``ddp``: ``torchrun --standalone --nproc_per_node 1``: a process group (nccl for CUDA tensors),
  each family's model and loss in DistributedDataParallel for a few bf16 steps, a gather and a
  broadcast (one GPU: nccl's collectives run, the multi-process training loop needs two GPUs);
- ``compile``: the ``options`` epoch with ``compile = true`` (CUDA only).

``--quick`` is a tiny CPU-sized run (batch 2, a few steps, small inputs) that tests this script
anywhere (the CUDA-only parts then leave "skipped" rows). Rows go to ``--json`` (default
``$OUT/gpu.json`` when ``$OUT`` is set) and, with ``--out BENCHMARKS.md``, into that file's
``gpu`` section; ``--merge FILE.json`` writes an earlier run's rows there (for results fetched
back from a GPU machine).

    bash benchmarks/gpu.sh                      # on the GPU machine; rows in $OUT/gpu.json
    python -m benchmarks.gpu --merge gpu.json --out BENCHMARKS.md
    python -m benchmarks.gpu --quick --device cpu
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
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
from eventpose.atomic import atomic_write_text  # noqa: E402
from eventpose.device import backend_flags  # noqa: E402
from eventpose.models import count_parameters, create_model  # noqa: E402
from eventpose.training.losses import build_loss  # noqa: E402

PAPER_MS_PER_IMAGE = 5.0
MODEL = "splstm-vgg16"
PARTS = ("dtypes", "latency", "throughput", "train", "options", "resume", "ddp", "compile")
#: one model of each family; ``quick``: the model options that make it small for --quick, and
#: the config settings its data needs
FAMILIES = {
    "splstm-vgg16": {"quick": {"input_size": [32, 32], "feature_dim": 256, "num_rows": 16}},
    "posenet": {"quick": {"input_size": [64, 64]}},
    "splstm-compact": {"quick": {"input_size": [18, 24], "channels": [8, 8, 16], "feature_dim": 64, "num_rows": 8,
                                 "hidden_size": 16, "fc_dim": 32}},
    "pep-tiny": {"quick": {"num_points": 256}, "settings": ['data.representation="points"'],
                 "quick_settings": ["data.representation_options.num_points=256"]},
}
#: the seconds a part needs to be started (less left of the budget: a "skipped" row)
NEEDS_S = {"dtypes": 10, "latency": 10, "throughput": 10, "train": 15, "options": 15, "resume": 20, "ddp": 30,
           "compile": 40}


def device_label(device: torch.device) -> str:
    """'NVIDIA H100 ..., 16 cores, torch 2.x+cuXX' (or the CPU's model)."""
    from benchmarks.common import cpu_model

    if device.type == "cuda":
        name = torch.cuda.get_device_name(device)
        return f"{name}, {os.cpu_count()} CPU cores, torch {torch.__version__} (CUDA {torch.version.cuda})"
    return f"{os.cpu_count()} cores, {cpu_model()}, torch {torch.__version__}"


def fp32_label(device: torch.device) -> str:
    """What "fp32" is on ``device``: on CUDA, TF32 where cuDNN's or cuBLAS's TF32 is on."""
    if device.type != "cuda":
        return "fp32"
    flags = backend_flags()
    tf32 = [what for what, key in (("convolutions", "tf32_conv"), ("matmuls", "tf32_matmul")) if flags[key]]
    return f"fp32 (TF32 {' and '.join(tf32)})" if tf32 else "fp32"


class RowLog:
    """The rows of one run, written atomically to ``path`` (JSON: ``meta`` and ``rows``) after
    every row, so that whatever stops the run later (an error, a kill, the slot's end) leaves the
    rows so far; ``meta["complete"]`` turns true at the end. ``path`` None: the rows are kept only."""

    def __init__(self, path: str | os.PathLike | None, meta: dict, *, machine: str, command: str) -> None:
        self.path = None if path is None else Path(path)
        self.meta = {**meta, "complete": False}
        self.rows: list[Row] = []
        self.machine, self.command = machine, command

    def add(self, *rows: Row) -> None:
        finish_rows(list(rows), machine=self.machine, command=self.command)
        self.rows.extend(rows)
        self.write()

    def finish(self) -> None:
        self.meta["complete"] = True
        self.write()

    def write(self) -> None:
        if self.path is not None:
            atomic_write_text(self.path, json.dumps({**self.meta, "rows": [r.to_dict() for r in self.rows]}, indent=1))


def _one_line(err: BaseException, limit: int = 300) -> str:
    text = " ".join(str(err).split())
    return text if len(text) <= limit else text[:limit] + " ..."


def run_part(log: RowLog, name: str, unit: str, fn, *, needs_s: float, left, say=lambda s: None) -> None:
    """``fn()``, which adds its rows to ``log``; when it raises, a row ``name`` that says how it
    failed (and the run goes on); when less than ``needs_s`` of the budget is ``left()``, a
    "skipped" row instead."""
    if left() < needs_s:
        log.add(Row(name, None, unit, note=f"skipped: it needs {needs_s:.0f} s; {max(left(), 0):.0f} s of the "
                                           "budget were left"))
        return
    say(name)
    try:
        fn()
    except Exception as err:  # a failure row, and the next part: one part's error loses no other row
        log.add(Row(name, None, unit, note=f"failed: {type(err).__name__}: {_one_line(err)}"))
        if torch.cuda.is_available():
            torch.cuda.empty_cache()


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _autocast(device: torch.device, enabled: bool):
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=enabled)


@contextlib.contextmanager
def observed_dtypes(*, training_only: bool = False):
    """What the layers that run in the block produce: ``{"conv": {"bfloat16"}, "linear": ...,
    "lstm": ..., "conv input": {"channels_last"}}`` (sets), from a global forward hook;
    ``training_only``: of the modules in training mode (not a training's validation)."""
    seen: dict[str, set] = {}
    kinds = ((torch.nn.LSTM, "lstm"), ((torch.nn.Conv1d, torch.nn.Conv2d), "conv"), (torch.nn.Linear, "linear"))

    def hook(module, inputs, output):
        kind = next((k for cls, k in kinds if isinstance(module, cls)), None)
        if kind is None or (training_only and not module.training):
            return
        out = output[0] if isinstance(output, tuple) else output
        if torch.is_tensor(out):
            seen.setdefault(kind, set()).add(str(out.dtype).removeprefix("torch."))
        x = inputs[0] if inputs else None
        if isinstance(module, torch.nn.Conv2d) and torch.is_tensor(x) and x.dim() == 4 and x.shape[1] > 1:
            layout = ("contiguous" if x.is_contiguous() else
                      "channels_last" if x.is_contiguous(memory_format=torch.channels_last) else "strided")
            seen.setdefault("conv input", set()).add(layout)

    handle = torch.nn.modules.module.register_module_forward_hook(hook)
    try:
        yield seen
    finally:
        handle.remove()


def describe_dtypes(seen: dict) -> str:
    """'conv bfloat16, linear bfloat16, lstm float32, conv input channels_last' (what ran)."""
    return ", ".join(f"{kind} {'/'.join(sorted(v))}" for kind, v in sorted(seen.items())) or "not observed"


def _images(batch: int, size, device) -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    codes = torch.multinomial(torch.tensor([0.05, 0.9, 0.05]), batch * size[0] * size[1], replacement=True, generator=g)
    return (codes.float() * 0.5).reshape(batch, 1, *size).to(device)


def train_throughput(model, batch: int, size, device, *, bf16: bool, warmup: int, seconds: float,
                     max_steps: int) -> dict:
    """images/s over steps run for about ``seconds`` (at least 2, at most ``max_steps``);
    ``dtypes``: what the warm-up steps ran in (:func:`observed_dtypes`)."""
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

    with observed_dtypes() as seen:
        for _ in range(max(1, warmup)):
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
    return {"images_per_s": batch / median, "steps": len(times), "median_step_s": median, "dtypes": seen}


@torch.no_grad()
def inference(model, batch: int, size, device, *, bf16: bool, warmup: int, repeats: int, seconds: float) -> dict:
    """Median ms per forward of a batch (eval mode); ``dtypes``: what the warm-up ran in."""
    model.eval()
    x = _images(batch, size, device)
    with observed_dtypes() as seen:
        for _ in range(max(1, warmup)):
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
    return {"ms": statistics.median(times) * 1e3, "repeats": len(times), "dtypes": seen}


# ------------------------------------------------------------------------------ the model families
def family_model(family: str, quick: bool) -> dict:
    """The builder options of ``family``'s model (small ones for ``quick``)."""
    return dict(FAMILIES[family]["quick"]) if quick else {}


def family_settings(family: str, quick: bool) -> list[str]:
    """The config settings (``key=value``) that train ``family``'s model (small for ``quick``)."""
    spec = FAMILIES[family]
    options = [f"model.options.{k}={json.dumps(v)}" for k, v in family_model(family, quick).items()]
    return [f'model.name="{family}"', *spec.get("settings", ()), *(spec.get("quick_settings", ()) if quick else ()),
            *options]


def family_dtypes(family: str, device: torch.device, quick: bool) -> Row:
    """One training-mode forward and backward of ``family``'s model under bf16 autocast: the
    dtypes its layers produce (the LSTMs must be float32), and whether gradients reached them."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        model = create_model(family, **family_model(family, quick)).to(device).train()
    x = torch.rand(2, model.model_args["in_channels"], *model.input_size, device=device)
    with observed_dtypes() as seen, _autocast(device, True):
        out = model(x)
    out.float().sum().backward()
    lstms = [m for m in model.modules() if isinstance(m, torch.nn.LSTM)]
    grads = all(p.grad is not None and bool(torch.isfinite(p.grad).all()) for m in lstms for p in m.parameters())
    verdict = "ok" if seen.get("lstm", {"float32"}) == {"float32"} and grads else "PROBLEM"
    note = (f"{verdict}: {describe_dtypes(seen)}; output {str(out.dtype).removeprefix('torch.')}"
            + (f"; LSTM gradients {'finite' if grads else 'missing or not finite'}" if lstms else "; no LSTM"))
    return Row(f"{family} layer dtypes under bf16 autocast", None, "", note=note,
               extra={"dtypes": {k: sorted(v) for k, v in seen.items()}})


def _sequence(quick: bool):
    """The simulated sequence the training checks read (shapes under rotation, 200 Hz)."""
    from eventpose.simulate import simulate_sequence

    return simulate_sequence("shapes", "rotation", 0.3 if quick else 1.0, seed=0)


class _Stop(Exception):
    """Raised after an epoch: the run stops there, as a killed one would."""


def train_check(family: str, settings: list[str], sequence, out: Path, device: torch.device, quick: bool, *,
                epochs: int = 1, stop_after: int | None = None, resume: bool = False,
                observe: bool = True) -> tuple[dict, dict]:
    """A few steps of :func:`eventpose.training.train.train` of ``family`` with ``settings``:
    (its result, what ran: :func:`observed_dtypes`, or {} without ``observe``: a compiled
    model's graphs are left without the hook). ``stop_after``: stop after that epoch."""
    from eventpose.config import load_config
    from eventpose.training.train import train

    size = ["optim.batch_size=4", "data.max_train_images=8"] if quick else ["optim.batch_size=16",
                                                                             "data.max_train_images=64"]
    config = load_config(None, [*family_settings(family, quick), f'device="{device}"', f"optim.epochs={epochs}",
                                *size, *settings])

    def on_epoch(row):
        if stop_after is not None and row["epoch"] >= stop_after:
            raise _Stop

    with observed_dtypes(training_only=True) if observe else contextlib.nullcontext({}) as seen:
        result = train(config, [sequence], out, progress=False, force=not resume, resume=resume, on_epoch=on_epoch)
    return result, seen


def options_rows(family: str, sequence, tmp: Path, device: torch.device, quick: bool, *,
                 compile_model: bool = False) -> list[Row]:
    """``family`` trained one epoch with the GPU options (amp, channels_last for images, pinned
    workers on CUDA; ``compile_model``: torch.compile too): a row with what ran; for a point
    model also the check that channels_last is refused."""
    from eventpose.errors import InputError

    image = FAMILIES[family].get("settings") is None
    settings = ["amp=true"] + (["channels_last=true"] if image else [])
    if device.type == "cuda":
        settings.append("num_workers=2")
    if compile_model:
        settings.append("compile=true")
    t0 = time.perf_counter()
    result, seen = train_check(family, settings, sequence, tmp / f"{family}-options", device, quick,
                               observe=not compile_model)
    label = ", ".join(s.split("=")[0] for s in settings)
    rows = [Row(f"{family} training epoch: {label}", result["images_per_s"], "images/s",
                note=f"a check, not a speed (first epoch, warm-up included; {time.perf_counter() - t0:.1f} s with "
                     f"validation); training steps ran: {describe_dtypes(seen)}; train_loss {result['train_loss']:.4g}",
                extra={"dtypes": {k: sorted(v) for k, v in seen.items()}, "settings": settings})]
    if not image and not compile_model:
        try:
            train_check(family, ["channels_last=true"], sequence, tmp / f"{family}-cl", device, quick)
            note = "PROBLEM: channels_last = true was accepted for (B, C, N) point batches"
        except InputError as err:
            note = f"ok: refused before any step ({_one_line(err, 120)})"
        rows.append(Row(f"{family} training: channels_last", None, "", note=note))
    return rows


@contextlib.contextmanager
def kept_backends():
    """torch's determinism and TF32 settings as they were before the block (a deterministic
    training sets them for the whole process)."""
    flags = backend_flags()
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(flags["deterministic"])
        torch.backends.cudnn.deterministic = flags["deterministic"]
        torch.backends.cudnn.benchmark = flags["cudnn_benchmark"]
        torch.backends.cudnn.allow_tf32 = flags["tf32_conv"]
        torch.backends.cuda.matmul.allow_tf32 = flags["tf32_matmul"]


def resume_row(family: str, sequence, tmp: Path, device: torch.device, quick: bool) -> Row:
    """``family`` with ``deterministic``: two epochs against one, a stop and a resume; the
    largest weight difference (0: bit for bit) and what the checkpoint saved of the RNGs."""
    with kept_backends():
        return _resume_row(family, sequence, tmp, device, quick)


def _resume_row(family: str, sequence, tmp: Path, device: torch.device, quick: bool) -> Row:
    from eventpose.runs.checkpoint import load_checkpoint

    settings = ["deterministic=true"] + (["amp=true"] if device.type == "cuda" else [])
    train_check(family, settings, sequence, tmp / f"{family}-full", device, quick, epochs=2)
    try:
        train_check(family, settings, sequence, tmp / f"{family}-part", device, quick, epochs=2, stop_after=1)
    except _Stop:
        pass
    train_check(family, settings, sequence, tmp / f"{family}-part", device, quick, epochs=2, resume=True)
    full, part = (load_checkpoint(tmp / f"{family}-{k}") for k in ("full", "part"))
    diff = max(float((a.float() - part.model_state[k].float()).abs().max()) if a.numel() else 0.0
               for k, a in full.model_state.items())
    gpus = len(part.cuda_rng_states[0]) if part.cuda_rng_states else 0
    verdict = "ok: bit for bit" if diff == 0 else "PROBLEM: the resumed weights differ"
    return Row(f"{family} resume after epoch 1 against 2 epochs, deterministic", diff, "max |w diff|",
               note=f"{verdict}; {', '.join(settings)}; the checkpoint saves {gpus} CUDA generator state(s); "
                    + ", ".join(f"{k} {v}" for k, v in backend_flags().items()))


# ------------------------------------------------------------------------------------------ DDP
def ddp_worker(path: Path, families: list[str], quick: bool) -> None:
    """In one process under torchrun: a process group (nccl for CUDA tensors), then per family a
    few bf16 steps of its model and loss in DistributedDataParallel, an all-reduce, a gather
    and a buffer broadcast; results written to ``path`` (JSON) after each family."""
    import torch.distributed as dist
    from torch.nn.parallel import DistributedDataParallel

    from eventpose.training.distributed import broadcast_buffers
    from eventpose.training.train import Objective

    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    cuda = torch.cuda.is_available()
    device = torch.device("cuda", local_rank) if cuda else torch.device("cpu")
    if cuda:
        torch.cuda.set_device(device)
    backend = "cpu:gloo,cuda:nccl" if cuda else "gloo"
    dist.init_process_group(backend=backend)
    results: dict = {"backend": backend, "world_size": dist.get_world_size(), "families": {}}
    try:
        for family in families:
            try:
                torch.manual_seed(0)
                model = create_model(family, **family_model(family, quick)).to(device)
                objective = DistributedDataParallel(Objective(model, build_loss("paper")).to(device),
                                                    device_ids=[local_rank] if cuda else None)
                opt = torch.optim.SGD(objective.parameters(), lr=1e-4, momentum=0.9)
                x = torch.rand(2, model.model_args["in_channels"], *model.input_size, device=device)
                y = torch.zeros(2, 7, device=device)
                y[:, 6] = 1
                t0 = time.perf_counter()
                with observed_dtypes() as seen:
                    for _ in range(3):
                        with _autocast(device, True):
                            loss = objective(x, y)
                        opt.zero_grad(set_to_none=True)
                        loss.backward()
                        opt.step()
                total = torch.ones(1, device=device)
                dist.all_reduce(total)
                gathered = [None] * dist.get_world_size()
                dist.all_gather_object(gathered, float(loss))
                broadcast_buffers(model)
                _sync(device)
                results["families"][family] = {
                    "ok": bool(torch.isfinite(loss)) and float(total) == dist.get_world_size(),
                    "loss": float(loss), "seconds": time.perf_counter() - t0, "ran": describe_dtypes(seen)}
            except Exception as err:  # the next family still runs; the row says how this one failed
                results["families"][family] = {"ok": False, "error": f"{type(err).__name__}: {_one_line(err)}"}
            atomic_write_text(path, json.dumps(results))
    finally:
        dist.destroy_process_group()


def ddp_rows(families: list[str], tmp: Path, quick: bool, timeout_s: float) -> list[Row]:
    """:func:`ddp_worker` under ``torchrun --standalone --nproc_per_node 1``: a row per family."""
    path = tmp / "ddp.json"
    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR",
                                                               "MASTER_PORT")}
    root = Path(__file__).resolve().parent.parent
    env["PYTHONPATH"] = os.pathsep.join([str(root / "src"), str(root), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=1", "-m",
           "benchmarks.gpu", "--ddp-worker", str(path), "--families", ",".join(families),
           *(["--quick"] if quick else [])]
    try:
        done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout_s, cwd=root,
                              check=False)
        ended = f"exit {done.returncode}" + (f": {_one_line(done.stderr[-600:])}" if done.returncode else "")
    except subprocess.TimeoutExpired:
        ended = f"killed after {timeout_s:.0f} s"
    results = json.loads(path.read_text()) if path.exists() else {"families": {}}
    rows = []
    for family in families:
        r = results["families"].get(family)
        name = f"{family} DistributedDataParallel, torchrun standalone, 1 process"
        if r is None:
            rows.append(Row(name, None, "s", note=f"failed: the worker ended before it ({ended})"))
        elif not r["ok"]:
            rows.append(Row(name, None, "s", note=f"failed: {r.get('error', 'a loss or all-reduce that is wrong')}"))
        else:
            rows.append(Row(name, r["seconds"], "s",
                            note=f"ok: backend {results['backend']}, 3 bf16 steps, all_reduce, all_gather_object, "
                                 f"buffer broadcast; ran: {r['ran']}; one process: the collectives ran, the "
                                 "multi-process training loop needs two GPUs"))
    return rows


# --------------------------------------------------------------------------------------- the run
def bench_gpu(*, device: str | None = None, quick: bool = False, batch: int | None = None,
              budget_s: float = 420.0, train_seconds: float = 30.0, repeats: int = 200,
              threads: int | None = None, parts: tuple[str, ...] = PARTS, families: tuple[str, ...] = tuple(FAMILIES),
              json_path: str | os.PathLike | None = None, meta: dict | None = None,
              say=lambda s: None) -> list[Row]:
    """Rows of the GPU benchmark and checks (see the module doc), each written to ``json_path``
    as soon as it exists (:class:`RowLog`, with ``meta``); ``threads`` sets torch's intra-op
    threads (on a shared CPU, 1 avoids threads waiting on a busy core)."""
    unknown = sorted(set(parts) - set(PARTS)) + sorted(set(families) - set(FAMILIES))
    if unknown:
        raise ValueError(f"unknown parts or families: {', '.join(unknown)} (parts: {', '.join(PARTS)}; "
                         f"families: {', '.join(FAMILIES)})")
    dev = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    if threads:
        torch.set_num_threads(threads)
    t_start = time.perf_counter()
    if dev.type == "cuda":
        torch.backends.cudnn.benchmark = True
    log = RowLog(json_path, meta or {}, machine=device_label(dev), command=command_line())

    def left() -> float:
        return budget_s - (time.perf_counter() - t_start)

    def part(name, unit, fn, key):
        run_part(log, name, unit, fn, needs_s=NEEDS_S[key], left=left, say=say)

    if quick:
        batch = batch or 2
        options = FAMILIES[MODEL]["quick"]
        train_seconds, repeats, warmup = min(train_seconds, 1.0), min(repeats, 3), 1
    else:
        batch = batch or 32
        options, warmup = {}, 5 if dev.type == "cuda" else 1
    paper: dict = {}

    def paper_model():
        """The paper's model, its input size and its description, built at the first part that
        needs it (so that a failure to build it is that part's row)."""
        if not paper:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(0)
                model = create_model(MODEL, **options).to(dev)
            size = tuple(model.input_size)
            paper.update(model=model, size=size, setup=(
                f"{MODEL}, {count_parameters(model) / 1e6:.1f} M parameters, input {size[0]}x{size[1]}"
                + (" (quick: a smaller model and input)" if quick else "")))
        return paper["model"], paper["size"], paper["setup"]

    if "dtypes" in parts:
        for family in families:
            part(f"{family} layer dtypes under bf16 autocast", "", lambda f=family: log.add(family_dtypes(f, dev, quick)),
                 "dtypes")
    lat: dict[bool, float] = {}
    if "latency" in parts:  # inference latency at batch 1: the figure the paper reports
        for bf16 in (False, True):
            name = f"{MODEL} inference latency, batch 1, {'bf16 autocast' if bf16 else fp32_label(dev)}"

            def latency(bf16=bf16, name=name):
                model, size, setup = paper_model()
                r = inference(model, 1, size, dev, bf16=bf16, warmup=warmup * 4, repeats=repeats,
                              seconds=min(15.0, left() / 6))
                lat[bf16] = r["ms"]
                log.add(Row(name, r["ms"], "ms/image", PAPER_MS_PER_IMAGE, "paper: SP-LSTM on a Tesla P100, quoted",
                            note=f"{setup}; median of {r['repeats']}; {1e3 / r['ms']:.0f} images/s; ratio < 1: "
                                 f"faster than the paper's figure; ran: {describe_dtypes(r['dtypes'])}"))

            part(name, "ms/image", latency, "latency")
    if "throughput" in parts:
        name = f"{MODEL} inference throughput, batch {batch}, bf16 autocast"

        def throughput():
            model, size, setup = paper_model()
            r = inference(model, batch, size, dev, bf16=True, warmup=warmup, repeats=max(3, repeats // 4),
                          seconds=min(10.0, left() / 6))
            log.add(Row(name, batch * 1e3 / r["ms"], "images/s", 1e3 / lat[True] if True in lat else None,
                        "batch 1, bf16", note=f"{setup}; median of {r['repeats']} batches of {r['ms']:.2f} ms; "
                                              f"ran: {describe_dtypes(r['dtypes'])}"))

        part(name, "images/s", throughput, "throughput")
    if "train" in parts:
        speed: dict[bool, float] = {}
        for bf16 in (False, True):  # fp32 first: the bf16 row names it as its baseline
            label = "bf16 autocast" if bf16 else fp32_label(dev)
            name = f"{MODEL} training throughput, batch {batch}, {label}"

            def training(bf16=bf16, name=name):
                model, size, setup = paper_model()
                r = train_throughput(model, batch, size, dev, bf16=bf16, warmup=warmup,
                                     seconds=min(train_seconds, left() / 6), max_steps=1000)
                speed[bf16] = r["images_per_s"]
                log.add(Row(name, r["images_per_s"], "images/s", speed.get(False) if bf16 else None,
                            f"{fp32_label(dev)}, same batch" if bf16 and False in speed else "",
                            note=f"{setup}; SGD momentum 0.9, wd 1e-6, the paper's loss; median of {r['steps']} "
                                 f"steps of {r['median_step_s'] * 1e3:.1f} ms; ran: {describe_dtypes(r['dtypes'])}"))

            part(name, "images/s", training, "train")
    paper.clear()  # the paper model's memory goes before the training checks
    with tempfile.TemporaryDirectory(prefix="eventpose-gpu-") as tmp:
        tmp = Path(tmp)
        simulated: list = []

        def sequence():
            """The simulated sequence, made at the first part that trains (a failure: its row)."""
            if not simulated:
                simulated.append(_sequence(quick))
            return simulated[0]

        if "options" in parts:
            for family in families:
                part(f"{family} training epoch: amp and the GPU options", "images/s",
                     lambda f=family: log.add(*options_rows(f, sequence(), tmp, dev, quick)), "options")
        if "resume" in parts:
            for family in families:
                part(f"{family} resume after epoch 1 against 2 epochs, deterministic", "max |w diff|",
                     lambda f=family: log.add(resume_row(f, sequence(), tmp, dev, quick)), "resume")
        if "ddp" in parts:
            part("DistributedDataParallel under torchrun", "s",
                 lambda: log.add(*ddp_rows(list(families), tmp, quick, max(10.0, min(180.0, left() - 5)))), "ddp")
        if "compile" in parts:
            for family in families:
                name = f"{family} training epoch: compile and the GPU options"
                if dev.type != "cuda":
                    log.add(Row(name, None, "images/s", note="skipped: compile = true needs CUDA"))
                    continue
                part(name, "images/s",
                     lambda f=family: log.add(*options_rows(f, sequence(), tmp, dev, quick, compile_model=True)),
                     "compile")
    if dev.type == "cuda":
        peak = torch.cuda.max_memory_allocated(dev) / 2**30
        log.add(Row("peak GPU memory (allocated) over the run", peak, "GiB", None, "",
                    note=f"torch.cuda.max_memory_allocated; total wall {time.perf_counter() - t_start:.0f} s"))
    log.finish()
    return log.rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default=None, help="cuda, cuda:1, cpu (default: cuda when available)")
    parser.add_argument("--quick", action="store_true", help="tiny sizes, to test the script on a CPU")
    parser.add_argument("--batch", type=int, default=None, help="training / throughput batch (default 32; quick 2)")
    parser.add_argument("--budget-s", type=float, default=420.0, help="stop starting parts after this")
    parser.add_argument("--train-seconds", type=float, default=30.0, help="time each training measurement for this")
    parser.add_argument("--repeats", type=int, default=200, help="batch-1 forwards per latency figure")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    parser.add_argument("--parts", default=",".join(PARTS), help=f"comma-separated, of {', '.join(PARTS)}")
    parser.add_argument("--families", default=",".join(FAMILIES), help=f"comma-separated, of {', '.join(FAMILIES)}")
    parser.add_argument("--json", default=None, help="write the rows here (default $OUT/gpu.json when $OUT is set)")
    parser.add_argument("--out", default=None, help="also replace the 'gpu' section of this markdown file")
    parser.add_argument("--merge", default=None, metavar="FILE.json", help="write the rows of an earlier run instead")
    parser.add_argument("--ddp-worker", default=None, metavar="FILE.json", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    families = tuple(f for f in args.families.split(",") if f)
    if args.ddp_worker:  # one process under torchrun (the ddp part starts it)
        ddp_worker(Path(args.ddp_worker), list(families), args.quick)
        return 0
    if args.merge:
        meta = json.loads(Path(args.merge).read_text())
        rows = [Row(**d) for d in meta["rows"]]
    else:
        meta = {"when": time.strftime("%Y-%m-%d %H:%M %Z"), "host": platform.node(), "quick": args.quick}
        json_path = args.json or (os.path.join(os.environ["OUT"], "gpu.json") if os.environ.get("OUT") else None)
        rows = bench_gpu(device=args.device, quick=args.quick, batch=args.batch, budget_s=args.budget_s,
                         train_seconds=args.train_seconds, repeats=args.repeats, threads=args.threads,
                         parts=tuple(p for p in args.parts.split(",") if p), families=families,
                         json_path=json_path, meta=meta, say=lambda s: print(s, file=sys.stderr, flush=True))
    from benchmarks.common import format_rows

    print(format_rows(rows))
    if args.out:
        intro = ("**Quick run (tiny sizes): it says the script works, not how fast the GPU is.** " if meta.get("quick") else "")
        if meta.get("complete") is False:
            intro += "**The run stopped before its end: the rows below are the ones it had written.** "
        intro += ("splstm-vgg16 on one accelerator (benchmarks/gpu.py): layer dtypes under bf16 autocast, training "
                  "with bf16 autocast and fp32, batch-1 latency against the paper's 5 ms per image on a Tesla P100 "
                  "(quoted); then each model family's GPU options, resume and DistributedDataParallel in a few steps.")
        write_section(args.out, "gpu", section_text(rows, intro=intro, when=meta.get("when")), title="GPU")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
