"""Types shared by every agent that the trainer drives: the per-step outputs and the protocol."""

from __future__ import annotations

from typing import Any, Protocol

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


class Agent(Protocol):
    """What `ldsc_jax.train.Trainer` needs of an agent: pure functions over ONE seed's state
    (the trainer vmaps them over seeds and scans `step` over a chunk).

    Agents of a skill-chaining method (`Method.skill_chaining`) also give `pending_fill` and
    `fill_option_data` (a new option's data and first learning steps, one seed at a time) and
    their state carries the option table that `ldsc_jax.transfer` moves between runs."""

    T: int   # tasks (instructions) the agent trains on; 1 without a multi-task tree
    problem: Any   # what it solves, as arrays: the map (and plans); differs between the elements of a grid

    def bind(self, problem: Any) -> "Agent":
        """The same agent solving `problem` (another element of its padded grid; traced under vmap)."""

    def init(self, key: jax.Array) -> Any:
        """A seed's initial state, its first episode begun."""

    def begin_episode(self, state: Any, key: jax.Array, task: jax.Array | None = None) -> Any:
        """`state` with a fresh episode of `task` (None: the agent's task schedule draws it)."""

    def step(self, state: Any, learn: bool = True, explore: bool = True) -> tuple[Any, StepInfo]:
        """One env step: act, learn (if `learn`), start the next episode after the last step."""

    def pending_structural(self, state: Any) -> jax.Array:
        """Whether rare structural work (classifier fits, new options) is due."""

    def structural_update(self, state: Any) -> Any:
        """That structural work; called between chunks only when some seed has it pending."""
