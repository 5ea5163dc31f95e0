"""The quick preset (far_key LDSC, 5 seeds, [64, 64]): two chunks of 500 steps to warm up, then
the best and median ms per step of 4 more; the state after the warm-up hashed (equal hashes:
bitwise the same training) under each XLA CPU flag setting; run by xla_cpu_flags_repeats.sh."""
import sys, time, hashlib, os
import numpy as np, jax, jax.numpy as jnp
from ldsc_jax.agents.config import ExperimentConfig, apply_overrides
from ldsc_jax.train import make_train
ov = ["ddpg.hidden=[64,64]", "replay_capacity=20000", "smdp_capacity=2000"]
config = apply_overrides(ExperimentConfig(method="ldsc", map="far_key"), ov)
steps = 500
tr = make_train(config, 5, chunk_steps=steps)
s = tr.init(jax.random.PRNGKey(0))
t0 = time.perf_counter()
for _ in range(2):
    s, _ = tr.train_chunk(s)
jax.block_until_ready(s.env_steps); c = time.perf_counter() - t0
h = hashlib.sha1(b"".join(np.asarray(x).tobytes() for x in jax.tree.leaves(s.agent if hasattr(s, "agent") else s))).hexdigest()[:12]
ts = []
for _ in range(4):
    t0 = time.perf_counter(); s, _ = tr._chunk(s, tr.problems); jax.block_until_ready(s.env_steps); ts.append((time.perf_counter() - t0) / steps * 1e3)
print(f"{os.environ.get('XLA_FLAGS','')!r:70} first2 {c:6.1f}s  ms/step best {min(ts):.2f} median {sorted(ts)[2]:.2f}  state {h}", flush=True)
