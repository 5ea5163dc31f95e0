cd "$(dirname "$0")/../../.."
for v in "base:" "noeigenmt:--xla_cpu_multi_thread_eigen=false" "noynn:--xla_cpu_experimental_ynn_fusion_type=" "noxnn:--xla_cpu_use_xnnpack=false" "nothunk:--xla_cpu_use_thunk_runtime=false" "conc:--xla_cpu_enable_concurrency_optimized_scheduler=true" "fast:--xla_cpu_enable_fast_math=true" ; do
  name=${v%%:*}; flags=${v#*:}
  echo "== $name $flags"
  XLA_FLAGS="$flags" timeout 400 python -m experiments.bench train --map far_key --method ldsc --seeds 5 --steps 500 \
    --set ddpg.hidden=[64,64] --set replay_capacity=20000 --set smdp_capacity=2000 2>&1 | grep -E "ms/step|Error|error" | cut -c1-250
done
