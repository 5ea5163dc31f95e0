"""Greedy actions of every subgoal's global option in a run's latest checkpoint, per seed: how
many action components sit at |mu| > 0.99 (tanh saturated) and their mean, with the noise scale.

A subgoal's actor is probed at the map's objects and starts and 4 random points around each,
with the flags of the subgoals before it in the map's order set. A saturated actor whose mean
is a corner of the action box (e.g. [1, 1]: full speed, full turn) drives in a tight circle.

    python scripts/global_actor_probe.py RUN
"""

import sys
from pathlib import Path

import jax
import numpy as np

from ldsc_jax.learners import ddpg
from ldsc_jax.runs import load


def main(run: str) -> None:
    trainer, state, _ = load(Path(run))
    env, learners = trainer.agent.env, state.learners
    anchors = np.asarray(env.subgoal_positions.tolist() + env.starts.tolist(), np.float32)
    around = anchors[:, None] + np.random.default_rng(0).uniform(-2, 2, (len(anchors), 4, 2))
    xy = np.concatenate([anchors, around.reshape(-1, 2)]).astype(np.float32)
    for seed in range(learners.epsilon.shape[0]):
        parts = []
        for g, name in enumerate(env.subgoal_names):
            flags = np.arange(env.n_subgoals) < g
            params = jax.tree.map(lambda a: a[seed, g, 0], learners.actor_params)
            mu = np.asarray(ddpg.greedy_action(params, env.observation_at(xy, flags)))
            parts.append(f"{name}: saturated {np.mean(np.abs(mu) > 0.99):.2f}, mean "
                         f"[{mu[:, 0].mean():+.2f}, {mu[:, 1].mean():+.2f}], noise {float(learners.epsilon[seed, g, 0]):.2f}")
        print(f"seed {seed}: " + " | ".join(parts))


if __name__ == "__main__":
    main(sys.argv[1])
