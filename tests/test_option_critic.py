"""Option-Critic: hand-checked losses and targets, rollouts over seeds, learning the tiny room."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_mjx
from ldsc_jax.agents.option_critic import (OCTransition, OptionCritic, OptionCriticConfig, bootstrap_target,
                                           sample_action)

TINY = Path(__file__).parent / "data" / "tiny_room.toml"
CHUNK = 500        # env steps per compiled chunk
CHUNKS = 12


@pytest.fixture(scope="module")
def env():
    return envs_mjx.make(str(TINY))


def small_agent(env, **kw) -> OptionCritic:
    """Small networks so that a CPU learns the tiny room in seconds."""
    base = dict(hidden=(64, 64), critic_hidden=(64, 64), replay_capacity=10_000, eps_decay_steps=2_000)
    base.update(kw)
    return OptionCritic(OptionCriticConfig(**base), env)


def seed_keys(key, seeds):
    """Seed i's key is fold_in(key, i), as the Trainer does, so a seed starts the same alone or in a batch."""
    return jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.asarray(seeds))


def make_chunk(agent):
    """The Trainer's training program: `step` vmapped over seeds inside a `lax.scan`."""
    step = jax.vmap(lambda s: agent.step(s, learn=True, explore=True))
    return jax.jit(lambda state: jax.lax.scan(lambda s, _: step(s), state, None, length=CHUNK))


def random_batch(agent, key, B, done=None):
    k_obs, k_next, k_opt, k_act = jax.random.split(key, 4)
    return OCTransition(obs=jax.random.normal(k_obs, (B, agent.obs_size)),
                        option=jax.random.randint(k_opt, (B,), 0, agent.O),
                        action=jax.random.uniform(k_act, (B, agent.A), minval=-1, maxval=1),
                        reward=-jnp.ones(B), next_obs=jax.random.normal(k_next, (B, agent.obs_size)),
                        done=jnp.zeros(B) if done is None else done)


def with_option_values(learner, values):
    """The learner with Q(s, .) = `values` for every s (zero kernel, bias = values)."""
    net = jax.tree.map(lambda x: x, learner.net)
    net["params"]["q"]["kernel"] = jnp.zeros_like(net["params"]["q"]["kernel"])
    net["params"]["q"]["bias"] = jnp.asarray(values, jnp.float32)
    return learner.replace(net=net)


# ------------------------------------------------------------------ config
def test_config_rejects_impossible_values():
    for kw, field in [(dict(n_options=0), "n_options"), (dict(hidden=()), "hidden"), (dict(gamma=1.5), "gamma"),
                      (dict(tau=0.0), "tau"), (dict(lr=-1.0), "lr"), (dict(eps_end=0.5, eps_start=0.1), "eps_end"),
                      (dict(batch_size=64, replay_capacity=10), "replay_capacity"),
                      (dict(termination_reg=-0.1), "termination_reg"), (dict(eps_decay_steps=0), "eps_decay_steps")]:
        with pytest.raises(ValueError, match=field):
            OptionCriticConfig(**kw)
    c = OptionCriticConfig()
    assert (c.n_options, tuple(c.hidden), c.lr, c.batch_size, c.gamma, c.tau, c.termination_reg, c.entropy,
            c.replay_capacity) == (4, (256, 256), 3e-4, 64, 0.99, 0.01, 0.01, 0.01, 100_000)


# ------------------------------------------------------ hand-checked pieces
def test_bootstrap_target_by_hand():
    q_next = jnp.array([[1.0, 3.0], [1.0, 3.0], [2.0, -1.0]])
    y = bootstrap_target(reward=jnp.array([-1.0, -1.0, 0.0]), done=jnp.array([0.0, 1.0, 0.0]),
                         option=jnp.array([0, 0, 1]), q_next=q_next, beta_next=jnp.array([0.25, 0.25, 0.5]),
                         gamma=0.9)
    # -1 + 0.9 (0.75 * 1 + 0.25 * 3);  done: just r;  0 + 0.9 (0.5 * -1 + 0.5 * 2)
    np.testing.assert_allclose(y, [0.35, -1.0, 0.45], rtol=1e-6)


