"""The option repertoire of one seed: fixed-capacity tables of options per subgoal.

Options belong to subgoals (so they are reused wherever a subgoal appears in the tree).
Subgoal g owns slots 0..O-1 (O = 1 + max_options):
  slot 0   the global option: initiation everywhere, terminates when g is achieved;
  slot 1   the goal option: terminates when g is achieved;
  slot k>1 a chain option: terminates inside the initiation set of slot k-1.
A slot is `created` when it starts gestating (collecting positive examples) and `trained`
once its initiation classifier is fitted; only trained slots (and slot 0) can be chosen.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from ldsc_jax import classifiers
from ldsc_jax.classifiers import RBFClassifier


@struct.dataclass
class OptionTable:
    created: jax.Array          # [S, O] bool
    trained: jax.Array          # [S, O] bool (slot 0 always)
    frontier: jax.Array         # [S] int32: the gestating slot, -1 once the chain is done or full
    hits: jax.Array             # [S, O] int32: gestation hits so far
    hit_latch: jax.Array        # [S, O] bool: already hit in this episode
    init_execs: jax.Array       # [S, O] int32: executions since the classifier was first fitted
    needs_fit: jax.Array        # [S, O] bool: refit the classifier at the next chunk boundary
    examples_xy: jax.Array      # [S, O, C, 2]
    examples_pos: jax.Array     # [S, O, C] bool
    examples_valid: jax.Array   # [S, O, C] bool
    examples_next: jax.Array    # [S, O] int32 ring index
    classifier: RBFClassifier   # leaves [S, O, ...]
    executions: jax.Array       # [S, O] int32
    successes: jax.Array        # [S, O] int32
    starts_xy: jax.Array        # [S, M, 2] positions where subgoal g was chosen
    starts_n: jax.Array         # [S] int32 (total recorded; ring of M)
    created_at: jax.Array       # [S, O] int32: env step at which the classifier was first fitted (-1)
    trigger_obs: jax.Array      # [S, O, G, obs]: where the option that caused each gestation hit started
    trigger_option: jax.Array   # [S, O, G] int32: that option's slot (DSC's `final_transitions`)
    needs_fill: jax.Array       # [S, O] bool: newly trained; its learner's data is still to be gathered


@struct.dataclass
class OptionData:
    """Which shared-replay transitions each option learns from (DSC keeps a buffer per option).

    `index[g, o]` is a ring of insertion numbers (see `replay.ReplayBuffer.added`) of the
    transitions that started inside the option's initiation set, or while it ran; slot 0 (the
    global option, initiation everywhere) learns from the whole replay and keeps no ring."""

    index: jax.Array            # [S, O, M] int32
    count: jax.Array            # [S, O] int32: entries written (ring position = count % M)


def init_data(n_subgoals: int, n_slots: int, memory: int) -> OptionData:
    return OptionData(index=jnp.zeros((n_subgoals, n_slots, memory), jnp.int32),
                      count=jnp.zeros((n_subgoals, n_slots), jnp.int32))


def record_data(data: OptionData, member: jax.Array, insertion: jax.Array) -> OptionData:
    """Append insertion number `insertion` to the ring of every slot where `member` [S, O] holds."""
    M = data.index.shape[-1]
    S, O = member.shape
    pos = data.count % M
    old = jnp.take_along_axis(data.index, pos[..., None], axis=-1)[..., 0]
    index = data.index.at[jnp.arange(S)[:, None], jnp.arange(O)[None, :], pos].set(jnp.where(member, insertion, old))
    return OptionData(index=index, count=data.count + member.astype(jnp.int32))


def init_table(n_subgoals: int, n_slots: int, capacity: int, start_memory: int, tree_subgoals: jax.Array,
               gestation: int = 1, obs_size: int = 1) -> OptionTable:
    """Empty repertoire: every subgoal of the tree has its global option and a gestating goal option."""
    S, O, C = n_subgoals, n_slots, capacity
    slot0 = jnp.zeros((S, O), bool).at[:, 0].set(True)
    in_tree = jnp.asarray(tree_subgoals, bool)
    created = slot0 | (jnp.zeros((S, O), bool).at[:, 1].set(True) & in_tree[:, None]) if O > 1 else slot0
    empty = RBFClassifier(support=jnp.zeros((S, O, C, 2)), coef=jnp.zeros((S, O, C)), offset=jnp.zeros((S, O)),
                          gamma=jnp.ones((S, O)), fitted=jnp.zeros((S, O), bool))
    zeros_i = jnp.zeros((S, O), jnp.int32)
    return OptionTable(
        created=created, trained=slot0, frontier=jnp.where(in_tree & (O > 1), 1, -1).astype(jnp.int32),
        hits=zeros_i, hit_latch=jnp.zeros((S, O), bool), init_execs=zeros_i, needs_fit=jnp.zeros((S, O), bool),
        examples_xy=jnp.zeros((S, O, C, 2)), examples_pos=jnp.zeros((S, O, C), bool),
        examples_valid=jnp.zeros((S, O, C), bool), examples_next=zeros_i, classifier=empty,
        executions=zeros_i, successes=zeros_i, starts_xy=jnp.zeros((S, start_memory, 2)),
        starts_n=jnp.zeros((S,), jnp.int32), created_at=jnp.full((S, O), -1, jnp.int32),
        trigger_obs=jnp.zeros((S, O, gestation, obs_size)), trigger_option=jnp.zeros((S, O, gestation), jnp.int32),
        needs_fill=jnp.zeros((S, O), bool))


def in_initiation(table: OptionTable, xy: jax.Array) -> jax.Array:
    """[S, O] initiation predicates at one position (slot 0: everywhere; untrained: nowhere)."""
    learned = jax.vmap(jax.vmap(classifiers.predict, in_axes=(0, None)), in_axes=(0, None))(table.classifier, xy)
    return (learned & table.trained).at[:, 0].set(True)


def termination(init: jax.Array, achieved: jax.Array) -> jax.Array:
    """[S, O] termination predicates given the initiation predicates [S, O] at the same state.

    Slots 0 and 1 terminate when their subgoal is achieved; slot k > 1 terminates inside the
    initiation set of slot k - 1 (or when the subgoal is achieved).
    """
    at_goal = jnp.broadcast_to(achieved[:, None], init.shape)
    parent_init = jnp.concatenate([jnp.zeros_like(init[:, :2]), init[:, 1:-1]], axis=1)
    return at_goal | parent_init


def termination_of(table: OptionTable, g: jax.Array, o: jax.Array, xy: jax.Array, achieved_g: jax.Array) -> jax.Array:
    """Termination of option (g, o) on a batch of positions xy [B, 2] with flags achieved_g [B]."""
    parent = jax.tree.map(lambda leaf: leaf[g, jnp.maximum(o - 1, 0)], table.classifier)
    in_parent = classifiers.predict(parent, xy) & (o > 1)
    return achieved_g | in_parent


def available(table: OptionTable, init: jax.Array, term: jax.Array, g: jax.Array) -> jax.Array:
    """[O] options that subgoal g may start here: trained, initiation true, termination false."""
    return table.trained[g] & init[g] & ~term[g]


def available_at(table: OptionTable, xy: jax.Array, achieved: jax.Array, g: jax.Array) -> jax.Array:
    """[B, O] options of subgoal g[b] available at xy[b] with flags achieved[b] (batched, current classifiers)."""
    def one(p, flags, gb):
        init = in_initiation(table, p)
        return available(table, init, termination(init, flags), gb)
    return jax.vmap(one)(xy, achieved, g)


def add_examples(table: OptionTable, g, o, xy: jax.Array, positive: jax.Array, valid: jax.Array) -> OptionTable:
    """Append up to len(xy) labelled positions to option (g, o)'s example ring (rows with valid=False skipped)."""
    C = table.examples_xy.shape[2]
    count = jnp.sum(valid)
    # Invalid rows go out of bounds and are dropped, so they never collide with real rows.
    idx = jnp.where(valid, (table.examples_next[g, o] + jnp.cumsum(valid) - 1) % C, C)
    ex_xy = table.examples_xy.at[g, o, idx].set(xy, mode="drop")
    ex_pos = table.examples_pos.at[g, o, idx].set(positive, mode="drop")
    ex_valid = table.examples_valid.at[g, o, idx].set(valid, mode="drop")
    return table.replace(examples_xy=ex_xy, examples_pos=ex_pos, examples_valid=ex_valid,
                         examples_next=table.examples_next.at[g, o].add(count.astype(jnp.int32)))


