"""Shared test set-up: a persistent compilation cache, so identical programs compile once."""

import os
import tempfile

import jax

CACHE = os.environ.get("LDSC_TEST_CACHE", os.path.join(tempfile.gettempdir(), "ldsc_jax_test_cache"))
jax.config.update("jax_compilation_cache_dir", CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
# The CLI runs that tests start as subprocesses (a run and its resume, a sweep's worker
# processes, the examples) share the cache too: jax reads these at its import there.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", CACHE)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1.0")
