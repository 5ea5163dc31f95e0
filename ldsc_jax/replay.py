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
    added: jax.Array  # int32, rows written so far; row n % capacity holds insertion n while added - n <= capacity

    @property
    def capacity(self) -> int:
        return jax.tree.leaves(self.data)[0].shape[0]


def init(capacity: int, example_item: Any) -> ReplayBuffer:
    """Empty buffer whose rows have the shapes/dtypes of `example_item`."""
    data = jax.tree.map(
        lambda x: jnp.zeros((capacity, *jnp.shape(x)), jnp.asarray(x).dtype), example_item
    )
    return ReplayBuffer(data=data, insert_idx=jnp.int32(0), size=jnp.int32(0), added=jnp.int32(0))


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
    return ReplayBuffer(data=data, insert_idx=insert_idx.astype(jnp.int32), size=size.astype(jnp.int32),
                        added=(buffer.added + valid).astype(jnp.int32))


def add_many(buffer: ReplayBuffer, items: Any, valid: jax.Array) -> ReplayBuffer:
    """Write the rows of `items` (leaves [K, ...]) where `valid` [K] holds, in order, as K calls of
    `add` would: one fixed-size scatter whatever the number of valid rows."""
    valid = jnp.asarray(valid, bool)
    count = jnp.sum(valid).astype(jnp.int32)
    # Invalid rows go out of bounds and are dropped, so they never collide with real rows.
    rows = jnp.where(valid, (buffer.insert_idx + jnp.cumsum(valid) - 1) % buffer.capacity, buffer.capacity)
    data = jax.tree.map(lambda column, x: column.at[rows].set(x, mode="drop"), buffer.data, items)
    return ReplayBuffer(data=data, insert_idx=((buffer.insert_idx + count) % buffer.capacity).astype(jnp.int32),
                        size=jnp.minimum(buffer.size + count, buffer.capacity).astype(jnp.int32),
                        added=(buffer.added + count).astype(jnp.int32))


def insertion_numbers(buffer: ReplayBuffer) -> jax.Array:
    """[capacity] the insertion number of the row each slot holds (-1 for slots never written)."""
    rows = jnp.arange(buffer.capacity)
    age = (buffer.insert_idx - 1 - rows) % buffer.capacity       # 0 for the newest row
    return jnp.where(age < buffer.size, buffer.added - 1 - age, -1).astype(jnp.int32)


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
