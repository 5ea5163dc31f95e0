"""Behaviour tests for the DDPG / DQN learners and the replay buffer."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ldsc_jax import replay
from ldsc_jax.learners import ddpg, dqn
from ldsc_jax.learners.types import SMDPTransition, Transition

SMALL_DDPG = ddpg.DDPGConfig(hidden=(8, 8), preact_l2=0.0)   # the plain DDPG losses (the penalty: its own test)
SMALL_DQN = dqn.DQNConfig(hidden=(8,))

# Eager updates dispatch op by op (slow on small CPUs); compile once per config and shape.
ddpg_init = jax.jit(ddpg.init, static_argnums=(1, 2, 3))
dqn_init = jax.jit(dqn.init, static_argnums=(1, 2, 3))
ddpg_update = jax.jit(ddpg.update, static_argnums=1)
dqn_update = jax.jit(dqn.update, static_argnums=1)


def assert_trees_close(a, b, atol=1e-5):
    jax.tree.map(lambda x, y: np.testing.assert_allclose(x, y, atol=atol, rtol=1e-5), a, b)


def np_dense_stack(layers, x, stats=None):
    """ReLU MLP forward in numpy from flax params {"Dense_i": {kernel, bias}}, with each hidden
    layer's LayerNorm_i (flax: eps 1e-6) or BatchNorm_i (running averages from `stats`) if present."""
    n = sum(k.startswith("Dense_") for k in layers)
    for i in range(n):
        x = x @ np.asarray(layers[f"Dense_{i}"]["kernel"]) + np.asarray(layers[f"Dense_{i}"]["bias"])
        if i < n - 1:
            x = np.maximum(x, 0.0)
            if f"LayerNorm_{i}" in layers:
                ln = layers[f"LayerNorm_{i}"]
                mean, var = x.mean(-1, keepdims=True), x.var(-1, keepdims=True)
                x = (x - mean) / np.sqrt(var + 1e-6) * np.asarray(ln["scale"]) + np.asarray(ln["bias"])
            if f"BatchNorm_{i}" in layers:
                bn, avg = layers[f"BatchNorm_{i}"], stats[f"BatchNorm_{i}"]
                x = (x - np.asarray(avg["mean"])) / np.sqrt(np.asarray(avg["var"]) + 1e-5)
                x = x * np.asarray(bn["scale"]) + np.asarray(bn["bias"])
    return x


def np_actor(params, obs):
    stats = params.get("batch_stats", {}).get("MLP_0")
    return np.tanh(np_dense_stack(params["params"]["MLP_0"], obs, stats))


def np_critic(params, obs, action):
    p = params["params"]
    h = np.maximum(obs @ np.asarray(p["Dense_0"]["kernel"]) + np.asarray(p["Dense_0"]["bias"]), 0)
    return np_dense_stack(p["MLP_0"], np.concatenate([h, action], -1))[..., 0]


def random_ddpg_batch(seed, shape=(16,), obs_size=3, action_size=2):
    """Numpy-generated batch (no PRNG compile); `shape` is the leading batch shape."""
    rng = np.random.default_rng(seed)
    batch = Transition(
        obs=rng.normal(size=(*shape, obs_size)),
        action=rng.uniform(-1, 1, size=(*shape, action_size)),
        reward=rng.normal(size=shape),
        discount=0.99 * (rng.uniform(size=shape) > 0.2),
        next_obs=rng.normal(size=(*shape, obs_size)),
    )
    return jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), batch)


def random_dqn_batch(seed, shape=(16,), obs_size=3, n_actions=4):
    rng = np.random.default_rng(seed)
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    return SMDPTransition(
        obs=f32(rng.normal(size=(*shape, obs_size))),
        action=jnp.asarray(rng.integers(0, n_actions, size=shape), jnp.int32),
        reward=f32(rng.normal(size=shape)),
        discount=f32(0.99 ** rng.integers(1, 5, size=shape)),
        next_obs=f32(rng.normal(size=(*shape, obs_size))),
        next_mask=jnp.asarray(rng.uniform(size=(*shape, n_actions)) < 0.6),
    )


def stack(trees):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def ddpg_state_with_distinct_targets(key, config, obs_size=3, action_size=2):
    state = ddpg_init(key, config, obs_size, action_size)
    other = ddpg_init(jax.random.fold_in(key, 1), config, obs_size, action_size)
    return state.replace(
        target_actor_params=other.actor_params, target_critic_params=other.critic_params
    )