def record_subgoal_start(table: OptionTable, g, xy: jax.Array, valid: jax.Array) -> OptionTable:
    M = table.starts_xy.shape[1]
    i = table.starts_n[g] % M
    starts = table.starts_xy.at[g, i].set(jnp.where(valid, xy, table.starts_xy[g, i]))
    return table.replace(starts_xy=starts, starts_n=table.starts_n.at[g].add(valid.astype(jnp.int32)))


def fit_all(table: OptionTable, config) -> RBFClassifier:
    """Fit every slot's classifier from its examples (the DSC one-class / two-class rule)."""
    fit = lambda X, pos, valid: classifiers.fit_initiation(X, pos, valid, config)
    return jax.vmap(jax.vmap(fit))(table.examples_xy, table.examples_pos, table.examples_valid)


def coverage(table: OptionTable, clf: RBFClassifier) -> jax.Array:
    """[S, O] fraction of each subgoal's recorded start positions inside each slot's classifier."""
    M = table.starts_xy.shape[1]
    valid = jnp.arange(M)[None, :] < jnp.minimum(table.starts_n, M)[:, None]          # [S, M]
    inside = jax.vmap(lambda c, pts: jax.vmap(classifiers.predict, in_axes=(0, None))(c, pts))(clf, table.starts_xy)
    n = jnp.maximum(valid.sum(-1), 1)[:, None]
    return jnp.sum(inside & valid[:, None, :], axis=-1) / n
