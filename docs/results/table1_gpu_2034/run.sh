#!/usr/bin/env bash
# One invocation of a Table I GPU row (the paper's [400, 300] networks, seeds 2034-2041, the CPU
# table's budgets and evaluation): the sweep runs for at most SECONDS (then stops at its last
# checkpoint), a later call with the same MAP and METHODS resumes it. OUT gets gpu.txt, the log, and
# the run's small files as one tarball (the table's export once it has finished, its raw logs
# before). The physics are unrolled and use the sparse factorisation (docs/PERFORMANCE.md: 0.59x
# the default's step on an H200, the same physics to float rounding).
#   bash docs/results/table1_gpu_2034/run.sh OUT SECONDS MAP METHODS
set -u
out=$1; secs=$2; map=$3; methods=$4
run=runs/gpu_table1_2034/$map
mkdir -p "$out"; rm -f "$out"/*.tar.gz
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
  python3 -c "import jax; print('jax', jax.__version__, jax.devices())"; } > "$out/gpu.txt" 2>&1
if [ -f "$run/sweep.json" ]; then
  args=(--out "$run" --resume)
else
  args=(--preset paper --maps "$map" --methods "$methods" --seed 2034 --eval-every 50 --eval-episodes 10
        --checkpoint-every 10 --set physics.unroll=true --set physics.jacobian=sparse --out "$run")
fi
echo "== $(date -u) ${args[*]}" >> "$out/sweep.log"
timeout --signal=TERM --kill-after=60 "$secs" python3 -m experiments.sweep "${args[@]}" --no-progress 2>&1 \
  | grep -v bfc_allocator >> "$out/sweep.log"
echo "sweep: rc ${PIPESTATUS[0]}" >> "$out/status.txt"
rm -rf "$out/export"
if python3 -m experiments.table "$run" --export "$out/export" > "$out/table.log" 2>&1 && ls "$out"/export/*/ >/dev/null 2>&1; then
  tar czf "$out/export.tar.gz" -C "$out" export
else
  tar czf "$out/raw.tar.gz" --exclude=checkpoints --exclude=.lock "$run"
fi
rm -rf "$out/export"
