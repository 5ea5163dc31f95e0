"""Greedy success of every seed of a finished run with one subgoal's option choice forced.

    python scripts/forced_option_eval.py RUN_DIR [--subgoal door] [--episodes 10]

Rows: the run as learned; the subgoal's global option only (its learned slots never chosen);
its goal option (slot 1) wherever that is available. Tells a failing seed whose option
policies cannot do the leg from one whose option-value network chooses the wrong one.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import numpy as np

from ldsc_jax.runs import load
from ldsc_jax.networks import map_output_layer


def with_bias(state, agent, subgoal: int, slot: int, value: float):
    """`state` with `value` added to the option DQN's output of (subgoal, slot)."""
    add = lambda layer: {**layer, "bias": layer["bias"].at[..., subgoal * agent.O + slot].add(value)}
    return state.replace(option_dqn=state.option_dqn.replace(params=map_output_layer(state.option_dqn.params, add)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path)
    parser.add_argument("--subgoal", default="door", help="subgoal name (default door)")
    parser.add_argument("--episodes", type=int, default=10)
    args = parser.parse_args()
    trainer, state, _ = load(args.run)
    agent = trainer.agent
    g = list(agent.env.subgoal_names).index(args.subgoal)
    global_only = state
    for slot in range(1, agent.O):
        global_only = with_bias(global_only, agent, g, slot, -1e4)
    rows = [("as learned", state), (f"{args.subgoal}: global option only", global_only),
            (f"{args.subgoal}: goal option preferred", with_bias(state, agent, g, 1, 1e4))]
    for label, st in rows:
        out = trainer.evaluate_many(st, jax.random.PRNGKey(5), args.episodes)
        print(f"{label:32s}", np.round(out["success"].mean(axis=(1, 2)), 2).tolist())


if __name__ == "__main__":
    main()
