"""What a run is besides its agent config, and the error for bad user input."""

from __future__ import annotations

import dataclasses

from ldsc_jax.agents.config import ExperimentConfig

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
    step_budget: int | None = None  # env steps per seed the run is planned for, fixed when it starts (`planned`)

    def __post_init__(self):
        object.__setattr__(self, "loggers", tuple(self.loggers))   # a list when read from config.json
        check_logger_names(self.loggers)
        for name in COUNTS:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise BadInput(f"--{name.replace('_', '-')} must be a positive integer, got {value!r}")

    def planned(self, config: ExperimentConfig) -> "RunSpec":
        """This spec with `step_budget` set for a run of `config`: `episodes` x its episode length,
        at most `max_steps`. Once set it stays, so a resume that raises the budget keeps the
        exploration schedules the run started with."""
        if self.step_budget is not None:
            return self
        return dataclasses.replace(self, step_budget=min(self.episodes * episode_steps(config), self.max_steps))


# The counts of a run; each must be a positive integer.
COUNTS = ("seeds", "episodes", "max_steps", "chunk_steps", "eval_every", "eval_episodes", "checkpoint_every")


def check_logger_names(names) -> None:
    """BadInput for a name that is not one of `LOGGERS`."""
    for name in names:
        if name not in LOGGERS:
            raise BadInput(f"--logger {name}: unknown logger; choose from {', '.join(LOGGERS)}")


def episode_steps(config: ExperimentConfig) -> int:
    """The env steps of one episode of `config`: its `time_limit`, else its map's."""
    import envs_mjx
    return config.time_limit if config.time_limit is not None else envs_mjx.load_spec(config.map).time_limit
