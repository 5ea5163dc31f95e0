#!/usr/bin/env bash
# The option learners' step (E-Maze LDSC, the paper's networks) as the agent does it beside Adam and
# the targets updated in place by a Pallas kernel, in one process, at 8 and 256 seeds:
# `learner_inplace.py`.
#   bash docs/results/gpu_learner_inplace/run.sh OUT
set -u
out=$1
mkdir -p "$out"
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
  python3 -c "import jax; print('jax', jax.__version__, jax.devices())"; } > "$out/gpu.txt" 2>&1
timeout 400 python3 docs/results/gpu_learner_inplace/learner_inplace.py --seeds 8,256 --steps 50 --rounds 3 \
  --json "$out/inplace.json" 2>&1 | grep --line-buffered -v bfc_allocator > "$out/inplace.log"
echo "inplace: rc ${PIPESTATUS[0]}" >> "$out/status.txt"
