"""DDPG learner (Lillicrap et al. 2016) as pure functions over a `DDPGState`.

Follows the Deep Skill Chaining option-policy implementation: OU exploration noise scaled by
a linearly decaying epsilon, critic L2 weight decay, one critic and one actor gradient step
per update, then Polyak-averaged targets. All functions are jit-able and vmap-able over a
leading axis of stacked states (one learner per option).
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import jax
import jax.numpy as jnp
import optax
from flax import struct

from config_fields import check, setting
from ldsc_jax.learners import slot_update
from ldsc_jax.learners.common import keep_if_no_data, select, weighted_mean
from ldsc_jax.learners.types import Transition
from ldsc_jax.networks import ACTOR_NORMS, Actor, Critic, mlp_layer_sizes, mlp_norm


@dataclasses.dataclass(frozen=True)
class DDPGConfig:
    """DDPG hyper-parameters (defaults: DDPG paper / Deep Skill Chaining). A sweep varies the
    numbers as data (per-element values of one compiled program) and what sets shapes or code
    (widths, normalisation, batch, noise reset) as programs of their own."""

    hidden: Sequence[int] = setting((400, 300), "widths")  # actor and critic hidden widths
    # After each hidden ReLU of the actor: "none", "layer" or "batch" (DSC: batch).
    actor_norm: str = setting("layer", ACTOR_NORMS)
    actor_lr: float = setting(1e-4, "> 0", varies="data")
    # Adam's epsilon for the actor (PyTorch's and optax's default); a larger one makes steps scale
    # with small gradients instead of being ~actor_lr each.
    actor_adam_eps: float = setting(1e-8, "> 0", varies="data")
    critic_lr: float = setting(1e-3, "> 0", varies="data")
    critic_weight_decay: float = setting(1e-2, ">= 0", varies="data")  # PyTorch-Adam-style L2: wd * params added
    tau: float = setting(0.01, "(0, 1]", varies="data")  # target <- tau * online + (1 - tau) * target
    batch_size: int = setting(64, "int >= 1")
    ou_theta: float = setting(0.15, ">= 0", varies="data")
    ou_sigma: float = setting(0.2, ">= 0", varies="data")
    # DSC: 1e-2, a correlation time of 667 steps (docs/ALGORITHM.md, "Exploration noise").
    ou_dt: float = setting(1.0, "> 0", varies="data")
    ou_reset: bool = setting(False, "bool")  # zero the OU state at every episode start (DDPG's; DSC never resets it)
    eps_start: float = setting(1.0, ">= 0", varies="data")  # scale of the OU noise
    # Linear decrements of the noise scale per exploring `act` call: of global options (DSC) and of
    # learned options (DSC: OPTION_LINEAR_EPS_DECAY).
    eps_decay: float = setting(1e-5, ">= 0", varies="data")
    eps_decay_option: float = setting(2e-5, ">= 0", varies="data")
    eps_min: float = setting(0.0, ">= 0", varies="data")
    # actor loss += action_l2 * mean(mu(s)^2) (HER's DDPG uses 1.0; DSC has none).
    action_l2: float = setting(0.0, ">= 0", varies="data")
    # actor loss += preact_l2 * mean(z(s)^2), z the pre-tanh output (keeps tanh unsaturated; DSC has
    # none; docs/RESULTS.md, "Point Maze").
    preact_l2: float = setting(0.01, ">= 0", varies="data")

    def __post_init__(self):
        check(self)


@struct.dataclass
class DDPGState:
    actor_params: dict           # flax variables: "params" (and "batch_stats" with a BatchNorm actor)
    critic_params: dict
    target_actor_params: dict
    target_critic_params: dict
    actor_opt_state: optax.OptState
    critic_opt_state: optax.OptState
    ou_noise: jax.Array  # [action_size]
    epsilon: jax.Array  # float32 scalar
    n_updates: jax.Array  # int32 scalar


def _actor(params) -> Actor:
    *hidden, action_size = mlp_layer_sizes(params)
    return Actor(action_size=action_size, hidden=tuple(hidden), norm=mlp_norm(params))


def _critic(config: DDPGConfig) -> Critic:
    return Critic(hidden=tuple(config.hidden))


CRITIC_ADAM_EPS = 1e-8       # optax's default


def _optimizers(config: DDPGConfig) -> tuple[optax.GradientTransformation, optax.GradientTransformation]:
    actor_tx = optax.adam(config.actor_lr, eps=config.actor_adam_eps)
    critic_tx = optax.chain(
        optax.add_decayed_weights(config.critic_weight_decay), optax.adam(config.critic_lr, eps=CRITIC_ADAM_EPS)
    )
    return actor_tx, critic_tx


def _adam_states(state: DDPGState) -> tuple[optax.ScaleByAdamState, optax.ScaleByAdamState]:
    """The actor's and the critic's Adam states inside their `_optimizers` chains."""
    return state.actor_opt_state[0], state.critic_opt_state[1][0]


def _with_adam_states(state: DDPGState, actor_adam: optax.ScaleByAdamState,
                      critic_adam: optax.ScaleByAdamState) -> DDPGState:
    """`state` with these Adam states in place of those `_adam_states` reads."""
    decay, (_, *critic_rest) = state.critic_opt_state
    return state.replace(actor_opt_state=(actor_adam, *state.actor_opt_state[1:]),
                         critic_opt_state=(decay, (critic_adam, *critic_rest)))


def init(key: jax.Array, config: DDPGConfig, obs_size: int, action_size: int) -> DDPGState:
    """Fresh learner; target networks start as copies of the online networks."""
    actor_key, critic_key = jax.random.split(key)
    obs = jnp.zeros((obs_size,))
    actor_params = Actor(action_size=action_size, hidden=tuple(config.hidden), norm=config.actor_norm).init(
        actor_key, obs)
    critic_params = _critic(config).init(critic_key, obs, jnp.zeros((action_size,)))
    actor_tx, critic_tx = _optimizers(config)
    return DDPGState(
        actor_params=actor_params,
        critic_params=critic_params,
        target_actor_params=actor_params,
        target_critic_params=critic_params,
        actor_opt_state=actor_tx.init(actor_params["params"]),
        critic_opt_state=critic_tx.init(critic_params),
        ou_noise=jnp.zeros((action_size,)),
        epsilon=jnp.float32(config.eps_start),
        n_updates=jnp.int32(0),
    )


def greedy_action(params, obs: jax.Array) -> jax.Array:
    """Deterministic actor output mu(obs) in [-1, 1] (works for any leading batch shape); a
    BatchNorm actor uses its running averages, as DSC's acts in eval mode."""
    return _actor(params).apply(params, obs)


