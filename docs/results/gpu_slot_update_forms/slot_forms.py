"""Can a learner be updated where it lies in its stack? One layer's Adam and target step, five ways.

Per seed a stack of 27 slots (E-Maze LDSC's 3 subgoals x 9 options) of one [402, 300] layer of the
paper's critic: its weights, Adam's two moments and the target weights, each [seeds, 27, N]. Each step
two slots per seed (distinct, chosen at random; the second one's update off in a quarter of the steps,
as when the global option itself runs) take Adam's step on a gradient and the target's soft update:
  gather_set   the slots gathered, updated, and scattered back (`.at[rows].set`, as the agent does);
  unique_set   the same scatter told its indices are unique (`unique_indices=True`);
  add_delta    the change scattered as an addition (`.at[rows].add(new - old)`; rounds differently);
  dus_loop     a loop over seeds and slots of `dynamic_slice` / `dynamic_update_slice` (no vmap; at
               16 seeds or fewer);
  pallas       a kernel of our own that reads and writes the slots in place (`input_output_aliases`),
               under `jax.vmap` over seeds as the agent would call it.
It checks each against gather_set, times each (median of rounds, one form after another) and prints
the compiled program's fusions and bytes per seed-step (`hlo_stats`). The least any form can move:
the four arrays read and written once and the gradient read, 9 x 4 x N bytes per slot.
  python docs/results/gpu_slot_update_forms/slot_forms.py [--seeds 8,256] [--steps 50] [--interpret]
"""

from __future__ import annotations

import argparse
import functools
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import pallas as pl

from ldsc_jax.bench import hlo_stats
from ldsc_jax.bench.measure import device_name, host

