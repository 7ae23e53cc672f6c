"""Turning a user's device name into a torch device, with one clear error when it cannot be, and
setting up the backends a training runs on (its GPU, cuDNN, determinism)."""

from __future__ import annotations

import os

from eventpose.errors import InputError


def free_cores(sample_s: float = 0.5, *, stat_path: str = "/proc/stat") -> int:
    """How many CPU cores are idle now: the idle share of all cores over ``sample_s`` seconds
    (Linux's /proc/stat), times the cores this process may use, rounded, at least 1. Where it
    cannot be read, the cores this process may use. torch's intra-op threads spin-wait: a thread
    on a busy core slows the whole pool, so a long command sized to the free cores keeps its pace
    beside another CPU-bound process (2 threads beside one: 30 images/s against 146-234 quiet)."""
    import time

    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)

    def counters() -> tuple[int, int] | None:
        try:
            with open(stat_path) as f:
                fields = [int(v) for v in f.readline().split()[1:]]
        except (OSError, ValueError):
            return None
        if len(fields) < 5:
            return None
        return fields[3] + fields[4], sum(fields[:8])  # idle + iowait, total (no guest time twice)

    first = counters()
    if first is None:
        return usable
    time.sleep(sample_s)
    second = counters()
    if second is None or second[1] <= first[1]:
        return usable
    idle = (second[0] - first[0]) / (second[1] - first[1])
    total = os.cpu_count() or usable
    return max(1, min(usable, int(round(idle * total))))


#: the cuBLAS workspace setting that makes cuBLAS deterministic (torch's reproducibility notes)
CUBLAS_WORKSPACE = ":4096:8"


def torch_device(name):
    """``torch.device(name)``, or InputError for a name torch does not know, a GPU kind it lacks,
    or a CUDA index past the GPUs there are (``cuda:5`` on a machine with one)."""
    import torch

    if isinstance(name, torch.device):
        device = name
    else:
        try:
            device = torch.device(name)
        except (RuntimeError, TypeError):
            raise InputError("not a torch device (cpu, cuda, cuda:1, mps, ...)", value=name) from None
    available = {"cuda": torch.cuda.is_available, "mps": torch.backends.mps.is_available}.get(device.type)
    if available is not None and not available():
        raise InputError(f"no {device.type} device here", value=name)
    if device.type == "cuda" and device.index is not None and device.index >= torch.cuda.device_count():
        count = torch.cuda.device_count()
        raise InputError(f"no such GPU: {count} here (cuda:0 .. cuda:{count - 1})", value=str(name))
    return device


def configure_backends(device, *, deterministic: bool = False) -> dict:
    """Set torch up for a training on ``device`` (a torch.device), process-wide: a CUDA device
    with an index becomes the current device (so pinned memory and new tensors go to it, not
    to GPU 0); ``deterministic`` selects deterministic algorithms (cuDNN's and torch's,
    ``torch.use_deterministic_algorithms`` in its warn-only mode: an op that has no deterministic
    kernel warns, naming itself, and runs; ``CUBLAS_WORKSPACE_CONFIG`` where unset; TF32 off) and
    otherwise cuDNN's autotuner (``cudnn.benchmark``) is on for CUDA. Nothing is turned off that
    was on: a process that trains twice keeps the first one's choices. Returns what holds:
    ``{"deterministic", "cudnn_benchmark", "tf32_conv", "tf32_matmul"}``, the labels a
    benchmark reports."""
    import torch

    if device.type == "cuda" and device.index is not None:
        torch.cuda.set_device(device)
    if deterministic:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", CUBLAS_WORKSPACE)
        torch.use_deterministic_algorithms(True, warn_only=True)  # an op without such a kernel warns
        torch.backends.cudnn.deterministic = True
        torch.backends.cudnn.benchmark = False
        torch.backends.cudnn.allow_tf32 = False
        torch.backends.cuda.matmul.allow_tf32 = False
    elif device.type == "cuda":
        torch.backends.cudnn.benchmark = True
    return backend_flags()


def backend_flags() -> dict:
    """The process's determinism and TF32 settings (see :func:`configure_backends`)."""
    import torch

    return {"deterministic": torch.are_deterministic_algorithms_enabled(),
            "cudnn_benchmark": bool(torch.backends.cudnn.benchmark),
            "tf32_conv": bool(torch.backends.cudnn.allow_tf32),
            "tf32_matmul": bool(torch.backends.cuda.matmul.allow_tf32)}