def test_sample_action_log_prob_is_the_tanh_gaussian_density():
    mean, log_std = jnp.array([[0.3, -1.0], [0.0, 2.0]]), jnp.array([[-0.5, 0.2], [0.0, -1.0]])
    key = jax.random.PRNGKey(0)
    a, logp = sample_action(mean, log_std, key)
    m, s = np.asarray(mean, np.float64), np.exp(np.asarray(log_std, np.float64))
    u = m + s * np.asarray(jax.random.normal(key, mean.shape), np.float64)
    expected = np.sum(-0.5 * ((u - m) / s) ** 2 - np.log(s) - 0.5 * np.log(2 * np.pi) - np.log(1 - np.tanh(u) ** 2), -1)
    np.testing.assert_allclose(a, np.tanh(u), rtol=1e-5)
    np.testing.assert_allclose(logp, expected, rtol=1e-4, atol=1e-4)


def test_critic_target_uses_target_option_values_and_online_terminations(env):
    agent = small_agent(env, hidden=(16, 16), critic_hidden=(16, 16))
    k_learn, k_batch, k_tgt, k_perturb = jax.random.split(jax.random.PRNGKey(1), 4)
    learner = agent.init_learner(k_learn)
    # Make the target critic differ from the online one, so using the wrong one shows.
    learner = learner.replace(target_critic=jax.tree.map(
        lambda x: x + 0.1 * jax.random.normal(k_perturb, x.shape), learner.target_critic))
    batch = random_batch(agent, k_batch, 8, done=jnp.array([0, 0, 1, 0, 0, 1, 0, 0], jnp.float32))
    # Target option values by hand: Q_U'(s', o', tanh(mean + std * eps)) for every option.
    h = agent.heads(learner.net, batch.next_obs)
    eps = jax.random.normal(k_tgt, h.mean.shape)
    a_next = jnp.tanh(h.mean + jnp.exp(h.log_std) * eps)
    q_next = np.stack([np.asarray(agent.q_u(learner.target_critic, batch.next_obs, jnp.full(8, o), a_next[:, o]))
                       for o in range(agent.O)], axis=1)
    np.testing.assert_allclose(agent.target_option_values(learner, batch.next_obs, k_tgt), q_next, rtol=1e-5, atol=1e-5)
    rows, o = np.arange(8), np.asarray(batch.option)
    beta = np.asarray(h.beta)[rows, o]
    r, d = np.asarray(batch.reward), np.asarray(batch.done)
    y = r + 0.99 * (1 - d) * ((1 - beta) * q_next[rows, o] + beta * q_next.max(axis=1))
    np.testing.assert_allclose(agent.critic_target(learner, batch, k_tgt), y, rtol=1e-5, atol=1e-5)


