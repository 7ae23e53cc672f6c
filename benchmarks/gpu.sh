#!/usr/bin/env bash
# The prepared GPU run (at most 8 minutes on an H100): splstm-vgg16 training throughput (bf16
# autocast, and fp32) and batch-1 inference latency against the paper's 5 ms on a Tesla P100.
# Needs python with a CUDA build of torch and numpy; eventpose is imported from src/ (no install).
# Rows go to $OUT/gpu.json (or --json FILE); merge them here with
#   python -m benchmarks.gpu --merge gpu.json --out BENCHMARKS.md
# On a CPU: bash benchmarks/gpu.sh --quick --device cpu
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
export PYTHONPATH="$PWD/src:$PWD${PYTHONPATH:+:$PYTHONPATH}"
"$PYTHON" -c 'import torch, numpy; print("torch", torch.__version__, "cuda", torch.cuda.is_available(), flush=True)'
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,memory.total,utilization.gpu --format=csv || true
exec timeout 470 "$PYTHON" -m benchmarks.gpu "$@"
