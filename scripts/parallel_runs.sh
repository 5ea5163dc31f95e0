#!/usr/bin/env bash
# Run many small training runs side by side on one many-core machine, each worker pinned to its
# own cores (JAX on the CPU), and gather their summaries: what the A/B studies in
# docs/RESULTS.md use.
#
#   scripts/parallel_runs.sh JOBS OUT [CORES_PER_RUN]
#
# JOBS: one run per line, "NAME ARGS...", ARGS passed to `python -m experiments.train` (without
# --out); blank lines and lines starting with # are skipped. Run NAME writes OUT/NAME, resuming
# it if it was interrupted and skipping it once finished; OUT/summaries.jsonl gets one line per
# finished run. Worker k of the nproc/CORES_PER_RUN workers takes lines k, k + workers, ...
set -uo pipefail
jobs=$1; out=$2; per=${3:-2}
mkdir -p "$out"
# The cores this script may use (its own affinity), CORES_PER_RUN to a worker.
mapfile -t cpus < <(python3 -c "import os; print(*sorted(os.sched_getaffinity(0)), sep='\n')")
workers=$(( ${#cpus[@]} / per )); [ "$workers" -ge 1 ] || workers=1
mapfile -t lines < <(grep -v -e '^\s*$' -e '^\s*#' "$jobs")

run_one() {   # CORES NAME ARGS...
  local cores=$1 name=$2; shift 2
  local platform=cpu
  case $name in gpu:*) platform=; name=${name#gpu:} ;; esac   # gpu:NAME runs on the accelerator
  [ -f "$out/$name/summary.json" ] && return 0
  if [ -f "$out/$name/config.json" ]; then set -- --resume; fi
  JAX_PLATFORMS=$platform taskset -c "$cores" python3 -m experiments.train "$@" --out "$out/$name" --no-progress \
    >> "$out/$name.log" 2>&1 || { echo "$name failed (see $out/$name.log)"; return 0; }
  python3 -c "import json,sys; s=json.load(open(sys.argv[1]+'/summary.json')); print(json.dumps(dict(name=sys.argv[2], **s)))" \
    "$out/$name" "$name" >> "$out/summaries.jsonl"
}

for (( k = 0; k < workers; k++ )); do
  (
    cores=$(IFS=,; echo "${cpus[*]:$(( k * per )):$per}")
    for (( j = k; j < ${#lines[@]}; j += workers )); do
      # shellcheck disable=SC2086
      run_one "$cores" ${lines[$j]}
    done
  ) &
done
wait