# ----------------------------------------------------------------------------- DQN


def hand_built_q_params(out_kernel):
    """QNetwork(hidden=(3,)) params with Q(s) = s @ out_kernel for s >= 0."""
    return {
        "params": {
            "MLP_0": {
                "Dense_0": {"kernel": jnp.eye(3), "bias": jnp.zeros(3)},
                "Dense_1": {"kernel": jnp.asarray(out_kernel, jnp.float32), "bias": jnp.zeros(3)},
            }
        }
    }


def test_dqn_double_q_target_and_loss_by_hand():
    online = hand_built_q_params(np.eye(3))  # Q(s) = s
    target = hand_built_q_params(10.0 * np.eye(3)[::-1])  # Q'(s) = 10 * s[::-1]
    T, F = True, False
    batch = SMDPTransition(
        obs=jnp.array([[1.0, 0, 0], [0, 2, 0], [0, 0, 3], [1, 1, 1]]),
        action=jnp.array([0, 1, 2, 0], jnp.int32),
        reward=jnp.ones(4),
        discount=jnp.array([0.5, 0.9, 1.0, 0.9]),
        next_obs=jnp.array([[1.0, 2, 3], [3, 1, 2], [1, 2, 3], [5, 0, 0]]),
        next_mask=jnp.array([[T, T, T], [T, T, T], [T, T, F], [F, F, F]]),
    )
    # Row 0: online argmax 2 -> Q'=[30,20,10][2]=10 (vanilla max would be 30).
    # Row 1: online argmax 0 -> Q'=[20,10,30][0]=20.   Row 2: mask hides a=2 -> a'=1 -> 20.
    # Row 3: nothing feasible -> no bootstrap.
    expected_y = np.array([1 + 0.5 * 10, 1 + 0.9 * 20, 1 + 1.0 * 20, 1.0])
    y = dqn.td_target(online, target, batch)
    np.testing.assert_allclose(y, expected_y, rtol=1e-6)

    config = dqn.DQNConfig(hidden=(3,))
    state = dqn_init(jax.random.PRNGKey(0), config, 3, 3).replace(
        params=online, target_params=target
    )
    state = state.replace(opt_state=dqn._optimizer(config).init(online))
    _, metrics = dqn_update(state, config, batch)
    q_taken = np.array([1.0, 2.0, 3.0, 1.0])
    err = np.abs(q_taken - expected_y)
    huber = np.where(err <= 1.0, 0.5 * err**2, err - 0.5)
    np.testing.assert_allclose(metrics["loss"], huber.mean(), rtol=1e-6)

    weight = jnp.array([1.0, 0.0, 1.0, 0.0])
    _, metrics = dqn_update(state, config, batch, weight)
    np.testing.assert_allclose(metrics["loss"], (huber[0] + huber[2]) / 2, rtol=1e-6)


def test_masked_argmax():
    q = jnp.array([[1.0, 5.0, 3.0], [1.0, 5.0, 3.0], [-2.0, -1.0, -3.0]])
    mask = jnp.array([[True, False, True], [False, False, False], [True, False, True]])
    np.testing.assert_array_equal(dqn.masked_argmax(q, mask), [2, 0, 0])


def test_dqn_epsilon_schedule():
    config = dqn.DQNConfig()
    state = dqn_init(jax.random.PRNGKey(0), SMALL_DQN, 3, 4)
    expected = {0: 1.0, 25_000: 0.525, 50_000: 0.05, 50_001: 0.05, 1_000_000: 0.05}
    for n, eps in expected.items():
        value = dqn.epsilon(state.replace(n_decisions=jnp.int32(n)), config)
        np.testing.assert_allclose(value, eps, rtol=1e-5)
    # The x eps_mult phase starts at the eps_end floor, so it stays there; check a short schedule.
    short = dqn.DQNConfig(eps_start=0.5, eps_end=0.1, eps_linear_steps=4)
    values = [float(dqn.epsilon(state.replace(n_decisions=jnp.int32(n)), short)) for n in range(6)]
    np.testing.assert_allclose(values, [0.5, 0.4, 0.3, 0.2, 0.1, 0.1], rtol=1e-5)


