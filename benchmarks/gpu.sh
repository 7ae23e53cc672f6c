#!/usr/bin/env bash
# The prepared GPU run (at most 8 minutes on an H100; benchmarks/gpu.py's module doc lists the
# parts): layer dtypes under bf16 autocast, splstm-vgg16 latency and training throughput against
# the paper's 5 ms on a Tesla P100, then every model family's GPU options (amp, channels_last,
# pinned workers, deterministic resume, DistributedDataParallel under torchrun --standalone,
# compile) in a few steps each. Every row is written to $OUT/gpu.json (or --json FILE) as soon as
# it exists: a failing part leaves a failure row and the run goes on; a kill keeps the rows so far.
# Needs python with a CUDA build of torch and numpy; eventpose is imported from src/ (no install).
# Merge the rows here with
#   python -m benchmarks.gpu --merge gpu.json --out BENCHMARKS.md
# On a CPU: bash benchmarks/gpu.sh --quick --device cpu
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
export PYTHONPATH="$PWD/src:$PWD${PYTHONPATH:+:$PYTHONPATH}"
"$PYTHON" -c 'import torch, numpy; print("torch", torch.__version__, "cuda", torch.cuda.is_available(), flush=True)'
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,memory.total,utilization.gpu --format=csv || true
# cuBLAS reads its workspace setting when the process first uses it: set here, the resume
# part's deterministic trainings can be bit for bit (eventpose's deterministic=true sets it too,
# in time for a training that is a process of its own)
export CUBLAS_WORKSPACE_CONFIG=${CUBLAS_WORKSPACE_CONFIG:-:4096:8}
# parts stop starting at 400 s; the hard limit leaves 70 s for the last one to end
if [ -n "${OUT:-}" ]; then
  exec timeout 470 "$PYTHON" -m benchmarks.gpu --budget-s 400 "$@" 2> >(tee "$OUT/gpu.log" >&2)
fi
exec timeout 470 "$PYTHON" -m benchmarks.gpu --budget-s 400 "$@"
