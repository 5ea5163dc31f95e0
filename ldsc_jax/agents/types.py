"""Types shared by every agent that the trainer drives."""

import jax
from flax import struct


@struct.dataclass
class StepInfo:
    """Per-step outputs; rows with `episode_done` carry the finished episode's metrics."""

    episode_done: jax.Array
    episode_return: jax.Array
    success: jax.Array
    episode_steps: jax.Array
    subgoals_reached: jax.Array
    options_in_use: jax.Array
    option_executions: jax.Array
    subgoal: jax.Array
    option: jax.Array
    xy: jax.Array
    task: jax.Array