def _actor_on_batch(params, obs: jax.Array, mask: jax.Array) -> tuple[jax.Array, dict]:
    """The pre-tanh output z(obs) (mu = tanh z) for a training batch [B, obs] and the actor's
    variables afterwards: a BatchNorm actor normalises with the statistics of the rows where
    `mask` holds and updates its running averages (PyTorch's train mode)."""
    actor = _actor(params)
    if "batch_stats" not in params:
        return actor.apply(params, obs, preactivation=True), params
    z, updated = actor.apply(params, obs, train=True, mask=mask, preactivation=True, mutable=["batch_stats"])
    return z, {**params, **updated}


def ou_step(noise: jax.Array, key: jax.Array, config: DDPGConfig) -> jax.Array:
    """One Ornstein-Uhlenbeck step: x + theta * (0 - x) * dt + sigma * sqrt(dt) * N(0, 1)."""
    gaussian = jax.random.normal(key, noise.shape)
    return (
        noise
        - config.ou_theta * noise * config.ou_dt
        + config.ou_sigma * jnp.sqrt(config.ou_dt) * gaussian
    )


def decayed_epsilon(epsilon: jax.Array, config: DDPGConfig, decay: float | jax.Array) -> jax.Array:
    """The noise scale after one exploring act: max(epsilon - decay, eps_min)."""
    return jnp.maximum(epsilon - decay, config.eps_min)


def act(
    state: DDPGState, config: DDPGConfig, obs: jax.Array, key: jax.Array, explore: bool | jax.Array,
    eps_decay: float | jax.Array | None = None,
) -> tuple[jax.Array, DDPGState]:
    """Action for a single obs [obs_size].

    When exploring: clip(mu(obs) + epsilon * ou, -1, 1) with the OU process advanced one step,
    then epsilon <- max(epsilon - eps_decay, eps_min) (`eps_decay` defaults to
    `config.eps_decay`). Otherwise mu(obs) and the state is returned unchanged. `explore` may
    be a traced bool.
    """
    explore = jnp.asarray(explore, bool)
    noise = jnp.where(explore, ou_step(state.ou_noise, key, config), state.ou_noise)
    mu = greedy_action(state.actor_params, obs)
    action = jnp.where(explore, jnp.clip(mu + state.epsilon * noise, -1.0, 1.0), mu)
    decayed = decayed_epsilon(state.epsilon, config, config.eps_decay if eps_decay is None else eps_decay)
    epsilon = jnp.where(explore, decayed, state.epsilon).astype(jnp.float32)
    return action, state.replace(ou_noise=noise, epsilon=epsilon)


