"""Greedy evaluation of a run's seeds, summarised per seed (and per task)."""

from __future__ import annotations

from typing import Any

import jax

from ldsc_jax.train import Trainer


def evaluate(trainer: Trainer, state, key: jax.Array, n_episodes: int) -> dict[str, Any]:
    """Greedy evaluation, `n_episodes` episodes of every task per seed in one compiled program:
    per seed the success rate, mean steps (failures at the time limit) and return; with several
    tasks also `by_task`, the same per task (overall = task mean)."""
    ev = trainer.evaluate_many(state, key, n_episodes)          # [seeds, tasks, episodes]
    per_task = dict(success_rate=ev["success"].mean(-1), steps=ev["steps"].mean(-1),
                    episode_return=ev["episode_return"].mean(-1))
    out = {k: v.mean(-1).tolist() for k, v in per_task.items()}
    out["eval_episodes"] = n_episodes
    if trainer.n_tasks > 1:
        out["by_task"] = [dict(task=i, instruction=name, **{k: v[:, i].tolist() for k, v in per_task.items()})
                          for i, name in enumerate(trainer.task_names)]
    return out
