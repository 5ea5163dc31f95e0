"""Adam's step and the soft target update of chosen slots of a stacked parameter, in place.

A learner stack keeps each parameter as one array [M, ...] over its M slots (with Adam's moments
and the target networks alongside). Updating K of the slots the usual way gathers them, updates
the copies and scatters them back: under `vmap` XLA keeps both as passes of their own. Here a
Pallas kernel reads each chosen slot's weights, moments and target where they lie and writes them
back in place (`input_output_aliases`), block by block; a parameter's last partial block, and any
parameter smaller than a block, takes the same arithmetic in XLA. On a GPU the kernel is Triton's:
Pallas's Mosaic GPU backend, the default of some jax versions, would stage each whole stack in
shared memory, which does not fit. The arithmetic is optax's
(`add_decayed_weights`, `adam`, `apply_updates`, `incremental_update`), operation for operation.
Off a GPU the kernel runs in Pallas's interpret mode (slow: for tests).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as pl_triton

BLOCK = 1024                 # floats per kernel program
B1, B2 = 0.9, 0.999          # Adam's decay rates (optax's defaults, which DDPGConfig's optimisers use)
SCALARS = ("bias_correction_1", "bias_correction_2", "lr", "eps", "weight_decay", "tau", "one_minus_tau")


def adam_step(p, m, v, g, bc1, bc2, lr, eps, weight_decay=None):
    """(p, m, v) after optax's [add_decayed_weights], adam and apply_updates, given the bias
    corrections 1 - b^count of the step being taken."""
    if weight_decay is not None:
        g = g + weight_decay * p
    m = (1 - B1) * g + B1 * m
    v = (1 - B2) * (g * g) + B2 * v
    u = (m / bc1) / (jnp.sqrt(v / bc2 + 0.0) + eps)
    return p + (-lr) * u, m, v


def soft_update(p, t, tau, one_minus_tau):
    """optax.incremental_update(p, t, tau), with 1 - tau given as optax computes it."""
    return tau * p + one_minus_tau * t


def scalars(count, lr, eps, tau, weight_decay=0.0) -> jax.Array:
    """[K, 7] (`SCALARS`) for K slots whose Adam counts before the step are `count` [K]."""
    count = count + 1
    ones = jnp.ones(count.shape, jnp.float32)
    columns = (1 - B1 ** count, 1 - B2 ** count, lr * ones, eps * ones, weight_decay * ones, tau * ones,
               (1.0 - tau) * ones)
    return jnp.stack([jnp.asarray(c, jnp.float32) for c in columns], -1)


def _kernel(weight_decay: bool):
    def kernel(slot_ref, step_ref, target_ref, scal_ref, g_ref, p_in, m_in, v_in, t_in, p_ref, m_ref, v_ref, t_ref):
        del p_in, m_in, v_in, t_in                          # the same buffers as the outputs
        k, j = pl.program_id(0), pl.program_id(1)
        slot = slot_ref[k]
        cols = pl.ds(pl.multiple_of(j * BLOCK, BLOCK), BLOCK)
        bc1, bc2, lr, eps, wd, tau, keep = (scal_ref[k, i] for i in range(len(SCALARS)))

        @pl.when(step_ref[k] != 0)
        def _():
            p, m, v = adam_step(p_ref[slot, cols], m_ref[slot, cols], v_ref[slot, cols], g_ref[k, cols],
                                bc1, bc2, lr, eps, wd if weight_decay else None)
            p_ref[slot, cols], m_ref[slot, cols], v_ref[slot, cols] = p, m, v

        @pl.when(target_ref[k] != 0)
        def _():
            t_ref[slot, cols] = soft_update(p_ref[slot, cols], t_ref[slot, cols], tau, keep)
    return kernel


def update_slots(stacks, grads, slots, step_on, target_on, scal, weight_decay: bool = False,
                 interpret: bool | None = None):
    """(p, m, v, t) of one parameter, each [M, ...], after slot `slots[k]` has taken Adam's step on
    `grads[k]` where `step_on[k]` and then its target's soft update where `target_on[k]`.

    `slots` [K] must be distinct wherever either flag holds; `scal` [K, 7] as `scalars` makes it;
    with `weight_decay`, its column adds decayed weights to the gradient first (the critic's)."""
    interpret = jax.default_backend() != "gpu" if interpret is None else interpret
    M, shape = stacks[0].shape[0], stacks[0].shape[1:]
    n, K = int(np.prod(shape)), slots.shape[0]
    flat = [x.reshape(M, n) for x in stacks]
    grads = grads.reshape(K, n)
    full = n // BLOCK * BLOCK
    if full:
        call = pl.pallas_call(_kernel(weight_decay), grid=(K, full // BLOCK),
                              out_shape=[jax.ShapeDtypeStruct(x.shape, x.dtype) for x in flat],
                              input_output_aliases={5 + i: i for i in range(4)}, interpret=interpret,
                              compiler_params=None if interpret else pl_triton.CompilerParams())
        flat = list(call(slots, step_on.astype(jnp.int32), target_on.astype(jnp.int32), scal, grads, *flat))
    if full < n:
        tail = [x[slots, full:] for x in flat]
        col = lambda i: scal[:, i:i + 1]
        new = adam_step(tail[0], tail[1], tail[2], grads[:, full:], col(0), col(1), col(2), col(3),
                        col(4) if weight_decay else None)
        p, m, v = (jnp.where(step_on[:, None], a, b) for a, b in zip(new, tail[:3]))
        t = jnp.where(target_on[:, None], soft_update(p, tail[3], col(5), col(6)), tail[3])
        rows = jnp.where(step_on | target_on, slots, M)     # out of bounds: dropped
        flat = [x.at[rows, full:].set(y, mode="drop") for x, y in zip(flat, (p, m, v, t))]
    return [x.reshape((M,) + shape) for x in flat]
