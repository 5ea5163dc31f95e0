#!/usr/bin/env bash
# One layer's Adam and target step on two slots per seed of a stack, five ways side by side in one
# process (`slot_forms.py`), at 8 and 256 seeds: can a learner be updated where it lies?
#   bash docs/results/gpu_slot_update_forms/run.sh OUT
set -u
out=$1
mkdir -p "$out"
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
  python3 -c "import jax; print('jax', jax.__version__, jax.devices())"; } > "$out/gpu.txt" 2>&1
timeout 300 python3 docs/results/gpu_slot_update_forms/slot_forms.py --seeds 8,256 --steps 50 --rounds 3 \
  --json "$out/forms.json" 2>&1 | grep --line-buffered -v bfc_allocator > "$out/forms.log"
echo "forms: rc ${PIPESTATUS[0]}" >> "$out/status.txt"
