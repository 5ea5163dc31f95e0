"""A run's training progress from its episode log: per seed, the share of exploring episodes that
succeed in consecutive windows, the subgoals reached per episode and the options in use at the end."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ldsc_jax.runs.logs import episode_log_path, read_rows
from ldsc_jax.runs.spec import BadInput


def episode_log(run_dir: Path) -> list[dict]:
    """The rows of `run_dir`'s episodes.jsonl, or of the gzipped copy an export holds; BadInput if
    it has neither."""
    log = episode_log_path(run_dir)
    if not log.exists():
        raise BadInput(f"{run_dir}: no episodes.jsonl or episodes.jsonl.gz; give a run's folder "
                       "(python -m experiments.train --out, or a sweep's MAP/METHOD folder)")
    return read_rows(log)


def training_windows(episodes: list[dict], window: int = 50) -> dict[int, dict]:
    """Per seed: `success` (% of each consecutive `window` of its training episodes that reached the
    goal, the last window possibly shorter), `episodes`, `subgoals_last` (mean subgoals reached over
    its last `window`) and `options_in_use` (its last episode's)."""
    if window < 1:
        raise BadInput(f"--window {window}: give a positive number of episodes")
    out = {}
    for seed in sorted({int(e["seed"]) for e in episodes}):
        rows = [e for e in episodes if int(e["seed"]) == seed]
        success = np.array([e["success"] for e in rows], float)
        subgoals = np.array([e.get("subgoals_reached", 0) for e in rows], float)
        out[seed] = dict(
            episodes=len(rows),
            success=[float(100 * success[i:i + window].mean()) for i in range(0, len(rows), window)],
            subgoals_last=float(subgoals[-window:].mean()),
            options_in_use=int(rows[-1].get("options_in_use", 0)))
    return out


def format_windows(windows: dict[int, dict], window: int) -> list[str]:
    """One line per seed: its windows' success % and the end-of-run counts."""
    return [f"seed {seed}: {w['episodes']} episodes | success % per {window}: "
            + " ".join(f"{x:.0f}" for x in w["success"])
            + f" | subgoals per episode, last {window}: {w['subgoals_last']:.2f} | options in use {w['options_in_use']}"
            for seed, w in windows.items()]
