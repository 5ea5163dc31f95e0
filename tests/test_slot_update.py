"""Learners updated where they lie in their slot stacks (`slot_update`, `ddpg.update_slots`, the
agent's `option_learner_update=in_place`) against optax and against gathering, `ddpg.update` and
scattering back. On the CPU the Pallas kernel runs in interpret mode."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import envs_mjx
from ldsc_jax.agents.config import LDSCConfig
from ldsc_jax.agents.ldsc import LDSC
from ldsc_jax.learners import ddpg, slot_update
from ldsc_jax.learners.ddpg import DDPGConfig
from ldsc_jax.learners.types import Transition
from ldsc_jax.tree import load_env_tree
from tests.test_agent import small_config


def leaf_diffs(a, b) -> list[float]:
    return [float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64))))
            for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b))]


def test_slot_update_is_optax_adam_and_the_soft_update_on_the_chosen_slots_only():
    M, n = 4, slot_update.BLOCK + 37                  # a whole block through the kernel and a tail through XLA
    keys = jax.random.split(jax.random.PRNGKey(0), 5)
    p, t, g = (jax.random.normal(k, s) for k, s in zip(keys, [(M, n), (M, n), (2, n)]))
    m, v = jax.random.normal(keys[3], (M, n)) * 0.1, jnp.abs(jax.random.normal(keys[4], (M, n))) * 0.01
    count = jnp.array([0, 3, 7, 1], jnp.int32)
    slots, step_on, target_on = jnp.array([2, 0]), jnp.array([True, False]), jnp.array([True, True])
    lr, eps, tau, wd = 1e-3, 1e-8, 0.01, 0.01
    scal = slot_update.scalars(count[slots], lr, eps, tau, wd)
    new = slot_update.update_slots([p, m, v, t], g, slots, step_on, target_on, scal, weight_decay=True, interpret=True)

    tx = optax.chain(optax.add_decayed_weights(wd), optax.adam(lr, eps=eps))
    state = (optax.EmptyState(), (optax.ScaleByAdamState(count=count[2], mu=m[2], nu=v[2]), optax.EmptyState()))
    updates, state = tx.update(g[0], state, p[2])
    p2 = optax.apply_updates(p[2], updates)
    expect = {2: (p2, state[1][0].mu, state[1][0].nu, optax.incremental_update(p2, t[2], tau))}
    expect[0] = (p[0], m[0], v[0], optax.incremental_update(p[0], t[0], tau))       # only its target moves
    for slot, arrays in expect.items():
        for got, want in zip(new, arrays):
            np.testing.assert_allclose(got[slot], want, rtol=1e-6, atol=1e-7)
    for slot in (1, 3):                               # not chosen: untouched
        for got, old in zip(new, (p, m, v, t)):
            np.testing.assert_array_equal(got[slot], old[slot])


@pytest.fixture(scope="module")
def stack_and_batches():
    config = DDPGConfig(hidden=(40, 30), batch_size=8)
    M, K, B, D = 5, 2, 8, 4
    stack = jax.vmap(lambda k: ddpg.init(k, config, D, 2))(jax.random.split(jax.random.PRNGKey(0), M))

    def batch(i):
        k = jax.random.split(jax.random.PRNGKey(i), 3)
        return Transition(obs=jax.random.normal(k[0], (K, B, D)), reward=-jnp.ones((K, B)),
                          action=jax.random.uniform(k[1], (K, B, 2), minval=-1, maxval=1),
                          discount=jnp.full((K, B), 0.99), next_obs=jax.random.normal(k[2], (K, B, D)))
    # (slots, the second slot's weight, whether each actor steps): a slot twice, one without data, a critic-only step
    steps = [((1, 3), 1.0, (True, True)), ((3, 0), 0.0, (True, False)), ((1, 4), 1.0, (False, True))]
    return config, stack, [(jnp.array(s), batch(i + 1), jnp.stack([jnp.ones(B), jnp.full(B, w)]), jnp.array(a))
                           for i, (s, w, a) in enumerate(steps)]


def gathered_updates(config, stack, slots, batch, weight, actor_step):
    new = jax.vmap(lambda s, tr, w, a: ddpg.update(jax.tree.map(lambda x: x[s], stack), config, tr, w, a)[0])(
        slots, batch, weight, actor_step)
    rows = jnp.where(jnp.sum(weight, -1) > 0, slots, stack.n_updates.shape[0])
    return jax.tree.map(lambda x, y: x.at[rows].set(y, mode="drop"), stack, new)


def test_update_slots_is_gathering_update_and_scattering_back(stack_and_batches):
    config, stack, steps = stack_and_batches
    gathered = jax.jit(lambda s, *a: gathered_updates(config, s, *a))
    in_place = jax.jit(lambda s, *a: ddpg.update_slots(s, config, *a, interpret=True))
    a = b = stack
    for i, step in enumerate(steps):
        a, b = gathered(a, *step), in_place(b, *step)
        assert max(leaf_diffs(a, b)) < 1e-6, i                      # the soft updates round differently
        for field in ("n_updates",):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
        for x, y in zip(ddpg._adam_states(a), ddpg._adam_states(b)):
            np.testing.assert_array_equal(x.count, y.count)
        if i == 0:                              # from the same learners: the same networks and moments
            for field in ("actor_params", "critic_params"):
                assert max(leaf_diffs(getattr(a, field), getattr(b, field))) == 0, field
            for x, y in zip(ddpg._adam_states(a), ddpg._adam_states(b)):
                assert max(leaf_diffs((x.mu, x.nu), (y.mu, y.nu))) == 0
    untouched = jax.tree.map(lambda x: x[2], b), jax.tree.map(lambda x: x[2], stack)   # slot 2 never chosen
    assert max(leaf_diffs(*untouched)) == 0
    # The critic-only step (slot 1 of the last step) kept slot 1's actor from the first step.
    after_first = in_place(stack, *steps[0])
    np.testing.assert_array_equal(jax.tree.leaves(b.actor_params)[0][1], jax.tree.leaves(after_first.actor_params)[0][1])
    assert int(b.actor_opt_state[0].count[1]) == 1 and int(b.critic_opt_state[1][0].count[1]) == 2


@pytest.mark.parametrize("option", [0, 1])
def test_the_agents_in_place_learners_step_as_the_gathered_ones(option):
    config = small_config(gamma=0.9)
    env = envs_mjx.make(config.map)
    tree = load_env_tree(env, config.tree)
    agents = {mode: LDSC(dataclasses.replace(config.agent, option_learner_update=mode), env, tree)
              for mode in ("gather", "in_place")}
    state = jax.jit(agents["gather"].init)(jax.random.PRNGKey(0))
    state = jax.jit(lambda s: jax.lax.scan(lambda s, _: agents["gather"].step(s), s, None, length=200)[0])(state)
    init = jnp.ones(state.options.trained.shape, bool)
    args = (state.learners, state.option_data, state.options, state.replay, jnp.int32(0), jnp.int32(option), init,
            jax.random.PRNGKey(3))
    out = {mode: jax.jit(agent._update_learners)(*args) for mode, agent in agents.items()}
    diffs = leaf_diffs(out["gather"], out["in_place"])
    assert max(diffs) < 1e-6
    changed = leaf_diffs(out["gather"], state.learners)
    assert max(changed) > 1e-4                        # the step did update some learner
    np.testing.assert_array_equal(out["gather"].n_updates, out["in_place"].n_updates)


def test_in_place_learners_refuse_a_batch_norm_actor():
    with pytest.raises(ValueError, match="option_learner_update=in_place.*actor_norm"):
        LDSCConfig(option_learner_update="in_place", ddpg=DDPGConfig(actor_norm="batch"))


def test_the_kernel_lowers_for_a_gpu_as_one_triton_call_over_slots_and_blocks():
    """Lowered for CUDA on this CPU: the paper critic's [402, 300] layer becomes one Triton kernel
    with a program per (slot, whole block), updating its four arrays in place. (Pallas's default GPU
    backend, Mosaic GPU, would stage every array whole in shared memory and does not lower.)"""
    M, K, shape = 27, 2, (402, 300)
    f32 = lambda *s: jax.ShapeDtypeStruct(s, jnp.float32)
    args = [f32(M, *shape)] * 4 + [f32(K, *shape), jax.ShapeDtypeStruct((K,), jnp.int32),
                                   jax.ShapeDtypeStruct((K,), jnp.bool_), jax.ShapeDtypeStruct((K,), jnp.bool_),
                                   f32(K, len(slot_update.SCALARS))]
    update = lambda p, m, v, t, *rest: slot_update.update_slots([p, m, v, t], *rest, weight_decay=True,
                                                                 interpret=False)
    text = jax.jit(update).trace(*args).lower(lowering_platforms=("cuda",)).as_text()
    calls = [line for line in text.splitlines() if "stablehlo.custom_call" in line]
    assert len(calls) == 1 and "@__gpu$xla.gpu.triton" in calls[0]
    assert f"grid_x = {K} : i32, grid_y = {402 * 300 // slot_update.BLOCK} : i32" in calls[0]
    assert "output_operand_aliases" in calls[0] and calls[0].count("stablehlo.output_operand_alias") == 4


def test_the_agents_in_place_step_lowers_for_a_gpu(monkeypatch):
    """The whole LDSC step of two vmapped seeds with `in_place` lowered for CUDA on this CPU: each
    learner parameter of at least a block goes through the Triton kernel."""
    real = slot_update.update_slots
    monkeypatch.setattr(slot_update, "update_slots", lambda *args: real(*args[:7], interpret=False))
    config = small_config()
    env = envs_mjx.make(config.map)
    agent = LDSC(dataclasses.replace(config.agent, option_learner_update="in_place"), env, load_env_tree(env, config.tree))
    state = jax.eval_shape(jax.vmap(agent.init), jax.random.split(jax.random.PRNGKey(0), 2))
    text = jax.jit(lambda s: jax.vmap(agent.step)(s)[0]).trace(state).lower(lowering_platforms=("cuda",)).as_text()
    kernels = text.count("stablehlo.custom_call @__gpu$xla.gpu.triton")
    leaves = jax.tree.leaves((state.learners.critic_params, state.learners.actor_params["params"]))
    assert kernels == sum(int(np.prod(x.shape[3:])) >= slot_update.BLOCK for x in leaves) > 0
