"""Small pure helpers shared by the learners and the agents."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def weighted_mean(weight: jax.Array, x: jax.Array) -> jax.Array:
    """sum(weight * x) / max(sum(weight), 1): 0 for an empty batch."""
    return jnp.sum(weight * x) / jnp.maximum(jnp.sum(weight), 1.0)


def select(pred: jax.Array, new, old):
    """`new` where `pred` holds, else `old`, leafwise; `pred`'s axes are the leaves' leading axes."""
    pred = jnp.asarray(pred)
    return jax.tree.map(lambda a, b: jnp.where(pred.reshape(pred.shape + (1,) * (a.ndim - pred.ndim)), a, b),
                        new, old)


def keep_if_no_data(weight: jax.Array, new, old):
    """`new`, or `old` when the batch weights sum to 0 (an update without data is no update)."""
    return select(jnp.sum(weight) > 0, new, old)