def test_epsilon_greedy_respects_the_mask():
    state = dqn_init(jax.random.PRNGKey(0), SMALL_DQN, 3, 4)
    q = dqn.q_values(state.params, jnp.ones(3))
    mask = jnp.array([True, False, True, False])
    keys = jax.random.split(jax.random.PRNGKey(1), 2000)
    actions = jax.jit(jax.vmap(lambda k: dqn.epsilon_greedy(q, mask, 1.0, k)))(keys)   # pure exploration
    counts = np.bincount(np.asarray(actions), minlength=4)
    assert counts[1] == counts[3] == 0
    assert counts[0] > 850 and counts[2] > 850

    for mask_ in (mask, ~mask):
        expected = dqn.masked_argmax(q, mask_)
        for action in (dqn.epsilon_greedy(q, mask_, 0.0, keys[0]), dqn.epsilon_greedy(q, mask_, 1.0, keys[0], False)):
            assert int(action) == int(expected) and bool(mask_[action])
    assert int(dqn.epsilon_greedy(q, jnp.zeros(4, bool), 1.0, keys[0])) == 0


def test_dqn_learns_contextual_bandit():
    config = dqn.DQNConfig(hidden=(16,), lr=1e-2)
    rewards = jnp.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.2]])  # best: state 0 -> 1, state 1 -> 0

    def step(state, key):
        k_s, k_a = jax.random.split(key)
        s = jax.random.randint(k_s, (64,), 0, 2)
        a = jax.random.randint(k_a, (64,), 0, 3)
        obs = jax.nn.one_hot(s, 2)
        batch = SMDPTransition(obs, a, rewards[s, a], jnp.zeros(64), obs, jnp.ones((64, 3), bool))
        return dqn.update(state, config, batch)

    state = dqn_init(jax.random.PRNGKey(0), config, 2, 3)
    keys = jax.random.split(jax.random.PRNGKey(1), 300)
    state, metrics = jax.jit(lambda s, k: jax.lax.scan(step, s, k))(state, keys)
    assert metrics["loss"][-20:].mean() < 0.01 * metrics["loss"][:5].mean()
    greedy = jnp.argmax(dqn.q_values(state.params, jnp.eye(2)), axis=-1)
    np.testing.assert_array_equal(greedy, [1, 0])
    assert int(state.n_updates) == 300


def test_dqn_soft_target_update_and_zero_weight_noop():
    config, tau = SMALL_DQN, SMALL_DQN.tau
    state = dqn_init(jax.random.PRNGKey(0), config, 3, 4)
    other = dqn_init(jax.random.PRNGKey(1), config, 3, 4)
    state = state.replace(target_params=other.params)
    batch = random_dqn_batch(2)
    new, _ = dqn_update(state, config, batch, jnp.ones(16))
    expected = jax.tree.map(lambda p, t: tau * p + (1 - tau) * t, new.params, state.target_params)
    assert_trees_close(new.target_params, expected)

    unchanged, _ = dqn_update(state, config, batch, jnp.zeros(16))
    assert_trees_close(unchanged, state, atol=0)


def test_dqn_vmapped_update_matches_separate_updates():
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    states = stack([dqn_init(k, SMALL_DQN, 3, 4) for k in keys])
    batches = random_dqn_batch(1, shape=(3, 16))
    update = jax.jit(jax.vmap(lambda s, b: dqn.update(s, SMALL_DQN, b)))
    stacked, stacked_metrics = update(states, batches)
    for i in range(3):
        take = lambda tree: jax.tree.map(lambda x: x[i], tree)
        single, metrics = dqn_update(take(states), SMALL_DQN, take(batches))
        assert_trees_close(take(stacked), single)
        assert_trees_close(take(stacked_metrics), metrics)


# ----------------------------------------------------------------------------- DDPG


