"""MJX's constraint-solver loops with fixed trip counts, optionally unrolled.

`mjx.step` iterates its CG/Newton solver in a `jax.lax.while_loop` that stops when the cost no
longer improves. On a GPU, XLA evaluates a while loop's condition on the host: every iteration
is a device-to-host copy and a wait (two iterations per substep, five substeps per env step:
15 round trips per env step). `mjx_solver_loops` traces `mjx.step` with that one loop replaced
by a scan of `iterations` steps that applies the loop body only while MJX's own condition
holds: the same iterations, the same numbers, and no round trip. With `unroll`, that scan and
the line search's (a scan of `ls_iterations` steps in MJX) are unrolled into straight-line
code, which XLA can fuse across iterations: fewer, larger kernels on a GPU, a longer compile.
Every other loop is left to JAX.
"""

from __future__ import annotations

import contextlib
from typing import Callable, Iterator

import jax
import jax.numpy as jnp

_SOLVER_MODULE = "mujoco.mjx._src.solver"


def bounded_while(cond_fun: Callable, body_fun: Callable, init_val, max_iter: int, unroll: bool = False):
    """`jax.lax.while_loop(cond_fun, body_fun, init_val)` for a loop known to stop within
    `max_iter` iterations, as a scan: each step applies the body where the condition holds."""
    def step(val, _):
        new = body_fun(val)
        go = cond_fun(val)
        return jax.tree.map(lambda n, v: jnp.where(go, n, v), new, val), None
    return jax.lax.scan(step, init_val, None, length=max_iter, unroll=unroll)[0]


def _unrolled_while_loop_scan(cond_fun, body_fun, init_val, max_iter):
    """MJX's `solver._while_loop_scan` (the line search's loop), unrolled: the same steps."""
    def _iter(val):
        next_val = body_fun(val)
        return next_val, cond_fun(next_val)

    def _fun(tup, it):
        val, cond = tup
        return jax.lax.cond(cond, _iter, lambda x: (x, False), val), it

    init = (init_val, cond_fun(init_val))
    return jax.lax.scan(_fun, init, None, length=max_iter, unroll=True)[0][0]


@contextlib.contextmanager
def mjx_solver_loops(iterations: int, unroll: bool = False, unroll_line_search: bool = False) -> Iterator[None]:
    """While tracing inside this context, MJX's solver loop (bounded by `opt.iterations`, the
    `iterations` given here) is a `bounded_while`; with `unroll`, it and the line search are
    unrolled; with `unroll_line_search`, the line search alone. Other loops are unchanged."""
    from mujoco.mjx._src import solver
    original_while, original_ls = jax.lax.while_loop, getattr(solver, "_while_loop_scan", None)

    def while_loop(cond_fun, body_fun, init_val):
        if getattr(body_fun, "__module__", None) == _SOLVER_MODULE and body_fun.__qualname__ == "solve.<locals>.body":
            return bounded_while(cond_fun, body_fun, init_val, iterations, unroll)
        return original_while(cond_fun, body_fun, init_val)

    jax.lax.while_loop = while_loop
    if (unroll or unroll_line_search) and original_ls is not None:
        solver._while_loop_scan = _unrolled_while_loop_scan
    try:
        yield
    finally:
        jax.lax.while_loop = original_while
        if original_ls is not None:
            solver._while_loop_scan = original_ls
