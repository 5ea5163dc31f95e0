"""Shared test set-up: a persistent compilation cache, so identical programs compile once."""

import os
import tempfile

# Cheaper LLVM passes (as test_option_critic.py compiles its programs): roughly a tenth off
# the compile time that dominates this suite on a CPU, with bitwise the same results (checked
# on 5 chunks of the tiny room's LDSC: all 292 state and evaluation leaves equal; LLVM -O0,
# which sharding_run.py uses, changes 186 of them). Set before jax creates its CPU client,
# which reads XLA_FLAGS once; the test workers and the subprocesses that tests start inherit it.
LEAN_FLAG = "--xla_llvm_disable_expensive_passes=true"
if LEAN_FLAG not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = " ".join(filter(None, [os.environ.get("XLA_FLAGS"), LEAN_FLAG]))

import jax  # noqa: E402

CACHE = os.environ.get("LDSC_TEST_CACHE", os.path.join(tempfile.gettempdir(), "ldsc_jax_test_cache"))
jax.config.update("jax_compilation_cache_dir", CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
# The CLI runs that tests start as subprocesses (a run and its resume, a sweep's worker
# processes, the examples) share the cache too: jax reads these at its import there.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", CACHE)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1.0")


def pytest_sessionfinish(session, exitstatus):
    """Free the compiled programs before a pytest-xdist worker reports that it has finished.
    Freed in the worker's teardown instead, they can keep it busy past execnet's 5 s grace, and
    execnet then stops it with a SIGINT, which lands as a KeyboardInterrupt in jax's
    garbage-collection callback (a warning after the last test)."""
    import gc

    from ldsc_jax import programs
    programs.clear()
    jax.clear_caches()
    gc.collect()
