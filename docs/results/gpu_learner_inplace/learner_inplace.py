"""The option learners' step with Adam and the targets updated where the learners lie in their stacks.

E-Maze LDSC's real learner stacks (`make_train`; leaves [seeds, S, O, ...]) and each step the two
learners DSC-ICLR updates (a random running option (g, o) and its subgoal's global option (g, 0),
the second one's update off when o = 0), each on a random batch, two ways:
  today    every leaf gathered out of its stack, `ddpg.update`, every leaf scattered back
           (`LDSC._update_learners`);
  inplace  only the online and target networks gathered, for the losses; the gradients from them as
           `ddpg.update` takes them; then a Pallas kernel per leaf that reads each slot's weights,
           Adam moments and target where they lie and writes them back in place (the critic's step
           first, its new weights gathered again for the actor's loss, then the actor's).
A leaf's whole blocks of `BLOCK` floats go through the kernel and the rest (its tail, and every leaf
smaller than a block) through the same arithmetic in XLA. The arithmetic is optax's, operation for
operation, so on the CPU (`--interpret`, the kernel in Pallas's interpret mode) the two give the same
learners bit for bit. It times both (median of rounds) and prints the programs' ops and bytes.
  python docs/results/gpu_learner_inplace/learner_inplace.py [--seeds 8,256] [--steps 50] [--hidden 64,64] [--interpret]
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import pallas as pl

from ldsc_jax.agents.config import ExperimentConfig, apply_overrides
from ldsc_jax.bench import hlo_stats
from ldsc_jax.bench.measure import cost_per_seed_step, device_name, host
from ldsc_jax.learners import ddpg
from ldsc_jax.learners.common import weighted_mean
from ldsc_jax.learners.types import Transition
from ldsc_jax.train import make_train

BLOCK = 1024
K = 2


def adam_step(p, m, v, g, bc1, bc2, lr, eps, b1=0.9, b2=0.999, wd=None):
    """optax's (add_decayed_weights, then) adam and apply_updates on arrays, in its order of operations."""
    if wd is not None:
        g = g + wd * p
    m = (1 - b1) * g + b1 * m
    v = (1 - b2) * (g * g) + b2 * v
    u = (m / bc1) / (jnp.sqrt(v / bc2 + 0.0) + eps)
    return p + (-lr) * u, m, v


def polyak(p, t, tau, keep):
    """optax.incremental_update: tau * new + keep * old, keep = 1 - tau taken as optax takes it."""
    return tau * p + keep * t


def _slot_kernel(wd_on: bool):
    def kernel(slot_ref, step_ref, target_ref, scal_ref, g_ref, p_in, m_in, v_in, t_in, p_ref, m_ref, v_ref, t_ref):
        del p_in, m_in, v_in, t_in                       # the same buffers as the outputs
        k, j = pl.program_id(0), pl.program_id(1)
        slot = slot_ref[k]
        cols = pl.ds(pl.multiple_of(j * BLOCK, BLOCK), BLOCK)
        bc1, bc2, lr, eps, wd, tau, keep = (scal_ref[k, i] for i in range(7))

        @pl.when(step_ref[k] != 0)
        def _():
            p, m, v = adam_step(p_ref[slot, cols], m_ref[slot, cols], v_ref[slot, cols], g_ref[k, cols],
                                bc1, bc2, lr, eps, wd=wd if wd_on else None)
            p_ref[slot, cols], m_ref[slot, cols], v_ref[slot, cols] = p, m, v

        @pl.when(target_ref[k] != 0)
        def _():
            t_ref[slot, cols] = polyak(p_ref[slot, cols], t_ref[slot, cols], tau, keep)
    return kernel


