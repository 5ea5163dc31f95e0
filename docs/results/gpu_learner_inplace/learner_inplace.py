"""The option learners' step with Adam and the targets updated where the learners lie in their stacks.

E-Maze LDSC's real learner stacks (`make_train`; leaves [seeds, S, O, ...]) and each step the two
learners DSC-ICLR updates (a random running option (g, o) and its subgoal's global option (g, 0),
the second one's update off when o = 0), each on a random batch, two ways:
  today    every leaf gathered out of its stack, `ddpg.update`, every leaf scattered back
           (`LDSC._update_learners` with `option_learner_update=gather`, the default);
  inplace  `ddpg.update_slots` (`option_learner_update=in_place`): only the online and target
           networks gathered, for the losses, and Adam and the targets updated in place by a
           Pallas kernel per parameter (`ldsc_jax/learners/slot_update.py`).
`today_again` times the first form again at the end (how much the order itself moves a time). It
compares the learners after one chunk (at 16 seeds or fewer), times each (median of rounds) and
prints the programs' ops and bytes.
  python docs/results/gpu_learner_inplace/learner_inplace.py [--seeds 8,256] [--steps 50] [--hidden 64,64] [--interpret]
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from ldsc_jax.agents.config import ExperimentConfig, apply_overrides
from ldsc_jax.bench import hlo_stats
from ldsc_jax.bench.measure import cost_per_seed_step, device_name, host
from ldsc_jax.learners import ddpg
from ldsc_jax.learners.types import Transition
from ldsc_jax.train import make_train

K = 2


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", default="8")
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--hidden", default="400,300", help="the DDPG networks' widths (the paper's: 400,300)")
    parser.add_argument("--interpret", action="store_true", help="run the Pallas kernel in interpret mode (a CPU)")
    parser.add_argument("--json")
    args = parser.parse_args()
    config = apply_overrides(ExperimentConfig(method="ldsc", map="e_maze"), [f"ddpg.hidden=[{args.hidden}]"])
    print(f"host {host()} | device {device_name()} | jax {jax.__version__}", flush=True)
    rows = []
    for seeds in map(int, args.seeds.split(",")):
        rows += bench(config, seeds, args.steps, args.rounds, args.interpret, check=seeds <= 16)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


def bench(config, seeds: int, steps: int, rounds: int, interpret: bool, check: bool) -> list[dict]:
    trainer = make_train(config, seeds, chunk_steps=steps)
    learners = trainer.init(jax.random.PRNGKey(0)).learners      # [seeds, S, O, ...]
    S, O = learners.epsilon.shape[1:3]
    cfg = trainer.agent.ddpg_config
    assert cfg.actor_norm != "batch", "a BatchNorm actor's running averages are not handled here"
    obs_size, B = trainer.agent.obs_size, cfg.batch_size

    def inputs(key):
        """Per seed: slots (g, o) and (g, 0), their weights, whether each actor steps, batches [K, B]."""
        kg, ko, ka, kb = jax.random.split(key, 4)
        g = jax.random.randint(kg, (seeds,), 0, S)
        o = jax.random.randint(ko, (seeds,), 0, O)
        gs, os_ = jnp.stack([g, g], 1), jnp.stack([o, jnp.zeros_like(o)], 1)
        w = jnp.stack([jnp.ones(seeds), (o != 0).astype(jnp.float32)], 1)
        actor_step = jax.random.uniform(ka, (seeds, K)) > 0.1
        k1, k2, k3, k4 = jax.random.split(kb, 4)
        done = jax.random.bernoulli(k4, 0.05, (seeds, K, B))
        tr = Transition(obs=jax.random.normal(k1, (seeds, K, B, obs_size)),
                        action=jax.random.uniform(k2, (seeds, K, B, 2), minval=-1, maxval=1),
                        reward=jnp.where(done, 0.0, -1.0), discount=jnp.where(done, 0.0, 0.99),
                        next_obs=jax.random.normal(k3, (seeds, K, B, obs_size)))
        valid = (jax.random.uniform(jax.random.fold_in(kb, 1), (seeds, K, B)) > 0.2).astype(jnp.float32)
        return gs, os_, w, actor_step, tr, valid

    def today_step(stack, key):
        def seed(stack, gs, os_, w, actor_step, tr, valid):
            def one(g, o, weight, step, tr, valid):
                learner = jax.tree.map(lambda x: x[g, o], stack)
                return ddpg.update(learner, cfg, tr, valid * weight, step)[0]
            updated = jax.vmap(one)(gs, os_, w, actor_step, tr, valid)
            rows = jnp.where(w > 0, gs, S)
            return jax.tree.map(lambda x, y: x.at[rows, os_].set(y, mode="drop"), stack, updated)
        return jax.vmap(seed)(stack, *inputs(key))

    def inplace_step(stack, key):
        def seed(stack, gs, os_, w, actor_step, tr, valid):
            flat = jax.tree.map(lambda x: x.reshape((S * O,) + x.shape[2:]), stack)
            new = ddpg.update_slots(flat, cfg, gs * O + os_, tr, valid * w[:, None], actor_step, interpret)
            return jax.tree.map(lambda x: x.reshape((S, O) + x.shape[1:]), new)
        return jax.vmap(seed)(stack, *inputs(key))

    def chunk(step):
        return jax.jit(lambda s, key: jax.lax.scan(lambda s, k: (step(s, k), None), s, jax.random.split(key, steps))[0],
                       donate_argnums=0)

    key = jax.random.PRNGKey(7)
    fresh = lambda: jax.tree.map(jnp.copy, learners)
    forms = {"today": today_step, "inplace": inplace_step, "today_again": today_step}
    rows, ref = [], None
    for name, step in forms.items():
        try:
            compiled = chunk(step).lower(fresh(), key).compile()
        except Exception as err:                      # a form this backend cannot compile is a row too
            print(f"seeds {seeds:>4} {name:>11}: does not compile: {repr(err)[:400]}", flush=True)
            rows.append(dict(form=name, seeds=seeds, error=repr(err)[:3000], device=device_name()))
            continue
        out = compiled(fresh(), key)
        jax.block_until_ready(out)
        same, row_diffs = None, {}
        if check:
            if ref is None:
                ref = jax.tree.map(np.asarray, out)
            paths = [jax.tree_util.keystr(path) for path, _ in jax.tree_util.tree_flatten_with_path(out)[0]]
            diffs = [float(np.max(np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64))))
                     for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(ref))]
            same = dict(bitwise=all(d == 0 for d in diffs), max_abs_diff=max(diffs),
                        leaves_differing=sum(d > 0 for d in diffs), leaves=len(diffs))
            row_diffs = {path: d for path, d in zip(paths, diffs) if d > 0}
        state, seconds = out, []
        for _ in range(rounds):
            t0 = time.perf_counter()
            state = compiled(state, key)
            jax.block_until_ready(state)
            seconds.append(time.perf_counter() - t0)
        del state, out
        counts = hlo_stats.hlo_counts(compiled.as_text(), top=0)
        ms = float(np.median(seconds)) / steps * 1e3
        row = dict(form=name, seeds=seeds, steps=steps, ms_per_step=ms, rounds_s=seconds, device=device_name(),
                   same_as_today=same, leaf_diffs=row_diffs, **counts, **cost_per_seed_step(compiled, seeds))
        rows.append(row)
        first = next(r for r in rows if "ms_per_step" in r)["ms_per_step"]
        print(f"seeds {seeds:>4} {name:>11}: {ms:8.3f} ms/step ({ms / first:.2f}x today) | {row['ops_per_step']:,} ops, "
              f"{row['fusions']:,} fusions per step | {row['step_bytes'] / seeds / 2 ** 20:.1f} MiB per seed-step by "
              "the HLO (a kernel of our own counts as its whole operands)" + (f" | {same}" if same else ""), flush=True)
    return rows


if __name__ == "__main__":
    main()
