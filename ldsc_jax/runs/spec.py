"""What a run is besides its agent config, and the error for bad user input."""

from __future__ import annotations

import dataclasses

from ldsc_jax.agents.config import ExperimentConfig
from ldsc_jax.agents.methods import get_method

EXIT_BAD_INPUT = 2   # the exit code of every command-line script for a user error


LOGGERS = ("tensorboard", "wandb")   # what --logger takes


class BadInput(Exception):
    """A user error: printed as one line, exit code 2, before anything is written."""


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """What one training run does besides the agent's config."""

    seeds: int = 4
    episodes: int = 50            # stop once every seed has finished this many episodes
    max_steps: int = 2_000_000    # ... or after this many env steps per seed
    chunk_steps: int = 1000
    eval_every: int = 10          # chunks between greedy evaluations
    eval_episodes: int = 5        # greedy episodes per seed in each evaluation
    checkpoint_every: int = 5     # chunks between checkpoints
    base_seed: int = 0
    init_from: str | None = None  # a previous run (or its checkpoints/) whose options this run starts with
    loggers: tuple[str, ...] = ()  # mirrors of the JSONL logs: "tensorboard", "wandb" (ldsc_jax.runs.loggers)
    padding: dict | None = None   # a sweep grid's cell: the padding its agent was built with (GridPadding as a dict)

    def __post_init__(self):
        object.__setattr__(self, "loggers", tuple(self.loggers))   # a list when read from config.json
        check_logger_names(self.loggers)
        for name in COUNTS:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise BadInput(f"--{name.replace('_', '-')} must be a positive integer, got {value!r}")


# The counts of a run; each must be a positive integer.
COUNTS = ("seeds", "episodes", "max_steps", "chunk_steps", "eval_every", "eval_episodes", "checkpoint_every")


def check_logger_names(names) -> None:
    """BadInput for a name that is not one of `LOGGERS`."""
    for name in names:
        if name not in LOGGERS:
            raise BadInput(f"--logger {name}: unknown logger; choose from {', '.join(LOGGERS)}")


def with_schedule_budget(config: ExperimentConfig, spec: RunSpec) -> ExperimentConfig:
    """`config` with its exploration schedules stretched to the run's step budget (episodes x
    the time limit, at most max_steps), unless it names `schedule_steps` itself."""
    import envs_mjx
    if config.agent.schedule_steps is not None or not get_method(config.method).skill_chaining:
        return config
    time_limit = envs_mjx.make(config.map, time_limit=config.time_limit, physics=config.physics).time_limit
    budget = min(spec.episodes * time_limit, spec.max_steps)
    return dataclasses.replace(config, agent=dataclasses.replace(config.agent, schedule_steps=budget))
