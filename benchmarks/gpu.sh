#!/usr/bin/env bash
# The first figures on a GPU machine, bounded to 5 minutes: device, versions, batch-1/32 forward latency,
# train images/s at 224 px batch 32 and compile times, JAX and the torch mirror (benchmarks/gpu.py).
#   bash benchmarks/gpu.sh            # the full run (under 5 minutes)
#   bash benchmarks/gpu.sh --quick    # the CPU smoke run
cd "$(dirname "$0")/.." || exit 1
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
exec timeout --kill-after=10 300 "${PYTHON:-python}" benchmarks/gpu.py "$@"
