#!/usr/bin/env bash
# The sharded design iteration on CUDA (NCCL, one rank per GPU), in one call of under 10 minutes:
# a 32768² hologram iteration (field + gradient + litho model) on every GPU count from 1 to the
# devices present (1, 2, 4, ...; a count that runs out of memory is recorded as failed), the same
# at 16384², then the 8192² imaging iteration; prints the JSON it writes.
#   bash benchmarks/bench_sharded_gpu.sh [results.json]
# The published figure to set beside it: 214 ms for a 32768² field and its phase gradient on one H100.
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-benchmarks/results/sharded_cuda.json}"
gpus=$(python -c "import torch; print(torch.cuda.device_count())")
if [ "$gpus" -lt 1 ]; then echo "bench_sharded_gpu.sh: no CUDA device here" >&2; exit 2; fi
ranks=""; p=1; while [ "$p" -le "$gpus" ]; do ranks="$ranks $p"; p=$((p * 2)); done
timeout 300 python benchmarks/bench_sharded.py --device cuda --size 32768 --ranks $ranks --kinds hologram \
    --steps 3 --output "$out"
timeout 120 python benchmarks/bench_sharded.py --device cuda --size 16384 --ranks $ranks --kinds hologram \
    --steps 3 --output "$out"
timeout 120 python benchmarks/bench_sharded.py --device cuda --size 8192 --ranks 1 --kinds imaging \
    --steps 3 --output "$out"
cat "$out"
