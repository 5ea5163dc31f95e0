"""ldsc-jax: LLM-guided Semantic Deep Skill Chaining and its baselines in JAX."""

from ldsc_jax import fast_threefry  # noqa: F401  (the CPU's Threefry lowering, see the module)
