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


def test_subgoal_mask_follows_tree_nodes_and_falls_back_off_tree():
    env, tree = tree_of("tunnel")   # subgoals: checkpoint, key1, key2, goal
    agent = LDSC(LDSCConfig(map="tunnel"), env, tree)
    m = lambda *flags: np.asarray(agent.subgoal_mask(jnp.array(flags, bool), 0)).tolist()
    assert m(0, 0, 0, 0) == [True, False, False, False]             # root -> checkpoint
    assert m(1, 0, 0, 0) == [False, True, True, False]              # key1 or key2
    assert m(1, 1, 0, 0) == [False, False, True, True]              # key2 or goal
    assert m(1, 0, 1, 0) == [False, True, False, False]             # key2 taken first -> key1
    # {key1} without the checkpoint is not a tree node: the map's own rules decide (nothing
    # is reachable but the checkpoint, whose prerequisites are empty).
    assert m(0, 1, 0, 0) == [True, False, False, False]
    env, tree = tree_of("e_maze")
    agent = LDSC(LDSCConfig(map="e_maze"), env, tree)
    assert np.asarray(agent.subgoal_mask(jnp.array([0, 0, 0], bool), 0)).tolist() == [True, True, False]


def _table_with_goal_option(center=(3.0, 0.0)):
    """One subgoal, three slots; slot 1 trained on a blob around `center`."""
    table = opt.init_table(1, 3, 64, 4, np.array([True]))
    from ldsc_jax.classifiers import ClassifierConfig, fit_one_class
    pts = jnp.asarray(np.random.default_rng(0).normal(center, 0.5, (64, 2)), jnp.float32)
    clf = fit_one_class(pts, jnp.ones(64, bool), ClassifierConfig())
    classifier = jax.tree.map(lambda all_, one: all_.at[0, 1].set(one), table.classifier, clf)
    return table.replace(classifier=classifier, trained=table.trained.at[0, 1].set(True))


def test_initiation_termination_and_availability():
    table = _table_with_goal_option()
    at_goal_area, far = jnp.array([3.0, 0.0]), jnp.array([-3.0, 0.0])
    init = opt.in_initiation(table, at_goal_area)
    assert np.asarray(init).tolist() == [[True, True, False]]        # global everywhere; untrained nowhere
    assert np.asarray(opt.in_initiation(table, far)).tolist() == [[True, False, False]]
    term = opt.termination(init, jnp.array([False]))
    # Slot 2 (chain child of slot 1) terminates inside slot 1's initiation set.
    assert np.asarray(term).tolist() == [[False, False, True]]
    assert np.asarray(opt.termination(init, jnp.array([True]))).tolist() == [[True, True, True]]
    assert np.asarray(opt.available(table, init, term, 0)).tolist() == [True, True, False]
    # Batched relabelling for option (0, 2) agrees with the per-state predicate.
    xy = jnp.array([[3.0, 0.0], [-3.0, 0.0]])
    assert np.asarray(opt.termination_of(table, 0, 2, xy, jnp.array([False, False]))).tolist() == [True, False]
    assert np.asarray(opt.termination_of(table, 0, 1, xy, jnp.array([False, True]))).tolist() == [False, True]


def test_example_ring_skips_invalid_rows_and_wraps():
    table = opt.init_table(1, 2, 8, 4, np.array([True]))
    xy = jnp.arange(12, dtype=jnp.float32).reshape(6, 2)
    valid = jnp.array([True, False, True, True, False, True])
    table = opt.add_examples(table, 0, 1, xy, jnp.ones(6, bool), valid)
    assert int(table.examples_next[0, 1]) == 4
    np.testing.assert_array_equal(table.examples_xy[0, 1, :4], xy[np.asarray(valid)])
    assert np.asarray(table.examples_valid[0, 1]).tolist() == [True] * 4 + [False] * 4
    table = opt.add_examples(table, 0, 1, xy + 100, jnp.zeros(6, bool), jnp.ones(6, bool))
    assert int(table.examples_next[0, 1]) == 10 and bool(table.examples_valid[0, 1].all())
    # Rows 4..7 then 0..1 were overwritten by the second batch (ring of 8).
    np.testing.assert_array_equal(table.examples_xy[0, 1, [4, 5, 6, 7, 0, 1]], xy + 100)
    assert not bool(table.examples_pos[0, 1, 0]) and bool(table.examples_pos[0, 1, 2])


def test_structural_update_creates_option_from_gestation_and_copies_global_learner():
    config = small_config(max_options=2)
    trainer = make_train(config, n_seeds=1, chunk_steps=10)
    agent = trainer.agent
    state = jax.tree.map(lambda x: x[0], trainer.init(jax.random.PRNGKey(0)))
    table = state.options
    pts = jnp.asarray(np.random.default_rng(1).normal((2.5, 0.0), 0.4, (config.example_capacity, 2)), jnp.float32)
    table = table.replace(examples_xy=table.examples_xy.at[0, 1].set(pts),
                          examples_pos=table.examples_pos.at[0, 1].set(True),
                          examples_valid=table.examples_valid.at[0, 1].set(True),
                          needs_fit=table.needs_fit.at[0, 1].set(True), hits=table.hits.at[0, 1].set(5))
    # The subgoal was chosen near the start, far from the new initiation set: chaining goes on.
    table = opt.record_subgoal_start(table, 0, jnp.array([0.0, 0.0]), jnp.bool_(True))
    new = agent.structural_update(state.replace(options=table))
    t = new.options
    assert bool(t.trained[0, 1]) and bool(t.classifier.fitted[0, 1])
    assert int(t.frontier[0]) == 2 and bool(t.created[0, 2]) and not bool(t.trained[0, 2])
    assert not bool(t.needs_fit.any())
    glob = jax.tree.map(lambda x: x[0, 0], new.learners.actor_params)
    copied = jax.tree.map(lambda x: x[0, 1], new.learners.actor_params)
    untouched = jax.tree.map(lambda x: x[0, 2], new.learners.actor_params)
    assert all(jax.tree.leaves(jax.tree.map(lambda a, b: bool(jnp.array_equal(a, b)), glob, copied)))
    assert not all(jax.tree.leaves(jax.tree.map(lambda a, b: bool(jnp.array_equal(a, b)), glob, untouched)))
    # A start position inside the new set stops the chain instead.
    table2 = opt.record_subgoal_start(table, 0, jnp.array([2.5, 0.0]), jnp.bool_(True))
    table2 = opt.record_subgoal_start(table2, 0, jnp.array([2.6, 0.1]), jnp.bool_(True))
    t2 = agent.structural_update(state.replace(options=table2)).options
    assert bool(t2.trained[0, 1]) and int(t2.frontier[0]) == -1 and not bool(t2.created[0, 2])


