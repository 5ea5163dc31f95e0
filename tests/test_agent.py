"""The LDSC agent: tree masks, option logic, structural updates, learning, seeds, resume."""

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_mjx
from ldsc_jax.agents import options as opt
from ldsc_jax.agents.config import LDSCConfig
from ldsc_jax.agents.ldsc import LDSC, load_env_tree
from ldsc_jax.checkpoint import Checkpoints
from ldsc_jax.learners.ddpg import DDPGConfig
from ldsc_jax.train import make_train

DATA = Path(__file__).parent / "data"
TINY = dict(map=str(DATA / "tiny_room.toml"), tree=str(DATA / "tiny_room_tree.json"))


def small_config(**kw) -> LDSCConfig:
    """Small networks and buffers so that a CPU learns the tiny room in seconds."""
    base = dict(TINY, replay_capacity=20_000, smdp_capacity=2_000, ddpg=DDPGConfig(hidden=(64, 64)))
    base.update(kw)
    return LDSCConfig(**base)


def tree_of(name):
    env = envs_mjx.make(name)
    return env, load_env_tree(env, None)


def walk(agent, env, task, *events):
    """The subgoal mask after the predicates of each event (a list of names) are achieved in turn."""
    pos = agent._fresh_control(jnp.zeros(agent.obs_size), task).plan_pos
    flags = np.zeros(env.n_subgoals, bool)
    for names in events:
        newly = np.isin(env.subgoal_names, names)
        pos = agent.advance_plans(pos, jnp.asarray(newly), task)
        flags |= newly
    return np.asarray(agent.subgoal_mask(pos, jnp.asarray(flags), task)).tolist()


def test_subgoal_mask_follows_the_plans_and_falls_back_off_them():
    env, tree = tree_of("tunnel")   # subgoals: checkpoint, key1, key2, goal
    agent = LDSC(LDSCConfig(map="tunnel"), env, tree)
    m = lambda *events: walk(agent, env, 0, *events)
    assert m() == [True, False, False, False]                             # root -> checkpoint
    assert m(["checkpoint"]) == [False, True, True, False]               # key1 or key2
    assert m(["checkpoint"], ["key1"]) == [False, False, True, True]     # key2 or goal
    assert m(["checkpoint"], ["key2"]) == [False, True, False, False]    # key2 taken first -> key1
    env, tree = tree_of("e_maze")
    agent = LDSC(LDSCConfig(map="e_maze"), env, tree)
    assert walk(agent, env, 0) == [True, True, False]
    # Both keys in one step breaks both plans: the map's own rules decide (the goal is ready).
    assert walk(agent, env, 0, ["key1", "key2"]) == [False, False, True]


def test_each_task_follows_its_own_plans_and_detours_are_allowed():
    env = envs_mjx.make(str(DATA / "two_task_room.toml"))
    tree = load_env_tree(env, str(DATA / "two_task_room_tree.json"))
    agent = LDSC(LDSCConfig(map=str(DATA / "two_task_room.toml")), env, tree)   # subgoals: key, goal
    assert agent.T == 2 and agent.follow_plan and agent.task_input == 2
    assert walk(agent, env, 0) == [False, True]                  # task 0: straight to the goal
    assert walk(agent, env, 0, ["key"]) == [False, True]         # the key is a detour, not a breach
    assert walk(agent, env, 1) == [True, False]                  # task 1: the key first
    assert walk(agent, env, 1, ["key"]) == [False, True]
    pos = agent.advance_plans(agent._fresh_control(jnp.zeros(agent.obs_size), 1).plan_pos,
                              jnp.array([False, True]), 1)        # task 1, goal before the key: broken
    assert np.asarray(pos)[0] == -1


def test_dsc_on_a_one_subgoal_map_is_ldsc_on_its_one_plan_tree():
    ldsc = make_train(small_config(), n_seeds=1, chunk_steps=200)
    dsc = make_train(small_config(method="dsc", tree=None), n_seeds=1, chunk_steps=200)
    a, b = ldsc.init(jax.random.PRNGKey(4)), dsc.init(jax.random.PRNGKey(4))
    for _ in range(2):
        a, la = ldsc.train_chunk(a)
        b, lb = dsc.train_chunk(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_dsc_and_ddpg_pursue_only_the_final_goal():
    env = envs_mjx.make("point_maze")
    dsc = LDSC(LDSCConfig(method="dsc"), env, None)
    for events in ([], [["key"]], [["key"], ["remote"]], [["remote", "key"]]):
        assert walk(dsc, env, 0, *events) == [False, False, True]
    assert dsc.O == 5 and dsc.tree_subgoals.tolist() == [False, False, True]
    ddpg = LDSC(LDSCConfig(method="ddpg"), env, None)
    assert ddpg.O == 1
    with pytest.raises(ValueError, match="method"):
        LDSCConfig(method="ppo")


def test_flat_ddpg_reaches_the_nearby_goal():
    trainer = make_train(small_config(method="ddpg", tree=None), n_seeds=2, chunk_steps=500)
    state = trainer.init(jax.random.PRNGKey(1))
    logs = []
    for _ in range(10):
        state, log = trainer.train_chunk(state)
        logs.append(log)
    success = np.concatenate([l.success for l in logs])
    seed = np.concatenate([l.seed for l in logs])
    steps = np.concatenate([l.episode_steps for l in logs])
    # Random exploration already finds the goal 3 units away in about a third of the first
    # episodes; the better seed must clearly improve on that, in success and in speed.
    gain = [success[seed == s][-30:].mean() - success[seed == s][:20].mean() for s in range(2)]
    best = int(np.argmax(gain))
    assert gain[best] >= 0.25, gain
    assert steps[seed == best][-30:].mean() < steps[seed == best][:20].mean() - 5
    assert int(np.asarray(state.options.trained[:, :, 1:]).sum()) == 0      # flat: no options