def td_target(state: DDPGState, config: DDPGConfig, batch: Transition, mask: jax.Array | None = None) -> jax.Array:
    """y = r + discount * Q'(s', mu'(s')), with `batch.discount` = gamma^k * (1 - done) given.

    A BatchNorm target actor normalises with the statistics of the next observations (rows
    where `mask` holds), as DSC's target actor, which stays in train mode."""
    mask = jnp.ones(batch.reward.shape, bool) if mask is None else mask
    return _td_target(state.target_actor_params, state.target_critic_params, config, batch, mask)


def _td_target(target_actor_params, target_critic_params, config: DDPGConfig, batch: Transition, mask) -> jax.Array:
    next_z, _ = _actor_on_batch(target_actor_params, batch.next_obs, mask)
    next_q = _critic(config).apply(target_critic_params, batch.next_obs, jnp.tanh(next_z))
    return batch.reward + batch.discount * next_q


def _critic_loss(params, config: DDPGConfig, batch: Transition, y: jax.Array, weight: jax.Array):
    """(weighted mean of (Q(s, a) - y)^2, Q(s, a))."""
    q = _critic(config).apply(params, batch.obs, batch.action)
    return weighted_mean(weight, (q - y) ** 2), q


def _actor_loss(params, actor_params, critic_params, config: DDPGConfig, batch: Transition, weight: jax.Array):
    """(weighted mean of the penalties - Q(s, mu(s)), the actor's variables after the batch):
    `params` replaces the actor's "params"."""
    z, variables = _actor_on_batch({**actor_params, "params": params}, batch.obs, weight > 0)
    mu = jnp.tanh(z)
    q_pi = _critic(config).apply(critic_params, batch.obs, mu)
    penalty = config.action_l2 * jnp.mean(mu ** 2, axis=-1) + config.preact_l2 * jnp.mean(z ** 2, axis=-1)
    return weighted_mean(weight, penalty - q_pi), variables


@jax.named_scope("ddpg_update")
def update(
    state: DDPGState, config: DDPGConfig, batch: Transition, weight: jax.Array | None = None,
    actor_step: bool | jax.Array = True,
) -> tuple[DDPGState, dict]:
    """One critic step, one actor step (against the updated critic), then soft target updates.

    `batch` leaves have a leading [B] axis. The learner never multiplies by gamma: discounting
    and termination are fully contained in `batch.discount`. `weight` [B] (default ones)
    weights each sample as sum(w * loss) / max(sum(w), 1); if sum(w) == 0 (e.g. an empty
    replay buffer) the state is returned unchanged, so callers need no `lax.cond`. Where
    `actor_step` (a traced bool allowed) is false only the critic learns: the actor and its
    optimiser state are kept.
    """
    if weight is None:
        weight = jnp.ones_like(batch.reward)
    actor_tx, critic_tx = _optimizers(config)
    y = jax.lax.stop_gradient(td_target(state, config, batch, weight > 0))
    (critic_loss, q), grads = jax.value_and_grad(_critic_loss, has_aux=True)(
        state.critic_params, config, batch, y, weight)
    updates, critic_opt_state = critic_tx.update(grads, state.critic_opt_state, state.critic_params)
    critic_params = optax.apply_updates(state.critic_params, updates)
    (actor_loss, variables), grads = jax.value_and_grad(_actor_loss, has_aux=True)(
        state.actor_params["params"], state.actor_params, critic_params, config, batch, weight)
    updates, actor_opt_state = actor_tx.update(grads, state.actor_opt_state, state.actor_params["params"])
    actor_params = {**variables, "params": optax.apply_updates(state.actor_params["params"], updates)}
    actor_params, actor_opt_state = select(actor_step, (actor_params, actor_opt_state),
                                           (state.actor_params, state.actor_opt_state))
    # Targets track the parameters only (DSC's soft update skips BatchNorm's running averages).
    target_actor_params = {**state.target_actor_params, "params": optax.incremental_update(
        actor_params["params"], state.target_actor_params["params"], config.tau)}

    new_state = state.replace(
        actor_params=actor_params,
        critic_params=critic_params,
        target_actor_params=target_actor_params,
        target_critic_params=optax.incremental_update(
            critic_params, state.target_critic_params, config.tau
        ),
        actor_opt_state=actor_opt_state,
        critic_opt_state=critic_opt_state,
        n_updates=state.n_updates + 1,
    )
    metrics = {"critic_loss": critic_loss, "actor_loss": actor_loss, "q_mean": weighted_mean(weight, q)}
    return keep_if_no_data(weight, new_state, state), metrics