SLOTS, K = 27, 2
BLOCK = 1024
N = -(-402 * 300 // BLOCK) * BLOCK          # the layer, padded to whole blocks
B1, B2, EPS, LR, TAU = 0.9, 0.999, 1e-8, 1e-3, 0.01


def adam_target(p, m, v, t, g, bc1, bc2):
    """Adam's step (optax's order of operations) and the soft target update of one slot."""
    m = B1 * m + (1 - B1) * g
    v = B2 * v + (1 - B2) * (g * g)
    p = p - LR * ((m / bc1) / (jnp.sqrt(v / bc2) + EPS))
    t = TAU * p + (1 - TAU) * t
    return p, m, v, t


def slots_and_grads(key, seeds, step):
    """(ids [seeds, K] distinct slots, on [seeds, K] whether each updates, bias corrections [seeds, K])."""
    perm = jax.vmap(lambda k: jax.random.permutation(k, SLOTS)[:K])(jax.random.split(key, seeds))
    on = jnp.stack([jnp.ones(seeds, bool), jax.random.uniform(jax.random.fold_in(key, 1), (seeds,)) > 0.25], 1)
    count = (step + 1).astype(jnp.float32)
    bc = jnp.broadcast_to(jnp.stack([1 - B1 ** count, 1 - B2 ** count]), (seeds, K, 2))
    return perm.astype(jnp.int32), on, bc[..., 0], bc[..., 1]


def gather_set(stacks, g, ids, on, bc1, bc2, unique=False):
    def seed(stacks, g, ids, on, bc1, bc2):
        old = [x[ids] for x in stacks]
        new = adam_target(*[o for o in old], g, bc1[:, None], bc2[:, None])
        rows = jnp.where(on, ids, SLOTS)                 # out of bounds: dropped
        return [x.at[rows].set(y, mode="drop", unique_indices=unique) for x, y in zip(stacks, new)]
    return jax.vmap(seed)(stacks, g, ids, on, bc1, bc2)


def add_delta(stacks, g, ids, on, bc1, bc2):
    def seed(stacks, g, ids, on, bc1, bc2):
        old = [x[ids] for x in stacks]
        new = adam_target(*old, g, bc1[:, None], bc2[:, None])
        return [x.at[ids].add(jnp.where(on[:, None], y - o, 0.0), unique_indices=True)
                for x, y, o in zip(stacks, new, old)]
    return jax.vmap(seed)(stacks, g, ids, on, bc1, bc2)


def dus_loop(stacks, g, ids, on, bc1, bc2):
    seeds = g.shape[0]

    def body(i, stacks):
        s, k = i // K, i % K
        start = (s, ids[s, k], 0)
        old = [jax.lax.dynamic_slice(x, start, (1, 1, N)) for x in stacks]
        new = adam_target(*old, g[s, k][None, None], bc1[s, k], bc2[s, k])
        new = [jnp.where(on[s, k], y, o) for y, o in zip(new, old)]
        return [jax.lax.dynamic_update_slice(x, y, start) for x, y in zip(stacks, new)]
    return jax.lax.fori_loop(0, seeds * K, body, list(stacks))


def _kernel(ids_ref, on_ref, bc1_ref, bc2_ref, g_ref, p_in, m_in, v_in, t_in, p_ref, m_ref, v_ref, t_ref):
    del p_in, m_in, v_in, t_in                              # the same buffers as the outputs
    k, j = pl.program_id(0), pl.program_id(1)
    slot = ids_ref[k]
    cols = pl.ds(pl.multiple_of(j * BLOCK, BLOCK), BLOCK)

    @pl.when(on_ref[k] != 0)
    def _():
        new = adam_target(p_ref[slot, cols], m_ref[slot, cols], v_ref[slot, cols], t_ref[slot, cols],
                          g_ref[k, cols], bc1_ref[k], bc2_ref[k])
        for ref, x in zip((p_ref, m_ref, v_ref, t_ref), new):
            ref[slot, cols] = x


def pallas_inplace(stacks, g, ids, on, bc1, bc2, interpret=False):
    def seed(stacks, g, ids, on, bc1, bc2):
        call = pl.pallas_call(
            _kernel, grid=(K, N // BLOCK), out_shape=[jax.ShapeDtypeStruct(x.shape, x.dtype) for x in stacks],
            input_output_aliases={5 + i: i for i in range(4)}, interpret=interpret)
        return list(call(ids, on.astype(jnp.int32), bc1, bc2, g, *stacks))
    return jax.vmap(seed)(stacks, g, ids, on, bc1, bc2)


FORMS = {"gather_set": gather_set, "unique_set": functools.partial(gather_set, unique=True),
         "add_delta": add_delta, "dus_loop": dus_loop, "pallas": pallas_inplace,
         "gather_set_again": gather_set}          # the first form again: how much the order itself moves a time


def bench(seeds: int, steps: int, rounds: int, interpret: bool, check: bool) -> list[dict]:
    key = jax.random.PRNGKey(0)
    kp, kg = jax.random.split(key)
    base = jax.random.normal(kp, (seeds, SLOTS, N)) * 0.05
    grad = jax.random.normal(kg, (seeds, K, N)) * 0.01

    def start():
        return [base + 0.0, jnp.zeros_like(base), jnp.zeros_like(base), base * 1.0]

    def chunk(form):
        def run(stacks, grad, key):
            def step(stacks, i):
                ids, on, bc1, bc2 = slots_and_grads(jax.random.fold_in(key, i), seeds, i)
                return form(stacks, grad * (1.0 + 0.01 * i.astype(jnp.float32)), ids, on, bc1, bc2), None
            return jax.lax.scan(step, stacks, jnp.arange(steps))[0]
        return jax.jit(run, donate_argnums=0)

    forms = dict(FORMS)
    if interpret:
        forms["pallas"] = functools.partial(pallas_inplace, interpret=True)
        forms.pop("gather_set_again")
    if seeds > 16:      # each iteration may copy the whole stacks (the CPU program does): 512 per step at 256 seeds
        forms.pop("dus_loop")
    rows, ref = [], None
    for name, form in forms.items():
        try:
            compiled = chunk(form).lower(start(), grad, key).compile()
        except Exception as err:                    # a form this backend cannot compile is a row too
            print(f"seeds {seeds:>4} {name:>10}: does not compile: {repr(err)[:300]}", flush=True)
            rows.append(dict(form=name, seeds=seeds, error=repr(err)[:2000], device=device_name()))
            continue
        out = compiled(start(), grad, key)
        jax.block_until_ready(out)
        same = None
        if check:
            if ref is None:
                ref = [np.asarray(x) for x in out]
            diffs = [float(np.max(np.abs(np.asarray(a) - b))) for a, b in zip(out, ref)]
            same = dict(bitwise=all(d == 0 for d in diffs), max_abs_diff=max(diffs))
        state, seconds = out, []
        for _ in range(rounds):
            t0 = time.perf_counter()
            state = compiled(state, grad, key)
            jax.block_until_ready(state)
            seconds.append(time.perf_counter() - t0)
        del state, out
        counts = hlo_stats.hlo_counts(compiled.as_text(), top=0)
        ms = float(np.median(seconds)) / steps * 1e3
        least = 9 * 4 * N * K / 2 ** 20
        row = dict(form=name, seeds=seeds, steps=steps, ms_per_step=ms, rounds_s=seconds, device=device_name(),
                   least_mib_per_seed_step=least, same_as_gather_set=same, **counts)
        rows.append(row)
        mib = row["step_bytes"] / seeds / 2 ** 20 if row.get("step_bytes") else float("nan")
        first = next(r for r in rows if "ms_per_step" in r)["ms_per_step"]
        row["least_bytes_tb_per_s"] = least * 2 ** 20 * seeds / (ms * 1e-3) / 1e12
        print(f"seeds {seeds:>4} {name:>10}: {ms:8.3f} ms/step ({ms / first:.2f}x {rows[0]['form']}) | "
              f"{row['ops_per_step']:,} ops, {row['fusions']:,} fusions | {mib:.2f} MiB per seed-step by the HLO "
              f"(a kernel of our own counts as its whole operands) | the least traffic, {least:.2f} MiB, at "
              f"{row['least_bytes_tb_per_s']:.2f} TB/s" + (f" | {same}" if same else ""), flush=True)
    return rows


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", default="8")
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--interpret", action="store_true", help="run the Pallas kernel in interpret mode (a CPU)")
    parser.add_argument("--json")
    args = parser.parse_args()
    print(f"host {host()} | device {device_name()} | jax {jax.__version__}", flush=True)
    rows = []
    for seeds in map(int, args.seeds.split(",")):
        rows += bench(seeds, args.steps, args.rounds, args.interpret, check=seeds <= 16)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