def test_ddpg_init_shapes_and_targets_are_copies():
    state = ddpg_init(jax.random.PRNGKey(0), ddpg.DDPGConfig(), 5, 2)
    layers = state.actor_params["params"]["MLP_0"]
    assert [layers[f"Dense_{i}"]["kernel"].shape for i in range(3)] == [(5, 400), (400, 300), (300, 2)]
    assert [layers[f"LayerNorm_{i}"]["scale"].shape for i in range(2)] == [(400,), (300,)]   # the default norm
    assert np.abs(layers["Dense_2"]["kernel"]).max() <= 3e-3
    assert np.abs(layers["Dense_2"]["bias"]).max() <= 3e-3
    assert_trees_close(state.target_actor_params, state.actor_params, atol=0)
    assert_trees_close(state.target_critic_params, state.critic_params, atol=0)
    assert state.ou_noise.shape == (2,) and float(state.epsilon) == 1.0
    q = ddpg._critic(ddpg.DDPGConfig()).apply(state.critic_params, jnp.ones((7, 5)), jnp.ones((7, 2)))
    assert q.shape == (7,)


def test_ddpg_target_and_losses_by_hand():
    config = SMALL_DDPG
    state = ddpg_state_with_distinct_targets(jax.random.PRNGKey(0), config)
    batch = random_ddpg_batch(1)
    b = jax.tree.map(np.asarray, batch)

    next_a = np_actor(state.target_actor_params, b.next_obs)
    y = b.reward + b.discount * np_critic(state.target_critic_params, b.next_obs, next_a)
    np.testing.assert_allclose(ddpg.td_target(state, config, batch), y, rtol=1e-5, atol=1e-6)

    weight = np.ones(16, np.float32)
    weight[::3] = 0.0
    new, metrics = ddpg_update(state, config, batch, jnp.asarray(weight))
    err2 = (np_critic(state.critic_params, b.obs, b.action) - y) ** 2
    np.testing.assert_allclose(metrics["critic_loss"], (weight * err2).sum() / weight.sum(), rtol=1e-5)
    # The actor step is taken against the freshly updated critic.
    q_pi = np_critic(new.critic_params, b.obs, np_actor(state.actor_params, b.obs))
    np.testing.assert_allclose(metrics["actor_loss"], -(weight * q_pi).sum() / weight.sum(), rtol=1e-5)
    assert int(new.n_updates) == 1


def test_ddpg_action_penalties_by_hand():
    config = dataclasses.replace(SMALL_DDPG, action_l2=0.5, preact_l2=0.2)
    state = ddpg_state_with_distinct_targets(jax.random.PRNGKey(0), config)
    batch = random_ddpg_batch(1)
    b = jax.tree.map(np.asarray, batch)
    new, metrics = ddpg_update(state, config, batch)
    mu = np_actor(state.actor_params, b.obs)
    z = np.arctanh(np.clip(mu, -1 + 1e-7, 1 - 1e-7))
    q_pi = np_critic(new.critic_params, b.obs, mu)
    expected = np.mean(0.5 * (mu ** 2).mean(-1) + 0.2 * (z ** 2).mean(-1) - q_pi)
    np.testing.assert_allclose(metrics["actor_loss"], expected, rtol=1e-4)


def test_ddpg_soft_target_update_and_zero_weight_noop():
    config, tau = SMALL_DDPG, SMALL_DDPG.tau
    state = ddpg_state_with_distinct_targets(jax.random.PRNGKey(0), config)
    batch = random_ddpg_batch(1)
    new, _ = ddpg_update(state, config, batch, jnp.ones(16))
    soft = lambda online, target: jax.tree.map(lambda p, t: tau * p + (1 - tau) * t, online, target)
    assert_trees_close(new.target_actor_params, soft(new.actor_params, state.target_actor_params))
    assert_trees_close(new.target_critic_params, soft(new.critic_params, state.target_critic_params))

    unchanged, _ = ddpg_update(state, config, batch, jnp.zeros(16))
    assert_trees_close(unchanged, state, atol=0)


def test_ddpg_critic_only_step_keeps_the_actor():
    config = SMALL_DDPG
    state = ddpg_state_with_distinct_targets(jax.random.PRNGKey(0), config)
    batch = random_ddpg_batch(1)
    both, _ = ddpg.update(state, config, batch, jnp.ones(16))
    critic_only, _ = ddpg.update(state, config, batch, jnp.ones(16), actor_step=jnp.bool_(False))
    assert_trees_close(critic_only.actor_params, state.actor_params, atol=0)
    assert_trees_close(critic_only.actor_opt_state, state.actor_opt_state, atol=0)
    # The critic step is the same as in a full update (it comes first); the target actor still
    # moves towards the (unchanged) online actor.
    assert_trees_close(critic_only.critic_params, both.critic_params, atol=0)
    assert_trees_close(critic_only.target_actor_params, jax.tree.map(
        lambda p, t: config.tau * p + (1 - config.tau) * t, state.actor_params, state.target_actor_params))
    assert not np.allclose(both.actor_params["params"]["MLP_0"]["Dense_0"]["kernel"],
                           state.actor_params["params"]["MLP_0"]["Dense_0"]["kernel"])