def test_termination_loss_and_gradient_sign(env):
    agent = small_agent(env, hidden=(32, 32), critic_hidden=(32, 32))
    xi = agent.config.termination_reg
    learner = with_option_values(agent.init_learner(jax.random.PRNGKey(2)), [0.0, -1.0, -2.0, -3.0])
    # Option 0 is the best (advantage +xi: beta falls); 2 and 3 are worse than V - xi (beta rises);
    # option 1 only appears on a terminal transition, which carries no termination gradient.
    batch = random_batch(agent, jax.random.PRNGKey(3), 6)
    batch = batch.replace(option=jnp.array([0, 2, 0, 2, 3, 1]), done=jnp.array([0, 0, 0, 0, 0, 1.0]))
    w = jnp.ones(6)
    beta0 = np.asarray(agent.heads(learner.net, batch.next_obs).beta)
    rows, o = np.arange(6), np.asarray(batch.option)
    q = np.array([0.0, -1.0, -2.0, -3.0])
    expected = np.mean(beta0[rows, o] * (q[o] - 0.0 + xi) * (1 - np.asarray(batch.done)))
    np.testing.assert_allclose(agent.termination_loss(learner.net, batch, w), expected, rtol=1e-5)

    grads = jax.grad(agent.termination_loss)(learner.net, batch, w)["params"]
    for name, g in grads.items():          # only the termination head gets a gradient
        assert all(bool(jnp.all(x == 0)) == (name != "beta") for x in jax.tree.leaves(g)), name
    sgd = jax.tree.map(lambda p, g: p - 0.5 * g, learner.net, {"params": grads})
    dbeta = (np.asarray(agent.heads(sgd, batch.next_obs).beta) - beta0)[rows, o]
    assert (dbeta[o == 0] < 0).all() and (dbeta[(o == 2) | (o == 3)] > 0).all() and dbeta[5] == 0, dbeta

    # The full update moves the termination head the same way (read on the old torso
    # features, since the update also changes the torso).
    new, metrics = jax.jit(agent.update)(learner, batch, jax.random.PRNGKey(4))
    spliced = jax.tree.map(lambda x: x, learner.net)
    spliced["params"]["beta"] = new.net["params"]["beta"]
    dbeta = (np.asarray(agent.heads(spliced, batch.next_obs).beta) - beta0)[rows, o]
    assert (dbeta[o == 0] < 0).all() and (dbeta[(o == 2) | (o == 3)] > 0).all(), dbeta
    assert np.isfinite([float(v) for v in metrics.values()]).all()


def test_update_moves_values_towards_targets(env):
    # A larger step than the default, so that 30 updates on one batch visibly converge.
    agent = small_agent(env, hidden=(32, 32), critic_hidden=(32, 32), lr=3e-3)
    # Q(s, .) = 5 everywhere, far above what Q_U (about 0 at init) says; every transition is
    # terminal, so the Q_U target is exactly r = -1.
    learner = with_option_values(agent.init_learner(jax.random.PRNGKey(5)), [5.0] * 4)
    batch = random_batch(agent, jax.random.PRNGKey(6), 32, done=jnp.ones(32))
    update = jax.jit(agent.update)
    q_u = lambda l: np.asarray(agent.q_u(l.critic, batch.obs, batch.option, batch.action))
    q = lambda l: np.asarray(agent.heads(l.net, batch.obs).q)

    new, metrics = update(learner, batch, jax.random.PRNGKey(7))
    assert (q(new) < 5.0).all()                                           # every Q(s, o) fell
    assert np.mean((q_u(new) + 1) ** 2) < np.mean((q_u(learner) + 1) ** 2)
    np.testing.assert_allclose(metrics["critic_loss"], np.mean((q_u(learner) + 1) ** 2), rtol=1e-5)
    first = {k: float(v) for k, v in metrics.items()}
    for i in range(30):
        new, metrics = update(new, batch, jax.random.PRNGKey(8 + i))
    assert float(metrics["critic_loss"]) < 0.2 * first["critic_loss"]
    assert float(metrics["q_loss"]) < 0.2 * first["q_loss"]
    assert int(new.n_updates) == 31

    # Zero weight (an empty replay) leaves the learner untouched.
    same, _ = update(learner, batch, jax.random.PRNGKey(7), jnp.zeros(32))
    assert all(bool(jnp.array_equal(a, b)) for a, b in zip(jax.tree.leaves(same), jax.tree.leaves(learner)))


# ------------------------------------------------------------------ rollouts
@pytest.fixture(scope="module")
def tiny_run(env):
    """2 seeds trained on the tiny room for CHUNKS x CHUNK steps (the shared compiled run)."""
    agent = small_agent(env)
    chunk = make_chunk(agent)
    state = jax.jit(jax.vmap(agent.init))(seed_keys(jax.random.PRNGKey(0), [0, 1]))
    states, infos = [], []
    for _ in range(CHUNKS):
        state, info = chunk(state)
        states.append(jax.device_get(state) if not states else None)
        infos.append(jax.device_get(info))
    info = jax.tree.map(lambda *x: np.concatenate(x), *infos)
    return agent, states[0], state, info


