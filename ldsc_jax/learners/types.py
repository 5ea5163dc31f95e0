"""Transition pytrees consumed by the learners and stored in the replay buffer."""

from __future__ import annotations

import jax
from flax import struct


@struct.dataclass
class Transition:
    """One-step transition for DDPG. `discount` = gamma^k * (1 - done), supplied by the caller."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    discount: jax.Array
    next_obs: jax.Array


@struct.dataclass
class SMDPTransition:
    """Option-level (SMDP) transition for DQN.

    `action` is the int32 option index, `reward` the discounted reward sum over the option's
    execution, `discount` = gamma^tau * (1 - done), and `next_mask` [n_actions] bool marks the
    options available at `next_obs`.
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    discount: jax.Array
    next_obs: jax.Array
    next_mask: jax.Array
