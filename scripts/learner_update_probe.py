"""How the compiler fuses a step's learner updates out of their slots: a probe, not a test.

A training step takes the K = 2 DDPG learners it updates (the running option, its subgoal's
global option) out of each element's [subgoals, slots] table, takes an Adam step on them, moves
their targets and keeps the old values where the batch held no data, then writes them back.
On the CPU that moves about 36 passes over the two learners' parameters per layer where about
13 would do (docs/PERFORMANCE.md, session 15). This probe times and counts five formulations
of that one pattern on one [402, 300] layer (the critic's second layer of the paper networks),
so a GPU's fusion decides which one the learners get:

  today      vmapped over elements: gather (g, o), Adam, select the kept rows, scatter back
  drop       the same, the kept rows folded into the scatter's dropped rows instead of a select
  flat       one [elements x slots] table: a row gather, Adam, a row scatter with dropped rows
  flat_add   the same, written back as a scatter-add of the change
  no_slots   the floor: the K learners stored on their own (no gather, no scatter)

    python scripts/learner_update_probe.py [--elements 96] [--steps 50] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp

from experiments import hlo_stats

G, O, K, A, B, BATCH = 4, 5, 2, 402, 300, 64
B1, B2, LR, EPS, TAU = 0.9, 0.999, 1e-3, 1e-8, 0.01


def adam(p, m, v, t, g):
    m2 = B1 * m + (1 - B1) * g
    v2 = B2 * v + (1 - B2) * g * g
    p2 = p - LR * m2 / (jnp.sqrt(v2) + EPS)
    return p2, m2, v2, TAU * p2 + (1 - TAU) * t


def grad(p, x):
    return x.T @ jnp.tanh(x @ p) / BATCH


def today(slots, gi, oi, x, keep):
    def element(slots, gi, oi, x, keep):
        def learner(g, o, k):
            old = tuple(s[g, o] for s in slots)
            return tuple(jnp.where(k, a, b) for a, b in zip(adam(*old, grad(old[0], x)), old))
        new = jax.vmap(learner)(gi, oi, keep)
        return tuple(s.at[gi, oi].set(n, mode="drop") for s, n in zip(slots, new))
    return jax.vmap(element)(slots, gi, oi, x, keep)


def drop(slots, gi, oi, x, keep):
    def element(slots, gi, oi, x, keep):
        def learner(g, o):
            old = tuple(s[g, o] for s in slots)
            return adam(*old, grad(old[0], x))
        new = jax.vmap(learner)(gi, oi)
        rows = jnp.where(keep, gi, G)
        return tuple(s.at[rows, oi].set(n, mode="drop") for s, n in zip(slots, new))
    return jax.vmap(element)(slots, gi, oi, x, keep)


def _flat(slots, gi, oi, x, keep, add):
    n = slots[0].shape[0]
    flat = tuple(s.reshape((n * G * O, A, B)) for s in slots)
    idx = (jnp.arange(n)[:, None] * G * O + gi * O + oi).reshape(-1)
    rows = jnp.where(keep.reshape(-1), idx, n * G * O)
    old = tuple(f[idx] for f in flat)
    new = adam(*old, jax.vmap(grad)(old[0], jnp.repeat(x, K, axis=0)))
    out = tuple(f.at[rows].add(a - b, mode="drop") if add else f.at[rows].set(a, mode="drop")
                for f, a, b in zip(flat, new, old))
    return tuple(o.reshape(s.shape) for o, s in zip(out, slots))


def flat(slots, gi, oi, x, keep):
    return _flat(slots, gi, oi, x, keep, add=False)


def flat_add(slots, gi, oi, x, keep):
    return _flat(slots, gi, oi, x, keep, add=True)


def no_slots(learners, gi, oi, x, keep):
    def one(p, m, v, t, x, k):
        old = (p, m, v, t)
        return tuple(jnp.where(k, a, b) for a, b in zip(adam(*old, grad(p, x)), old))
    xs = jnp.broadcast_to(x[:, None], (x.shape[0], K) + x.shape[1:])
    return jax.vmap(jax.vmap(one))(*learners, xs, keep)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--elements", type=int, default=96)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args(argv)
    n, key = args.elements, jax.random.PRNGKey(0)
    g = jax.random.randint(key, (n,), 0, G)
    gi = jnp.stack([g, g], 1)                  # the running option's subgoal, twice
    oi = jnp.stack([jax.random.randint(jax.random.fold_in(key, 1), (n,), 1, O), jnp.zeros(n, jnp.int32)], 1)
    keep = jax.random.bernoulli(jax.random.fold_in(key, 2), 0.9, (n, K))
    x = jax.random.normal(jax.random.fold_in(key, 3), (n, BATCH, A))
    pass_bytes = K * A * B * 4                 # one pass over an element's K learners of this layer
    print(f"{jax.devices()[0].device_kind}: {n} elements, {G}x{O} slots, one [{A}, {B}] layer", flush=True)
    rows, results = [], {}
    for name, fn in [("today", today), ("drop", drop), ("flat", flat), ("flat_add", flat_add),
                     ("no_slots", no_slots)]:
        shape = (n, K, A, B) if name == "no_slots" else (n, G, O, A, B)
        state = tuple(jax.random.normal(jax.random.fold_in(key, 10 + i), shape) * 0.01 for i in range(4))
        state = state[:2] + (jnp.abs(state[2]),) + state[3:]           # second moments are not negative

        def chunk(s, gi, oi, x, keep, fn=fn):
            return jax.lax.scan(lambda s, _: (fn(s, gi, oi, x, keep), None), s, None, length=args.steps)[0]

        compiled = jax.jit(chunk, donate_argnums=0).lower(state, gi, oi, x, keep).compile()
        counts = hlo_stats.hlo_counts(compiled.as_text())
        state = compiled(state, gi, oi, x, keep)
        jax.block_until_ready(state)
        best = float("inf")
        for _ in range(3):
            t0 = time.perf_counter()
            state = compiled(state, gi, oi, x, keep)
            jax.block_until_ready(state)
            best = min(best, time.perf_counter() - t0)
        if name != "no_slots":
            results[name] = jax.tree.map(lambda a: float(jnp.abs(a).sum()), state)
        row = dict(variant=name, ms_per_step=best / args.steps * 1e3, ops_per_step=counts["ops_per_step"],
                   passes_per_element_step=(counts["step_bytes"] or 0) / n / pass_bytes,
                   gb_s=(counts["step_bytes"] or 0) / (best / args.steps) / 1e9)
        rows.append(row)
        print(f"{name:>9}: {row['ms_per_step']:7.3f} ms/step, {row['ops_per_step']:>4} ops/step, "
              f"{row['passes_per_element_step']:5.1f} passes per element-step (HLO), {row['gb_s']:7.1f} GB/s",
              flush=True)
    close = lambda a, b: all(abs(x - y) <= 1e-4 * abs(y) for x, y in zip(a, b))
    same = all(close(results[k], results["today"]) for k in ("drop", "flat", "flat_add"))
    print(f"drop, flat and flat_add end where today does (to 1e-4): {same}", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(dict(device=jax.devices()[0].device_kind, elements=args.elements, rows=rows,
                           same_state=same), f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
