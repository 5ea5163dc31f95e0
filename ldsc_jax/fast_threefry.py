"""JAX's unrolled Threefry lowering on the CPU as well.

On the CPU, JAX lowers every Threefry hash (each `jax.random` draw, split and fold-in) to a
rolled `fori_loop` of five iterations; everywhere else it emits the same 20 rounds unrolled.
The numbers are identical either way. Our programs draw random numbers in dozens of places
(DDPG noise, replay sampling, epsilon-greedy choices, resets, network initialisation), and on
the 2-core CPU the rolled loops cost compile time and run time: the agent's init program
compiles in 7.7 s instead of 24.5 s and the key_room training step runs 10% faster
(docs/PERFORMANCE.md). Importing `ldsc_jax` registers the unrolled lowering for the CPU.
"""

from __future__ import annotations


def use_unrolled_threefry_on_cpu() -> bool:
    """Register JAX's unrolled Threefry lowering for the CPU; False where this JAX version
    has no such rule (nothing changes then)."""
    try:
        from jax._src.interpreters import mlir
        from jax._src.random import threefry2x32 as threefry
        rule = threefry._threefry2x32_lowering_rule
        mlir.register_lowering(threefry.threefry2x32_p, rule, platform="cpu")
    except (ImportError, AttributeError):
        return False
    return True


ACTIVE = use_unrolled_threefry_on_cpu()
