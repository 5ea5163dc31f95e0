"""The seed axis across devices: a one-axis `Mesh` ("seeds") and `NamedSharding`s of it.

Every leaf of the vmapped training state has the seed axis first, so one
`NamedSharding(mesh, P("seeds"))` shards the whole state: each device holds
`n_seeds / n_devices` whole seeds and runs the same per-seed program on them.

    mesh = seed_mesh(4)                       # the first 4 devices
    state = shard_seeds(state, mesh)
    step = per_device(jax.vmap(agent.step), mesh, P(AXIS), P(AXIS))   # jit(shard_map(...))

`per_device` compiles a function for one device's block of seeds (`shard_map`) rather
than letting XLA partition the whole batch: seeds never interact, and this way nothing
crosses devices at all. (Partitioned automatically, a vmapped `while_loop`, such as MJX's
constraint solver, all-reduces its "any seed still iterating" flag over the devices on
every iteration.)

The device count must divide the seed count; `devices_for(n_seeds, requested)` picks the
largest count up to `requested` (default: every device) that does, and says so once on
stderr when that is fewer than asked for. In a multi-host run (`jax.distributed`) the
devices are those of all processes and `to_host` gathers the shards of the others.
"""

from __future__ import annotations

import sys
from typing import Any, Callable

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

AXIS = "seeds"
_said: set[tuple[int, int, int]] = set()


def is_primary_process() -> bool:
    """Whether this process writes a run's files (every process of a jax.distributed job runs
    the same program, which would duplicate the logs; orbax coordinates checkpoint writes itself)."""
    return jax.process_index() == 0


def available_devices() -> int:
    """Devices this program can use: the local ones, or those of every process under jax.distributed."""
    return jax.device_count()


def devices_for(n_seeds: int, requested: int | None = None) -> int:
    """The device count for `n_seeds`: the largest divisor of n_seeds up to `requested`
    (None: every available device). Raises ValueError for a count the machine does not have."""
    available = available_devices()
    if requested is None:
        requested = available
    if not 1 <= requested <= available:
        raise ValueError(f"devices must be between 1 and the {available} available, got {requested}")
    n = max(d for d in range(1, min(requested, n_seeds) + 1) if n_seeds % d == 0)
    if n < requested and (n_seeds, requested, n) not in _said:
        _said.add((n_seeds, requested, n))
        print(f"note: {n_seeds} seeds do not divide over {requested} devices; using {n} "
              f"({n_seeds // n} seeds each)", file=sys.stderr, flush=True)
    return n


def seed_mesh(n_devices: int | None = None) -> Mesh:
    """A one-axis mesh ("seeds") over the first `n_devices` devices (None: all)."""
    devices = jax.devices()
    return Mesh(np.array(devices[:len(devices) if n_devices is None else n_devices]), (AXIS,))


def seed_sharding(mesh: Mesh, axis: int = 0) -> NamedSharding:
    """Split dimension `axis` (the seed axis) over the mesh; the other dimensions stay whole."""
    return NamedSharding(mesh, P(*([None] * axis), AXIS))


def per_device(fn: Callable, mesh: Mesh, in_specs: Any, out_specs: Any, donate_argnums=()) -> Callable:
    """`jax.jit(shard_map(fn))`: each device runs `fn` on its block of seeds, without
    communication; inputs and outputs are laid out by `in_specs` and `out_specs`
    (PartitionSpecs, pytree prefixes of the arguments and results; `P()` for a value every
    device gets whole, such as a key without a seed axis)."""
    named = lambda specs: jax.tree.map(lambda p: NamedSharding(mesh, p), specs,
                                       is_leaf=lambda x: isinstance(x, P))
    # check_vma=False: the body has no collectives to check, and MJX's solver mixes
    # per-device and replicated values in lax.cond branches, which the checker refuses.
    mapped = jax.shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False)
    return jax.jit(mapped, in_shardings=named(in_specs), out_shardings=named(out_specs),
                   donate_argnums=donate_argnums)


def shard_seeds(tree: Any, mesh: Mesh) -> Any:
    """`tree` with the leading (seed) axis of every leaf split over the mesh."""
    return jax.device_put(tree, seed_sharding(mesh))


def abstract(tree: Any, sharding: jax.sharding.Sharding) -> Any:
    """ShapeDtypeStructs of `tree` (arrays or structs) placed with `sharding`, e.g. to restore into."""
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding), tree)


def to_host(tree: Any) -> Any:
    """numpy copies of every leaf: `jax.device_get`, or, where some shards live in other
    processes (multi-host), an all-gather of them first."""
    def one(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            from jax.experimental import multihost_utils
            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return np.asarray(jax.device_get(x))
    return jax.tree.map(one, tree)
