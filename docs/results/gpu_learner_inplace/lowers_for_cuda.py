"""Lower the in-place learner update for CUDA on a machine without a GPU, and count its kernels.

  python docs/results/gpu_learner_inplace/lowers_for_cuda.py kernel
      `slot_update.update_slots` on one [402, 300] layer of 27 slots, two of them updated (needs only
      jax: the module is loaded from its file, so a bare Python with another jax can check it);
  python docs/results/gpu_learner_inplace/lowers_for_cuda.py agent --seeds 8,256
      two env steps of E-Maze LDSC with the paper's networks and `option_learner_update=in_place`,
      the seeds vmapped, as the training chunk runs them.
Prints, per program, the custom calls of the CUDA lowering (a Triton kernel is
`__gpu$xla.gpu.triton`) and, for the kernel, its grid. Lowering for CUDA runs Pallas's Triton
lowering; what stays unchecked is Triton's compilation to the GPU's code and the run itself.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import re
import time
from collections import Counter
from pathlib import Path

import jax
import jax.numpy as jnp

ROOT = Path(__file__).resolve().parents[3]


def gpu_target():
    """A context naming an H200 as the target where this jax's Triton lowering asks for one."""
    AbstractDevice = getattr(jax.sharding, "AbstractDevice", None)
    if AbstractDevice is None:
        return contextlib.nullcontext()
    device = AbstractDevice(device_kind="NVIDIA H200", num_cores=None, platform="cuda")
    return jax.sharding.use_abstract_mesh(jax.sharding.AbstractMesh((1,), ("x",), abstract_device=device))


def lower(fn, *args) -> tuple[str, float]:
    t0 = time.perf_counter()
    with gpu_target():
        text = jax.jit(fn).trace(*args).lower(lowering_platforms=("cuda",)).as_text()
    return text, time.perf_counter() - t0


def report(name: str, text: str, seconds: float) -> None:
    calls = Counter(re.findall(r"stablehlo.custom_call @([\w$.]+)", text))
    grids = re.findall(r"grid_x = (\d+) : i32, grid_y = (\d+) : i32, grid_z = (\d+)", text)
    print(f"{name}: lowered for cuda in {seconds:.1f} s | custom calls {dict(calls)} | Triton grids "
          f"{[tuple(map(int, g)) for g in grids]}", flush=True)


def kernel() -> None:
    spec = importlib.util.spec_from_file_location("slot_update", ROOT / "ldsc_jax/learners/slot_update.py")
    slot_update = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(slot_update)
    M, K, shape = 27, 2, (402, 300)
    f32 = lambda *s: jax.ShapeDtypeStruct(s, jnp.float32)
    flags = jax.ShapeDtypeStruct((K,), jnp.bool_)
    args = [f32(M, *shape)] * 4 + [f32(K, *shape), jax.ShapeDtypeStruct((K,), jnp.int32), flags, flags,
                                   f32(K, len(slot_update.SCALARS))]
    update = lambda p, m, v, t, *rest: slot_update.update_slots([p, m, v, t], *rest, weight_decay=True, interpret=False)
    report(f"one [402, 300] layer, {M} slots, {K} updated", *lower(update, *args))


def agent(seeds: list[int]) -> None:
    import envs_mjx
    from ldsc_jax.agents.config import ExperimentConfig, apply_overrides
    from ldsc_jax.agents.ldsc import LDSC
    from ldsc_jax.learners import slot_update
    from ldsc_jax.tree import load_env_tree

    real = slot_update.update_slots              # the agent picks interpret mode off a GPU: not here
    slot_update.update_slots = lambda *args: real(*args[:7], interpret=False)
    config = apply_overrides(ExperimentConfig(method="ldsc", map="e_maze"),
                             ["ddpg.hidden=[400,300]", "option_learner_update=in_place"])
    env = envs_mjx.make(config.map, time_limit=config.time_limit, physics=config.physics)
    ldsc = LDSC(config.agent, env, load_env_tree(env, config.tree))
    two_steps = lambda s: jax.lax.scan(lambda s, _: (jax.vmap(ldsc.step)(s)[0], None), s, None, length=2)[0]
    for n in seeds:
        state = jax.eval_shape(jax.vmap(ldsc.init), jax.random.split(jax.random.PRNGKey(0), n))
        report(f"E-Maze LDSC, {n} seeds, two env steps", *lower(two_steps, state))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("what", choices=["kernel", "agent"])
    parser.add_argument("--seeds", default="8,256")
    args = parser.parse_args()
    print(f"jax {jax.__version__} | backend {jax.default_backend()}", flush=True)
    kernel() if args.what == "kernel" else agent([int(s) for s in args.seeds.split(",")])


if __name__ == "__main__":
    main()
