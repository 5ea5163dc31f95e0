import jax
import numpy as np

import ldsc_jax
from ldsc_jax import fast_threefry


def test_the_cpu_draws_threefry_unrolled_and_the_numbers_do_not_change():
    assert fast_threefry.ACTIVE and ldsc_jax.fast_threefry is fast_threefry
    draw = lambda k: jax.random.bits(jax.random.fold_in(k, 7), (4,))
    hlo = jax.jit(draw).lower(jax.random.PRNGKey(0)).as_text()
    assert "while" not in hlo                                    # no rolled loop per hash
    # JAX's Threefry-2x32 stream, as every platform and every JAX version computes it.
    np.testing.assert_array_equal(jax.jit(draw)(jax.random.PRNGKey(0)), [2040308410, 309011329, 797698236, 1971886965])
    np.testing.assert_array_equal(jax.random.split(jax.random.PRNGKey(0)),
                                  [[1797259609, 2579123966], [928981903, 3453687069]])