@jax.named_scope("ddpg_update")
def update_slots(stack: DDPGState, config: DDPGConfig, slots: jax.Array, batch: Transition, weight: jax.Array,
                 actor_step: jax.Array, interpret: bool | None = None) -> DDPGState:
    """`update` of K distinct slots of a learner stack (leaves [M, ...]) at once, with Adam and the
    targets updated where the learners lie (`slot_update`): slot `slots[k]` learns from `batch`
    [K, B] with `weight` [K, B], its actor only where `actor_step[k]`. The same as gathering each
    slot, `update` and scattering it back, without the gathered copies of the optimiser states and
    targets; a slot whose weights sum to 0 is left as it is. A BatchNorm actor is not supported."""
    if "batch_stats" in stack.actor_params:
        raise ValueError("update_slots: a BatchNorm actor (ddpg.actor_norm=batch) needs `update`")
    take = lambda tree: jax.tree.map(lambda x: x[slots], tree)
    has_data = jnp.sum(weight, -1) > 0
    actor_on = has_data & actor_step
    actor_adam, critic_adam = _adam_states(stack)

    def critic_grads(critic_params, target_actor, target_critic, batch, weight):
        y = jax.lax.stop_gradient(_td_target(target_actor, target_critic, config, batch, weight > 0))
        return jax.grad(lambda p: _critic_loss(p, config, batch, y, weight)[0])(critic_params)

    def in_place(params, adam, target, grads, step_on, scal, weight_decay=False):
        leaves = [slot_update.update_slots(list(x), g, slots, step_on, has_data, scal, weight_decay, interpret)
                  for x, g in zip(zip(*(jax.tree.leaves(t) for t in (params, adam.mu, adam.nu, target))),
                                  jax.tree.leaves(grads))]
        tree = lambda i: jax.tree.unflatten(jax.tree.structure(params), [x[i] for x in leaves])
        adam = adam._replace(count=adam.count.at[slots].add(step_on.astype(adam.count.dtype)), mu=tree(1), nu=tree(2))
        return tree(0), adam, tree(3)

    grads = jax.vmap(critic_grads)(take(stack.critic_params), take(stack.target_actor_params),
                                   take(stack.target_critic_params), batch, weight)
    scal = slot_update.scalars(take(critic_adam.count), config.critic_lr, CRITIC_ADAM_EPS, config.tau,
                               config.critic_weight_decay)
    critic_params, critic_adam, target_critic = in_place(stack.critic_params, critic_adam, stack.target_critic_params,
                                                         grads, has_data, scal, True)

    def actor_grads(actor_params, critic_params, batch, weight):
        loss = lambda p: _actor_loss(p, actor_params, critic_params, config, batch, weight)[0]
        return jax.grad(loss)(actor_params["params"])

    grads = jax.vmap(actor_grads)(take(stack.actor_params), take(critic_params), batch, weight)
    scal = slot_update.scalars(take(actor_adam.count), config.actor_lr, config.actor_adam_eps, config.tau)
    actor, actor_adam, target_actor = in_place(stack.actor_params["params"], actor_adam,
                                               stack.target_actor_params["params"], grads, actor_on, scal)
    stack = stack.replace(
        actor_params={**stack.actor_params, "params": actor}, critic_params=critic_params,
        target_actor_params={**stack.target_actor_params, "params": target_actor},
        target_critic_params=target_critic,
        n_updates=stack.n_updates.at[slots].add(has_data.astype(stack.n_updates.dtype)))
    return _with_adam_states(stack, actor_adam, critic_adam)
