#!/usr/bin/env bash
# The option learners' step alone (E-Maze LDSC's two DDPG updates per step, the paper's networks) in
# three memory layouts side by side in one process, at 8 and 256 seeds: `learner_layout.py`.
#   bash docs/results/gpu_learner_layout/run.sh OUT
set -u
out=$1
mkdir -p "$out"
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
  python3 -c "import jax; print('jax', jax.__version__, jax.devices())"; } > "$out/gpu.txt" 2>&1
timeout 400 python3 docs/results/gpu_learner_layout/learner_layout.py --seeds 8,256 --steps 50 --rounds 3 \
  --json "$out/layouts.json" 2>&1 | grep -v bfc_allocator > "$out/layouts.log"
echo "layouts: rc ${PIPESTATUS[0]}" >> "$out/status.txt"