def test_actor_adam_epsilon_sets_how_far_a_small_gradient_moves_the_actor():
    # Adam's first step is lr * g / (|g| + eps): about lr for every parameter with the default
    # epsilon, whatever the gradient's size; far less than lr once eps dwarfs the gradient.
    batch = random_ddpg_batch(1)
    moved = {}
    for eps in (1e-8, 1e3):
        config = dataclasses.replace(SMALL_DDPG, actor_adam_eps=eps)
        state = ddpg_state_with_distinct_targets(jax.random.PRNGKey(0), config)
        new, _ = ddpg.update(state, config, batch, jnp.ones(16))
        moved[eps] = max(float(np.abs(a - b).max()) for a, b in zip(jax.tree.leaves(new.actor_params),
                                                                    jax.tree.leaves(state.actor_params)))
    assert moved[1e-8] == pytest.approx(SMALL_DDPG.actor_lr, rel=0.01)
    assert moved[1e3] < SMALL_DDPG.actor_lr / 100


def test_layer_norm_actor_by_hand_and_out_of_saturation():
    config = ddpg.DDPGConfig(hidden=(16, 16))
    plain = ddpg_init(jax.random.PRNGKey(3), dataclasses.replace(config, actor_norm="none"), 3, 2)
    normed = ddpg_init(jax.random.PRNGKey(3), config, 3, 2)
    obs = np.random.default_rng(0).normal(size=(32, 3)).astype(np.float32) * 20.0
    for state in (plain, normed):
        np.testing.assert_allclose(ddpg.greedy_action(state.actor_params, obs), np_actor(state.actor_params, obs),
                                   rtol=1e-4, atol=1e-5)
    # The same kernels with large inputs: the plain actor's pre-tanh grows with |obs|, the
    # normalised one's stays bounded by the final layer's weights (what keeps tanh unsaturated).
    big = dict(plain.actor_params["params"]["MLP_0"])
    big["Dense_2"] = {"kernel": big["Dense_2"]["kernel"] * 300, "bias": big["Dense_2"]["bias"]}
    normed_big = {"params": {"MLP_0": {**normed.actor_params["params"]["MLP_0"], **{
        k: v for k, v in big.items() if k.startswith("Dense_")}}}}
    saturated = lambda p: float(np.mean(np.abs(ddpg.greedy_action(p, obs)) > 0.99))
    assert saturated({"params": {"MLP_0": big}}) > 0.5
    assert saturated(normed_big) < 0.5


def test_batch_norm_actor_uses_batch_statistics_to_learn_and_running_averages_to_act():
    config = ddpg.DDPGConfig(hidden=(8, 8), actor_norm="batch")
    state = ddpg_state_with_distinct_targets(jax.random.PRNGKey(0), config)
    assert set(state.actor_params) == {"params", "batch_stats"}
    stats = state.actor_params["batch_stats"]["MLP_0"]["BatchNorm_0"]
    np.testing.assert_array_equal(stats["mean"], 0.0)
    np.testing.assert_array_equal(stats["var"], 1.0)
    batch = random_ddpg_batch(1)
    obs = np.asarray(batch.obs)
    # Acting uses the running averages (PyTorch's eval mode, as DSC's get_action).
    np.testing.assert_allclose(ddpg.greedy_action(state.actor_params, obs), np_actor(state.actor_params, obs),
                               rtol=1e-4, atol=1e-5)
    weight = np.ones(16, np.float32)
    weight[8:] = 0.0
    new, _ = ddpg_update(state, config, batch, jnp.asarray(weight))
    # One update moves the running mean 10% toward the statistics of the weighted rows only.
    layers = state.actor_params["params"]["MLP_0"]
    h = np.maximum(obs[:8] @ np.asarray(layers["Dense_0"]["kernel"]) + np.asarray(layers["Dense_0"]["bias"]), 0)
    new_stats = new.actor_params["batch_stats"]["MLP_0"]["BatchNorm_0"]
    np.testing.assert_allclose(new_stats["mean"], 0.1 * h.mean(0), rtol=1e-4, atol=1e-6)
    # Targets follow the parameters only; their running averages are not averaged in.
    tau = config.tau
    soft = jax.tree.map(lambda p, t: tau * p + (1 - tau) * t, new.actor_params["params"],
                        state.target_actor_params["params"])
    assert_trees_close(new.target_actor_params["params"], soft)
    assert_trees_close(new.target_actor_params["batch_stats"], state.target_actor_params["batch_stats"], atol=0)
    assert not np.allclose(ddpg.greedy_action(new.actor_params, obs), ddpg.greedy_action(state.actor_params, obs))


