#!/usr/bin/env bash
# The option learners updated in place (`option_learner_update=in_place`: Adam and the targets by a
# Pallas kernel where the learners lie) beside today's gather-and-scatter, E-Maze LDSC with the
# paper's networks, at 8 and 256 seeds: the learners' step alone (`learner_inplace.py`), then the
# whole training step with the faster physics (`bench train --variant`), each pair in one process.
#   bash docs/results/gpu_learner_inplace/run.sh OUT
set -u
out=$1
mkdir -p "$out"
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
  python3 -c "import jax; print('jax', jax.__version__, jax.devices())"; } > "$out/gpu.txt" 2>&1
timeout 240 python3 docs/results/gpu_learner_inplace/learner_inplace.py --seeds 8,256 --steps 50 --rounds 3 \
  --json "$out/inplace.json" 2>&1 | grep --line-buffered -v bfc_allocator > "$out/inplace.log"
echo "inplace: rc ${PIPESTATUS[0]}" >> "$out/status.txt"
timeout 330 python3 -m experiments.bench train --map e_maze --method ldsc --seeds 8,256 --steps 50 \
  --set physics.unroll=true --set physics.jacobian=sparse --variant "in_place:option_learner_update=in_place" \
  --json "$out/train.json" 2>&1 | grep --line-buffered -v bfc_allocator > "$out/train.log"
echo "train: rc ${PIPESTATUS[0]}" >> "$out/status.txt"