def episodes(info, seed):
    d = info.episode_done[:, seed]
    return {f: np.asarray(getattr(info, f))[d, seed] for f in
            ("episode_return", "success", "episode_steps", "option_executions", "subgoals_reached")}


def test_rollout_shapes_terminations_and_episodes(tiny_run):
    agent, _, state, info = tiny_run
    T = CHUNK * CHUNKS
    assert info.option.shape == (T, 2) and info.xy.shape == (T, 2, 2) and info.episode_done.shape == (T, 2)
    np.testing.assert_array_equal(state.env_steps, [T, T])
    np.testing.assert_array_equal(state.episodes, info.episode_done.sum(0))
    assert state.replay.size.tolist() == [T, T] and state.learner.n_updates.tolist() == [T - 63, T - 63]
    assert all(np.isfinite(np.asarray(v)).all() for v in state.metrics.values())
    assert (np.asarray(state.metrics["critic_loss"]) > 0).all()
    assert (info.options_in_use == agent.O).all() and (info.subgoal == 0).all()
    for seed in range(2):
        ep = episodes(info, seed)
        assert len(ep["success"]) > 50
        assert ep["success"].any() and (~ep["success"] & (ep["episode_steps"] == 60)).any()  # both endings
        np.testing.assert_array_equal(ep["episode_return"],
                                      np.where(ep["success"], -(ep["episode_steps"] - 1), -ep["episode_steps"]))
        np.testing.assert_array_equal(ep["subgoals_reached"], ep["success"])
        # Terminations fire: most long episodes run several options.
        assert (ep["option_executions"] >= 1).all() and (ep["option_executions"] <= ep["episode_steps"]).all()
        assert np.mean(ep["option_executions"][ep["episode_steps"] > 10] > 1) > 0.9
        # Options switch inside episodes, and every option gets used.
        opt, done = info.option[:, seed], info.episode_done[:, seed]
        switches = (opt[1:] != opt[:-1]) & ~done[:-1]
        assert switches.sum() > 100 and set(np.unique(opt)) == set(range(agent.O))


def test_option_critic_learns_the_tiny_room(tiny_run):
    agent, _, state, info = tiny_run
    eps = [episodes(info, s) for s in range(2)]
    early = np.array([e["episode_steps"][:20].mean() for e in eps])
    late = np.array([e["episode_steps"][-30:].mean() for e in eps])
    late_success = np.array([e["success"][-30:].mean() for e in eps])
    assert late.mean() < 0.5 * early.mean(), (early, late)   # episodes get much shorter (limit 60)
    best = int(np.argmin(late))
    assert late[best] < 15 and late_success[best] >= 0.9, (late, late_success)

    # The greedy policy of the best seed (learn=False, explore=False) reaches the goal.
    seed_state = jax.tree.map(lambda x: x[best], state)

    def evaluate(s, key):
        s = agent.begin_episode(s, key)
        def body(carry, _):
            s, done, steps = carry
            s, i = agent.step(s, learn=False, explore=False)
            return (s, done | i.episode_done, jnp.where(done, steps, steps + 1)), i.success & ~done
        (_, _, steps), success = jax.lax.scan(body, (s, jnp.bool_(False), jnp.int32(0)), None, length=60)
        return success.any(), steps
    success, steps = jax.jit(evaluate)(seed_state, jax.random.PRNGKey(11))
    assert bool(success) and int(steps) <= 20, (bool(success), int(steps))


def test_seed_in_a_batch_equals_the_seed_alone(tiny_run):
    agent, batched_first_chunk, _, _ = tiny_run
    alone = jax.jit(jax.vmap(agent.init))(seed_keys(jax.random.PRNGKey(0), [1]))
    alone, _ = make_chunk(agent)(alone)
    pick = jax.tree.map(lambda x: np.asarray(x)[1:2], batched_first_chunk)
    for a, b in zip(jax.tree.leaves(pick), jax.tree.leaves(jax.device_get(alone))):
        np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-3)   # batched XLA kernels round differently