@pytest.mark.parametrize("dt", [1.0, 1e-2])      # the default and DSC's
def test_ou_noise_statistics(dt):
    config = ddpg.DDPGConfig(ou_dt=dt)
    keys = jax.random.split(jax.random.PRNGKey(0), 20_000)
    one_step = jax.vmap(lambda k: ddpg.ou_step(jnp.ones(2), k, config))(keys)
    assert one_step.shape == (20_000, 2)
    a = 1 - 0.15 * dt                                   # the step's autocorrelation
    np.testing.assert_allclose(one_step.mean(0), a, atol=5e-3)    # mean reversion
    np.testing.assert_allclose(one_step.std(0), 0.2 * np.sqrt(dt), rtol=0.05)

    def chain(key):
        step = lambda x, k: (ddpg.ou_step(x, k, config), None)
        return jax.lax.scan(step, jnp.zeros(1), jax.random.split(key, 3000))[0]

    final = jax.jit(jax.vmap(chain))(jax.random.split(jax.random.PRNGKey(1), 500))
    stationary_std = 0.2 * np.sqrt(dt / (1 - a**2))    # 0.38 for dt 1, ~ sigma / sqrt(2 theta) = 0.37 for dt 0.01
    np.testing.assert_allclose(final.std(), stationary_std, rtol=0.1)
    assert abs(float(final.mean())) < 0.1
    assert ddpg.DDPGConfig().ou_dt == 1.0


def test_ddpg_act_noise_and_epsilon_decay():
    config = ddpg.DDPGConfig(hidden=(8, 8), eps_decay=0.4, eps_min=0.1)
    state = ddpg_init(jax.random.PRNGKey(0), config, 3, 2)
    obs = jnp.array([0.3, -0.2, 1.0])
    mu = ddpg.greedy_action(state.actor_params, obs)
    key = jax.random.PRNGKey(1)

    action, same = ddpg.act(state, config, obs, key, explore=False)
    np.testing.assert_allclose(action, mu)
    assert_trees_close(same, state, atol=0)

    act = jax.jit(ddpg.act, static_argnums=1)
    action, new = act(state, config, obs, key, jnp.bool_(True))
    expected_noise = ddpg.ou_step(state.ou_noise, key, config)
    np.testing.assert_allclose(new.ou_noise, expected_noise, rtol=1e-6)
    np.testing.assert_allclose(action, np.clip(mu + 1.0 * expected_noise, -1, 1), rtol=1e-5)
    np.testing.assert_allclose(new.epsilon, 0.6, rtol=1e-6)  # noise used epsilon 1.0, then decayed

    epsilons = []
    for i in range(4):
        action, new = act(new, config, obs, jax.random.PRNGKey(i), True)
        assert np.all(np.abs(action) <= 1.0)
        epsilons.append(float(new.epsilon))
    np.testing.assert_allclose(epsilons, [0.2, 0.1, 0.1, 0.1], rtol=1e-5)
    _, default_state = ddpg.act(state, SMALL_DDPG, obs, key, True)
    np.testing.assert_allclose(default_state.epsilon, 1.0 - 1e-5)


