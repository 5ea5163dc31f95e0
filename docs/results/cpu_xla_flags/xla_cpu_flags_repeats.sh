cd "$(dirname "$0")/../../.."
for f in "" "--xla_cpu_use_xnnpack=false" "--xla_cpu_use_thunk_runtime=false" "--xla_cpu_use_xnnpack=false --xla_cpu_multi_thread_eigen=false" "" "--xla_cpu_use_xnnpack=false" "--xla_cpu_use_thunk_runtime=false --xla_cpu_use_xnnpack=false"; do
  XLA_FLAGS="$f" timeout 500 python docs/results/cpu_xla_flags/time_chunks.py 2>&1 | grep -E "ms/step|Error"
done
