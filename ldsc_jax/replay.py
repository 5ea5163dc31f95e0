"""Fixed-capacity circular replay buffer over an arbitrary pytree item (jit/vmap friendly)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class ReplayBuffer:
    """`data` mirrors the item pytree with a leading [capacity] axis on every leaf."""

    data: Any
    insert_idx: jax.Array  # int32, next row to write
    size: jax.Array  # int32, number of filled rows (<= capacity)

    @property
    def capacity(self) -> int:
        return jax.tree.leaves(self.data)[0].shape[0]


def init(capacity: int, example_item: Any) -> ReplayBuffer:
    """Empty buffer whose rows have the shapes/dtypes of `example_item`."""
    data = jax.tree.map(
        lambda x: jnp.zeros((capacity, *jnp.shape(x)), jnp.asarray(x).dtype), example_item
    )
    return ReplayBuffer(data=data, insert_idx=jnp.int32(0), size=jnp.int32(0))


def add(buffer: ReplayBuffer, item: Any, valid: bool | jax.Array = True) -> ReplayBuffer:
    """Write `item` at the insert index, overwriting the oldest row when full.

    With `valid=False` the buffer is returned unchanged (the written row keeps its old value),
    which keeps masked adds cheap under vmap: no `lax.cond`, just one row-sized select.
    """
    valid = jnp.asarray(valid, bool)
    idx = buffer.insert_idx

    def write(column, x):
        return column.at[idx].set(jnp.where(valid, x, column[idx]))

    data = jax.tree.map(write, buffer.data, item)
    insert_idx = jnp.where(valid, (idx + 1) % buffer.capacity, idx)
    size = jnp.where(valid, jnp.minimum(buffer.size + 1, buffer.capacity), buffer.size)
    return ReplayBuffer(data=data, insert_idx=insert_idx.astype(jnp.int32), size=size.astype(jnp.int32))


def sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> tuple[Any, jax.Array]:
    """Uniform sample (with replacement) of `batch_size` filled rows.

    Returns `(batch, weight)`; `weight` [batch_size] is 1.0 for real samples and 0.0 for all
    rows when the buffer is empty (then the batch is row 0 of zeros), so learners can mask
    the update instead of branching.
    """
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    batch = jax.tree.map(lambda column: column[idx], buffer.data)
    weight = jnp.full((batch_size,), buffer.size > 0, jnp.float32)
    return batch, weight


def can_sample(buffer: ReplayBuffer, batch_size: int) -> jax.Array:
    """True once the buffer holds at least `batch_size` rows."""
    return buffer.size >= batch_size