def test_ddpg_learns_one_step_toy():
    """Reward -|a - 0.5| on one-step episodes (discount 0): the actor should output ~0.5."""
    config = ddpg.DDPGConfig(hidden=(32, 32), actor_lr=1e-3, critic_lr=1e-2, critic_weight_decay=0.0)

    def step(state, key):
        action = jax.random.uniform(key, (64, 1), minval=-1.0, maxval=1.0)
        obs = jnp.ones((64, 1))
        batch = Transition(obs, action, -jnp.abs(action[:, 0] - 0.5), jnp.zeros(64), obs)
        return ddpg.update(state, config, batch)

    state = ddpg_init(jax.random.PRNGKey(0), config, 1, 1)
    keys = jax.random.split(jax.random.PRNGKey(1), 1000)
    state, metrics = jax.jit(lambda s, k: jax.lax.scan(step, s, k))(state, keys)
    assert metrics["critic_loss"][-50:].mean() < 0.1 * metrics["critic_loss"][:5].mean()
    action = ddpg.greedy_action(state.actor_params, jnp.ones(1))
    assert abs(float(action[0]) - 0.5) < 0.1


def test_ddpg_vmapped_update_matches_separate_updates():
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    states = stack([ddpg_init(k, SMALL_DDPG, 3, 2) for k in keys])
    batches = random_ddpg_batch(1, shape=(3, 16))
    update = jax.jit(jax.vmap(lambda s, b: ddpg.update(s, SMALL_DDPG, b)))
    stacked, stacked_metrics = update(states, batches)
    for i in range(3):
        take = lambda tree: jax.tree.map(lambda x: x[i], tree)
        single, metrics = ddpg_update(take(states), SMALL_DDPG, take(batches))
        assert_trees_close(take(stacked), single)
        assert_trees_close(take(stacked_metrics), metrics)


# ----------------------------------------------------------------------------- replay


def example_item(i):
    return {"x": jnp.float32(i), "y": jnp.array([i, -i], jnp.int32)}


def test_replay_circular_overwrite_and_size():
    buffer = replay.init(4, example_item(0))
    assert buffer.capacity == 4 and int(buffer.size) == 0
    for i in range(1, 7):
        buffer = replay.add(buffer, example_item(i))
        assert int(buffer.size) == min(i, 4)
    assert int(buffer.insert_idx) == 2
    np.testing.assert_array_equal(buffer.data["x"], [5, 6, 3, 4])
    np.testing.assert_array_equal(buffer.data["y"][:, 1], [-5, -6, -3, -4])
    assert bool(replay.can_sample(buffer, 4)) and not bool(replay.can_sample(buffer, 5))


def test_replay_invalid_add_is_noop():
    buffer = replay.add(replay.init(3, example_item(0)), example_item(1))
    unchanged = jax.jit(replay.add)(buffer, example_item(9), False)
    assert_trees_close(unchanged, buffer, atol=0)


def test_replay_sample_filled_rows_and_empty_weight():
    empty = replay.init(8, example_item(0))
    _, weight = replay.sample(empty, jax.random.PRNGKey(0), 5)
    np.testing.assert_array_equal(weight, np.zeros(5))

    buffer = replay.add(replay.add(empty, example_item(1)), example_item(2))
    batch, weight = replay.sample(buffer, jax.random.PRNGKey(0), 200)
    np.testing.assert_array_equal(weight, np.ones(200))
    assert set(np.asarray(batch["x"]).tolist()) == {1.0, 2.0}
    np.testing.assert_array_equal(batch["y"][:, 0], batch["x"].astype(np.int32))


def test_replay_under_vmap_over_seeds():
    def run(key):
        add_key, sample_key = jax.random.split(key)
        valid = jax.random.bernoulli(add_key, 0.5, (10,))

        def add(buffer, inputs):
            i, v = inputs
            return replay.add(buffer, example_item(i), v), None

        buffer = replay.init(16, example_item(0))
        buffer, _ = jax.lax.scan(add, buffer, (jnp.arange(1, 11), valid))
        batch, weight = replay.sample(buffer, sample_key, 64)
        return valid, buffer.size, batch, weight

    valid, size, batch, weight = jax.jit(jax.vmap(run))(jax.random.split(jax.random.PRNGKey(0), 4))
    for v, n, x, w in zip(valid, size, batch["x"], weight):
        written = set((np.flatnonzero(np.asarray(v)) + 1).tolist())
        assert int(n) == len(written)
        if written:
            assert set(np.asarray(x).astype(int).tolist()) <= written
            np.testing.assert_array_equal(w, 1.0)
        else:
            np.testing.assert_array_equal(w, 0.0)
