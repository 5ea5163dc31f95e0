"""The option learners' step alone, in three memory layouts, side by side in one process.

E-Maze LDSC's real learner stacks (`make_train`, the paper's networks, leaves [seeds, S, O, ...]),
and each step the two learners that DSC-ICLR updates (a random running option (g, o) and its
subgoal's global option (g, 0)), each on a random batch, as `LDSC._update_learners` does:
  today  every leaf gathered out of its stack, `ddpg.update`, every leaf scattered back;
  rows   the float leaves of a learner as one row of a [seeds, S, O, P] array: one gather and
         one scatter, `ddpg.update` on the unflattened row, flattened again;
  flat   the same rows, and the update itself on flat vectors (each network one vector, Adam
         and the targets over it), the networks unflattened only inside the losses.
It checks that the three give the same learners (at 16 seeds or fewer), then times each (median of
rounds, one layout after another) and prints the compiled program's ops, fusions, bytes and FLOPs per seed-step.
  python docs/results/gpu_learner_layout/learner_layout.py [--seeds 8,256] [--steps 50] [--json F]
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
import jax.flatten_util
import optax

from ldsc_jax.agents.config import ExperimentConfig, apply_overrides
from ldsc_jax.bench import hlo_stats
from ldsc_jax.bench.measure import cost_per_seed_step, device_name, host, interleaved
from ldsc_jax.learners import ddpg
from ldsc_jax.learners.common import keep_if_no_data, select, weighted_mean
from ldsc_jax.learners.types import Transition
from ldsc_jax.train import make_train


class Layout:
    """Flattening of one learner's float leaves into a row; its int leaves stay leaves."""

    def __init__(self, learner):
        self.leaves, self.treedef = jax.tree.flatten(learner)
        self.floats = [i for i, x in enumerate(self.leaves) if x.dtype == jnp.float32]
        self.shapes = [self.leaves[i].shape for i in self.floats]
        self.sizes = [int(np.prod(s)) for s in self.shapes]

    def to_rows(self, stack, lead: int):
        leaves = jax.tree.leaves(stack)
        row = jnp.concatenate([leaves[i].reshape(leaves[i].shape[:lead] + (-1,)) for i in self.floats], -1)
        ints = [x for i, x in enumerate(leaves) if i not in self.floats]
        return row, ints

    def from_row(self, row, ints):
        parts = jnp.split(row, np.cumsum(self.sizes)[:-1], -1)
        leaves, it = [], iter(ints)
        pieces = iter(p.reshape(p.shape[:-1] + s) for p, s in zip(parts, self.shapes))
        for i in range(len(self.leaves)):
            leaves.append(next(pieces) if i in self.floats else next(it))
        return jax.tree.unflatten(self.treedef, leaves)


def flat_update(net_layouts, state, config: ddpg.DDPGConfig, batch: Transition, weight):
    """`ddpg.update` with each network one vector: state = dict of actor, critic, targets (flat),
    their Adam states (over the flat vectors) and n_updates."""
    actor_u, critic_u = net_layouts
    critic = ddpg._critic(config)
    actor_tx, critic_tx = ddpg._optimizers(config)
    mask = weight > 0
    td = ddpg.DDPGState(actor_params={"params": actor_u(state["target_actor"])}, critic_params=None,
                        target_actor_params={"params": actor_u(state["target_actor"])},
                        target_critic_params=critic_u(state["target_critic"]), actor_opt_state=None,
                        critic_opt_state=None, ou_noise=None, epsilon=None, n_updates=None)
    y = jax.lax.stop_gradient(ddpg.td_target(td, config, batch, mask))

    def critic_loss_fn(flat):
        q = critic.apply(critic_u(flat), batch.obs, batch.action)
        return weighted_mean(weight, (q - y) ** 2), q

    (_, q), grads = jax.value_and_grad(critic_loss_fn, has_aux=True)(state["critic"])
    updates, critic_opt = critic_tx.update(grads, state["critic_opt"], state["critic"])
    critic_flat = optax.apply_updates(state["critic"], updates)
    critic_params = critic_u(critic_flat)

    def actor_loss_fn(flat):
        z, _ = ddpg._actor_on_batch({"params": actor_u(flat)}, batch.obs, mask)
        mu = jnp.tanh(z)
        q_pi = critic.apply(critic_params, batch.obs, mu)
        penalty = config.action_l2 * jnp.mean(mu ** 2, axis=-1) + config.preact_l2 * jnp.mean(z ** 2, axis=-1)
        return weighted_mean(weight, penalty - q_pi)

    grads = jax.grad(actor_loss_fn)(state["actor"])
    updates, actor_opt = actor_tx.update(grads, state["actor_opt"], state["actor"])
    actor_flat = optax.apply_updates(state["actor"], updates)
    new = dict(actor=actor_flat, critic=critic_flat, actor_opt=actor_opt, critic_opt=critic_opt,
               target_actor=optax.incremental_update(actor_flat, state["target_actor"], config.tau),
               target_critic=optax.incremental_update(critic_flat, state["target_critic"], config.tau),
               n_updates=state["n_updates"] + 1)
    return keep_if_no_data(weight, new, state)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", default="8")
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--json")
    args = parser.parse_args()
    config = apply_overrides(ExperimentConfig(method="ldsc", map="e_maze"), [])
    print(f"host {host()} | device {device_name()}", flush=True)
    rows = []
    for seeds in map(int, args.seeds.split(",")):
        rows += bench(config, seeds, args.steps, args.rounds, check=seeds <= 16)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


