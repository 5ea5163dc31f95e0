"""MJX's constraint-solver loop with a fixed trip count.

`mjx.step` iterates its CG/Newton solver in a `jax.lax.while_loop` that stops when the cost no
longer improves. On a GPU, XLA evaluates a while loop's condition on the host: every iteration
is a device-to-host copy and a wait (two iterations per substep, five substeps per env step:
15 round trips per env step). `fixed_solver_iterations` traces `mjx.step` with that one loop
replaced by a scan of `iterations` steps that applies the loop body only while MJX's own
condition holds: the same iterations, the same numbers, and no round trip. Every other while
loop is left to JAX.
"""

from __future__ import annotations

import contextlib
from typing import Callable, Iterator

import jax
import jax.numpy as jnp

_SOLVER_MODULE = "mujoco.mjx._src.solver"


def bounded_while(cond_fun: Callable, body_fun: Callable, init_val, max_iter: int):
    """`jax.lax.while_loop(cond_fun, body_fun, init_val)` for a loop known to stop within
    `max_iter` iterations, as a scan: each step applies the body where the condition holds."""
    def step(val, _):
        new = body_fun(val)
        go = cond_fun(val)
        return jax.tree.map(lambda n, v: jnp.where(go, n, v), new, val), None
    return jax.lax.scan(step, init_val, None, length=max_iter)[0]


@contextlib.contextmanager
def fixed_solver_iterations(iterations: int) -> Iterator[None]:
    """While tracing inside this context, MJX's solver loop (bounded by `opt.iterations`, the
    `iterations` given here) is a `bounded_while`; other while loops are unchanged."""
    original = jax.lax.while_loop

    def while_loop(cond_fun, body_fun, init_val):
        if getattr(body_fun, "__module__", None) == _SOLVER_MODULE and body_fun.__qualname__ == "solve.<locals>.body":
            return bounded_while(cond_fun, body_fun, init_val, iterations)
        return original(cond_fun, body_fun, init_val)

    jax.lax.while_loop = while_loop
    try:
        yield
    finally:
        jax.lax.while_loop = original
