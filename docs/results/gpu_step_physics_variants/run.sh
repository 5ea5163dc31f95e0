#!/usr/bin/env bash
# The training step on one GPU under physics settings that remove kernels: the substeps, solver
# iterations and line search unrolled, the line search alone unrolled, and MuJoCo's sparse
# mass-matrix factorisation (plain array ops in place of the dense Cholesky's library calls).
# One process, all variants side by side in interleaved rounds, then the bare env at batch 8.
#   bash docs/results/gpu_step_physics_variants/run.sh OUT
set -u
out=$1
mkdir -p "$out"
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
  python3 -c "import jax; print('jax', jax.__version__, jax.devices())"; } > "$out/gpu.txt" 2>&1
timeout 440 python3 -m experiments.bench train --map e_maze --method ldsc --seeds 8 --steps 200 --rounds 3 \
  --variant unroll:physics.unroll=true --variant unroll_line_search:physics.unroll_line_search=true \
  --variant sparse:physics.jacobian=sparse \
  --json "$out/train.json" 2>&1 | grep -v bfc_allocator > "$out/train.log"
echo "train: rc ${PIPESTATUS[0]}" >> "$out/status.txt"
timeout 90 python3 -m experiments.bench env --map e_maze --batch 8 --steps 200 \
  --variant unroll:physics.unroll=true --variant sparse:physics.jacobian=sparse \
  --json "$out/env.json" 2>&1 | grep -v bfc_allocator > "$out/env.log"
echo "env: rc ${PIPESTATUS[0]}" >> "$out/status.txt"