def bench(config, seeds: int, steps: int, rounds: int, check: bool) -> list[dict]:
    trainer = make_train(config, seeds, chunk_steps=steps)
    learners = trainer.init(jax.random.PRNGKey(0)).learners      # [seeds, S, O, ...]
    S, O = learners.epsilon.shape[1:3]
    cfg = trainer.agent.ddpg_config
    obs_size, B = trainer.agent.obs_size, cfg.batch_size
    one = jax.tree.map(lambda x: x[0, 0, 0], learners)
    layout = Layout(one)

    def batches(key):                               # [seeds, 2, B, ...], rewards -1/0, discount 0.99/0
        ko, ka, kn, kd = jax.random.split(key, 4)
        done = jax.random.bernoulli(kd, 0.05, (seeds, 2, B))
        return Transition(obs=jax.random.normal(ko, (seeds, 2, B, obs_size)),
                          action=jax.random.uniform(ka, (seeds, 2, B, 2), minval=-1, maxval=1),
                          reward=jnp.where(done, 0.0, -1.0), discount=jnp.where(done, 0.0, 0.99),
                          next_obs=jax.random.normal(kn, (seeds, 2, B, obs_size)))

    def slots(key):                                 # (g, o) per seed: the running option and its global one
        kg, ko = jax.random.split(key)
        g = jax.random.randint(kg, (seeds,), 0, S)
        o = jax.random.randint(ko, (seeds,), 0, O)
        gs, os_ = jnp.stack([g, g], 1), jnp.stack([o, jnp.zeros_like(o)], 1)
        return gs, os_, jnp.stack([jnp.ones(seeds), (o != 0).astype(jnp.float32)], 1)

    def today_step(stack, key):
        gs, os_, w = slots(key)
        tr = batches(jax.random.fold_in(key, 1))

        def seed(stack, gs, os_, w, tr):
            def one(g, o, weight, tr):
                learner = jax.tree.map(lambda x: x[g, o], stack)
                return ddpg.update(learner, cfg, tr, jnp.full(B, weight))[0]
            updated = jax.vmap(one)(gs, os_, w, tr)
            rows = jnp.where(w > 0, gs, S)
            return jax.tree.map(lambda x, y: x.at[rows, os_].set(y, mode="drop"), stack, updated)
        return jax.vmap(seed)(stack, gs, os_, w, tr)

    def rows_step(packed, key):
        gs, os_, w = slots(key)
        tr = batches(jax.random.fold_in(key, 1))

        def seed(packed, gs, os_, w, tr):
            row_stack, ints = packed
            def one(g, o, weight, tr):
                learner = layout.from_row(row_stack[g, o], [x[g, o] for x in ints])
                new = ddpg.update(learner, cfg, tr, jnp.full(B, weight))[0]
                return layout.to_rows(new, 0)
            new_rows, new_ints = jax.vmap(one)(gs, os_, w, tr)
            r = jnp.where(w > 0, gs, S)
            return (row_stack.at[r, os_].set(new_rows, mode="drop"),
                    [x.at[r, os_].set(y, mode="drop") for x, y in zip(ints, new_ints)])
        return jax.vmap(seed)(packed, gs, os_, w, tr)

    # flat: networks and their Adam moments as vectors.
    _, actor_unravel = jax.flatten_util.ravel_pytree(one.actor_params["params"])
    _, critic_unravel = jax.flatten_util.ravel_pytree(one.critic_params)
    ravel = lambda tree: jax.flatten_util.ravel_pytree(tree)[0]
    actor_tx, critic_tx = ddpg._optimizers(cfg)

    def to_flat(learner):                            # one learner (no leading axes)
        a, c = ravel(learner.actor_params["params"]), ravel(learner.critic_params)
        a_adam, a_rest = learner.actor_opt_state
        c_decay, (c_adam, c_rest) = learner.critic_opt_state
        return dict(actor=a, critic=c, target_actor=ravel(learner.target_actor_params["params"]),
                    target_critic=ravel(learner.target_critic_params),
                    actor_opt=(a_adam._replace(mu=ravel(a_adam.mu), nu=ravel(a_adam.nu)), a_rest),
                    critic_opt=(c_decay, (c_adam._replace(mu=ravel(c_adam.mu), nu=ravel(c_adam.nu)), c_rest)),
                    n_updates=learner.n_updates)

    def flat_step(stack, key):
        gs, os_, w = slots(key)
        tr = batches(jax.random.fold_in(key, 1))

        def seed(stack, gs, os_, w, tr):
            def one(g, o, weight, tr):
                learner = jax.tree.map(lambda x: x[g, o], stack)
                return flat_update((actor_unravel, critic_unravel), learner, cfg, tr, jnp.full(B, weight))
            updated = jax.vmap(one)(gs, os_, w, tr)
            r = jnp.where(w > 0, gs, S)
            return jax.tree.map(lambda x, y: x.at[r, os_].set(y, mode="drop"), stack, updated)
        return jax.vmap(seed)(stack, gs, os_, w, tr)

    def flat_back(flat, like):                      # flat learner -> a DDPGState (for the equality check)
        a_adam, a_rest = flat["actor_opt"]
        c_decay, (c_adam, c_rest) = flat["critic_opt"]
        return like.replace(
            actor_params={"params": actor_unravel(flat["actor"])}, critic_params=critic_unravel(flat["critic"]),
            target_actor_params={"params": actor_unravel(flat["target_actor"])},
            target_critic_params=critic_unravel(flat["target_critic"]),
            actor_opt_state=(a_adam._replace(mu=actor_unravel(a_adam.mu), nu=actor_unravel(a_adam.nu)), a_rest),
            critic_opt_state=(c_decay, (c_adam._replace(mu=critic_unravel(c_adam.mu), nu=critic_unravel(c_adam.nu)),
                                        c_rest)),
            n_updates=flat["n_updates"])

    def chunk(step):
        return jax.jit(lambda s, key: jax.lax.scan(lambda s, k: (step(s, k), None), s, jax.random.split(key, steps))[0],
                       donate_argnums=0)

    to_flat_stack = jax.vmap(jax.vmap(jax.vmap(to_flat)))
    # The chunks donate their input: copies of whatever leaves are the learners' own (ints pass through).
    ints_copied = lambda tree: jax.tree.map(lambda x: x if x.dtype == jnp.float32 else jnp.copy(x), tree)
    starts = {"today": lambda: jax.tree.map(jnp.copy, learners),
              "rows": lambda: ints_copied(layout.to_rows(learners, 3)),
              "flat": lambda: ints_copied(to_flat_stack(learners))}
    steps_fn = {"today": today_step, "rows": rows_step, "flat": flat_step}
    key = jax.random.PRNGKey(7)
    names = list(starts)
    compiled = {name: chunk(steps_fn[name]).lower(starts[name](), key).compile() for name in names}
    same = {}
    if check:                                     # one chunk of each from the same learners, compared
        outs = {name: compiled[name](starts[name](), key) for name in names}
        ref = outs["today"]
        back = {"rows": layout.from_row(*outs["rows"]),
                "flat": jax.vmap(jax.vmap(jax.vmap(flat_back)))(outs["flat"], ref)}
        for name, got in back.items():
            diffs = [float(jnp.max(jnp.abs(a.astype(jnp.float32) - b.astype(jnp.float32))))
                     for a, b in zip(jax.tree.leaves(ref), jax.tree.leaves(got))]
            same[name] = dict(bitwise=all(d == 0 for d in diffs), max_abs_diff=max(diffs))
        del outs, ref, back

    def timed(name) -> list[float]:
        # Interleaving would hold every layout's learners at once; at 256 seeds each is ~28 GB.
        state = starts[name]()
        seconds = []
        for _ in range(rounds + 1):               # the first one warms
            t0 = time.perf_counter()
            state = compiled[name](state, key)
            jax.block_until_ready(state)
            seconds.append(time.perf_counter() - t0)
        del state
        return seconds[1:]

    rows = []
    for name in names:
        t = timed(name)
        counts = hlo_stats.hlo_counts(compiled[name].as_text(), top=0)
        ms = float(np.median(t)) / steps * 1e3
        row = dict(layout=name, seeds=seeds, steps=steps, ms_per_step=ms, rounds_s=t, device=device_name(),
                   **counts, **cost_per_seed_step(compiled[name], seeds), same_as_today=same.get(name))
        rows.append(row)
        base = rows[0]["ms_per_step"]
        print(f"seeds {seeds:>4} {name:>6}: {ms:8.3f} ms/step ({ms / base:.2f}x today; rounds "
              + " ".join(f"{x / steps * 1e3:.3f}" for x in t) + f") | {row['ops_per_step']:,} ops and "
              f"{row['fusions']:,} fusions per step, {row['step_bytes'] / seeds / 2 ** 20:.1f} MiB per seed-step "
              f"(hlo_stats), XLA's estimate {row['bytes_per_seed_step'] / 2 ** 20:.1f} MiB"
              + (f" | same learners as today: {same[name]}" if name in same else ""), flush=True)
    return rows

if __name__ == "__main__":
    main()
