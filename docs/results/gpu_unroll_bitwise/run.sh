#!/usr/bin/env bash
# Training hashes (the test room, 2 seeds, 12 episodes) of LDSC on one GPU with the default
# physics and with physics.unroll=true, each printed as scripts/training_hashes.py prints it.
#   bash docs/results/gpu_unroll_bitwise/run.sh OUT
set -u
out=$1
mkdir -p "$out"
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
  python3 -c "import jax; print('jax', jax.__version__, jax.devices())"; } > "$out/gpu.txt" 2>&1
timeout 200 python3 scripts/training_hashes.py --methods ldsc > "$out/default.txt" 2> "$out/default.log"
echo "default: rc $?" >> "$out/status.txt"
timeout 320 python3 scripts/training_hashes.py --methods ldsc --set physics.unroll=true > "$out/unroll.txt" 2> "$out/unroll.log"
echo "unroll: rc $?" >> "$out/status.txt"