@pytest.fixture(scope="module")
def tiny_run():
    """2 seeds trained on the tiny room for 16 chunks of 500 steps (the shared compiled fixture)."""
    trainer = make_train(small_config(), n_seeds=2, chunk_steps=500)
    state = trainer.init(jax.random.PRNGKey(0))
    logs = []
    for _ in range(16):
        state, log = trainer.train_chunk(state)
        logs.append(log)
    return trainer, state, logs


def test_ldsc_learns_the_tiny_room_end_to_end(tiny_run):
    trainer, state, logs = tiny_run
    success = np.concatenate([l.success for l in logs])
    seed = np.concatenate([l.seed for l in logs])
    steps = np.concatenate([l.episode_steps for l in logs])
    late = [success[seed == s][-30:].mean() for s in range(2)]
    early = [success[seed == s][:20].mean() for s in range(2)]
    assert max(late) >= 0.8 and max(late) > max(early), (early, late)
    best = int(np.argmax(late))
    assert steps[seed == best][-30:].mean() < 20       # about 3-5 steps when solved (limit 60)
    ev = trainer.evaluate(state)
    assert bool(ev["success"][best]) and ev["steps"][best] <= 20
    # Skill chaining ran: the goal option gestated (5 hits), got a classifier and is used.
    t = state.options
    assert int(t.hits[best, 0, 1]) == 5 and bool(t.trained[best, 0, 1])
    assert int(t.executions[best, 0, 1]) > 0 and int(t.successes[best, 0, 1]) > 0
    from ldsc_jax.classifiers import predict
    clf = jax.tree.map(lambda x: x[best, 0, 1], t.classifier)
    assert bool(predict(clf, jnp.array([2.0, 0.0])))        # one unit before the goal: inside (positives are approaches)
    # Metrics are consistent: returns are -(steps - 1) on success and -steps otherwise.
    ret = np.concatenate([l.episode_return for l in logs])
    np.testing.assert_array_equal(ret, np.where(success, -(steps - 1), -steps))


def test_seed_in_a_batch_equals_the_seed_alone():
    config = small_config()
    batch = make_train(config, n_seeds=3, chunk_steps=150)
    alone = make_train(config, n_seeds=1, chunk_steps=150)
    sb = batch.init(jax.random.PRNGKey(7))
    sa = alone.init(jax.random.PRNGKey(7), first_seed=2)
    for _ in range(2):
        sb, lb = batch.train_chunk(sb)
        sa, la = alone.train_chunk(sa)
    pick = lambda s: jax.tree.map(lambda x: np.asarray(x[2:3]), s)
    for a, b in zip(jax.tree.leaves(pick(sb)), jax.tree.leaves(jax.tree.map(np.asarray, sa))):
        np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-3)  # batched XLA kernels round differently
    np.testing.assert_array_equal(lb.episode_steps[lb.seed == 2], la.episode_steps)


def test_checkpoint_restore_continues_bitwise(tmp_path):
    config = small_config()
    trainer = make_train(config, n_seeds=2, chunk_steps=100)
    straight = trainer.init(jax.random.PRNGKey(3))
    for _ in range(3):
        straight, _ = trainer.train_chunk(straight)
    state = trainer.init(jax.random.PRNGKey(3))
    for _ in range(2):
        state, _ = trainer.train_chunk(state)
    ckpt = Checkpoints(tmp_path / "ck")
    ckpt.save(2, state, {"chunk": 2, "config": dataclasses.asdict(config)})
    ckpt.close()
    del state
    ckpt = Checkpoints(tmp_path / "ck")
    like = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
    restored, meta = ckpt.restore(like)
    assert meta["chunk"] == 2 and meta["config"]["map"] == config.map
    restored, _ = trainer.train_chunk(restored)
    for a, b in zip(jax.tree.leaves(straight), jax.tree.leaves(restored)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_config_rejects_impossible_capacities():
    with pytest.raises(ValueError, match="max_options"):
        LDSCConfig(max_options=0)
    with pytest.raises(ValueError, match="example_capacity"):
        LDSCConfig(example_capacity=10, positive_window=20)
    with pytest.raises(ValueError, match="replay_capacity"):
        LDSCConfig(replay_capacity=10)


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
    for flags in ([0, 0, 0], [1, 0, 0], [1, 1, 0]):
        assert np.asarray(dsc.subgoal_mask(jnp.array(flags, bool), 0)).tolist() == [False, False, True]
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