def update_in_place(stacks, g, slots, step_on, target_on, scal, wd_on: bool, interpret: bool):
    """One leaf: stacks (p, m, v, t) [M, ...], g [K, ...]; slot k takes Adam's step where step_on[k]
    and its target's soft update where target_on[k]; scal [K, 7]: bc1, bc2, lr, eps, wd, tau, 1 - tau."""
    M, shape = stacks[0].shape[0], stacks[0].shape[1:]
    n = int(np.prod(shape))
    flat = [x.reshape(M, n) for x in stacks]
    g = g.reshape(K, n)
    full = n // BLOCK * BLOCK
    if full:
        call = pl.pallas_call(
            _slot_kernel(wd_on), grid=(K, full // BLOCK),
            out_shape=[jax.ShapeDtypeStruct(x.shape, x.dtype) for x in flat],
            input_output_aliases={5 + i: i for i in range(4)}, interpret=interpret)
        flat = list(call(slots, step_on.astype(jnp.int32), target_on.astype(jnp.int32), scal, g, *flat))
    if full < n:                                      # the tail in XLA: gathered, updated, scattered back
        tail = [x[slots, full:] for x in flat]
        col = lambda i: scal[:, i:i + 1]
        p, m, v = adam_step(tail[0], tail[1], tail[2], g[:, full:], col(0), col(1), col(2), col(3),
                            wd=col(4) if wd_on else None)
        on = step_on[:, None]
        p, m, v = (jnp.where(on, a, b) for a, b in zip((p, m, v), tail[:3]))
        t = jnp.where(target_on[:, None], polyak(p, tail[3], col(5), col(6)), tail[3])
        rows = jnp.where(step_on | target_on, slots, M)   # out of bounds: dropped
        flat = [x.at[rows, full:].set(y, mode="drop") for x, y in zip(flat, (p, m, v, t))]
    return [x.reshape((M,) + shape) for x in flat]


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

    critic = ddpg._critic(cfg)

    def inplace_step(stack, key):
        def seed(stack, gs, os_, w, actor_step, tr, valid):
            slots = gs * O + os_
            flat = jax.tree.map(lambda x: x.reshape((S * O,) + x.shape[2:]), stack)
            take = lambda tree: jax.tree.map(lambda x: x[slots], tree)
            weight = valid * w[:, None]
            has_data = jnp.sum(weight, 1) > 0
            c_adam = flat.critic_opt_state[1][0]
            a_adam = flat.actor_opt_state[0]

            def bias(count):                          # optax's bias corrections of the step about to be taken
                count = take(count) + 1
                return 1 - 0.9 ** count, 1 - 0.999 ** count

            def critic_grads(critic_params, target_actor, target_critic, tr, weight):
                state = ddpg.DDPGState(actor_params=None, critic_params=critic_params, target_actor_params=target_actor,
                                       target_critic_params=target_critic, actor_opt_state=None, critic_opt_state=None,
                                       ou_noise=None, epsilon=None, n_updates=None)
                y = jax.lax.stop_gradient(ddpg.td_target(state, cfg, tr, weight > 0))
                loss = lambda params: weighted_mean(weight, (critic.apply(params, tr.obs, tr.action) - y) ** 2)
                return jax.grad(loss)(critic_params)

            grads = jax.vmap(critic_grads)(take(flat.critic_params), take(flat.target_actor_params),
                                           take(flat.target_critic_params), tr, weight)
            bc1, bc2 = bias(c_adam.count)
            ones = jnp.ones(K)
            taus = [cfg.tau * ones, (1.0 - cfg.tau) * ones]
            scal = jnp.stack([bc1, bc2, cfg.critic_lr * ones, 1e-8 * ones, cfg.critic_weight_decay * ones, *taus], 1)
            leaves = lambda tree: jax.tree.leaves(tree)
            new_c = [update_in_place(list(x), g, slots, has_data, has_data, scal, True, interpret)
                     for x, g in zip(zip(leaves(flat.critic_params), leaves(c_adam.mu), leaves(c_adam.nu),
                                         leaves(flat.target_critic_params)), leaves(grads))]
            treedef = jax.tree.structure(flat.critic_params)
            critic_params = jax.tree.unflatten(treedef, [x[0] for x in new_c])

            def actor_grads(actor_params, critic_params, tr, weight):
                def loss(params):
                    z, _ = ddpg._actor_on_batch({"params": params}, tr.obs, weight > 0)
                    mu = jnp.tanh(z)
                    penalty = cfg.action_l2 * jnp.mean(mu ** 2, axis=-1) + cfg.preact_l2 * jnp.mean(z ** 2, axis=-1)
                    return weighted_mean(weight, penalty - critic.apply(critic_params, tr.obs, mu))
                return jax.grad(loss)(actor_params)

            grads = jax.vmap(actor_grads)(take(flat.actor_params["params"]), take(critic_params), tr, weight)
            bc1, bc2 = bias(a_adam.count)
            scal = jnp.stack([bc1, bc2, cfg.actor_lr * ones, cfg.actor_adam_eps * ones, 0 * ones, *taus], 1)
            steps_on = has_data & actor_step
            new_a = [update_in_place(list(x), g, slots, steps_on, has_data, scal, False, interpret)
                     for x, g in zip(zip(leaves(flat.actor_params["params"]), leaves(a_adam.mu), leaves(a_adam.nu),
                                         leaves(flat.target_actor_params["params"])), leaves(grads))]
            a_def = jax.tree.structure(flat.actor_params["params"])
            un = lambda d, xs, i: jax.tree.unflatten(d, [x[i] for x in xs])
            rows = jnp.where(has_data, slots, S * O)
            bump = lambda count, on: count.at[rows].add(on.astype(count.dtype), mode="drop")
            new = flat.replace(
                actor_params={**flat.actor_params, "params": un(a_def, new_a, 0)},
                critic_params=critic_params,
                target_actor_params={**flat.target_actor_params, "params": un(a_def, new_a, 3)},
                target_critic_params=un(treedef, new_c, 3),
                actor_opt_state=(a_adam._replace(count=bump(a_adam.count, steps_on), mu=un(a_def, new_a, 1),
                                                 nu=un(a_def, new_a, 2)),) + tuple(flat.actor_opt_state[1:]),
                critic_opt_state=(flat.critic_opt_state[0],
                                  (c_adam._replace(count=bump(c_adam.count, has_data), mu=un(treedef, new_c, 1),
                                                   nu=un(treedef, new_c, 2)),) + tuple(flat.critic_opt_state[1][1:])),
                n_updates=bump(flat.n_updates, has_data))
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
