import tempfile, sys
from pathlib import Path
import jax, numpy as np
from ldsc_jax.runs.hashes import hash_config, hash_spec
from ldsc_jax.runs.loop import run
from ldsc_jax.runs.restore import load
res = {}
for name, ov in [("default", ()), ("unroll", ("physics.unroll=true",))]:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "ldsc"
        run(hash_config("ldsc", overrides=ov), hash_spec(), out, progress=False)
        _, state, meta = load(out)
        res[name] = jax.tree_util.tree_flatten_with_path(state)[0]
for (p, a), (_, b) in zip(res["default"], res["unroll"]):
    a, b = np.asarray(a), np.asarray(b)
    if a.tobytes() != b.tobytes():
        d = np.abs(a.astype(float) - b.astype(float)).max() if a.dtype.kind in "fi" else "?"
        print(jax.tree_util.keystr(p), a.shape, a.dtype, "max diff", d, flush=True)
print("done")
