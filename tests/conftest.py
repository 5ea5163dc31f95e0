"""Shared test set-up: a persistent compilation cache, so identical programs compile once."""

import os
import tempfile

import jax

jax.config.update("jax_compilation_cache_dir",
                  os.environ.get("LDSC_TEST_CACHE", os.path.join(tempfile.gettempdir(), "ldsc_jax_test_cache")))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
