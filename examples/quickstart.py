"""The run library in one page: a map from layout text, a subgoal tree from a dict, a few seeds
trained vmapped in one process, a greedy evaluation, and the options each seed discovered.

    python examples/quickstart.py                 # writes runs/quickstart/ (about 2 minutes on a 2-core CPU)
    python examples/quickstart.py --out /tmp/qs   # anywhere else; an existing run there is resumed
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ldsc_jax.agents.config import ExperimentConfig
from ldsc_jax.learners.ddpg import DDPGConfig
from ldsc_jax.runs import RunSpec, load, run
from ldsc_jax.runs.report import option_report
from ldsc_jax.tree import save_tree

# A small room: the key two cells left of the start, the door two cells right; the door counts
# only with the key. Walls are '#', letters mark cells (format: the README's "Your own map").
LAYOUT = '''
description = "Fetch the key on the left, then open the door on the right."
cell_size = 1.0
origin = [-1.0, -2.0]
time_limit = 60
layout = """
#######
#.....#
#K.S.D#
#.....#
#######
"""

[[start]]
cell = "S"

[objects.key]
cell = "K"
color = "green"
aliases = ["key", "green ball"]

[objects.door]
cell = "D"
color = "red"
aliases = ["door", "red ball"]
requires = ["key"]
final = true
'''

# The LLM's answer for this map, in the tree-file format (ldsc-tree/1): its phrases for the
# subgoals, grounded to the map's objects, and its plan.
TREE = {
    "format": "ldsc-tree/1",
    "map": "key_and_door",
    "subgoals": {"pick up the green key": "key", "open the red door": "door"},
    "tasks": [{"instruction": "Take the key, then open the door.",
               "plans": [["pick up the green key", "open the red door"]]}],
    "metadata": {"model": None, "prompt": None, "raw_reply": None, "note": "examples/quickstart.py"},
}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="runs/quickstart", help="run folder (default runs/quickstart)")
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--episodes", type=int, default=80)
    args = parser.parse_args(argv)
    out = Path(args.out)
    inputs = out.with_name(out.name + "-inputs")          # the map and tree files, beside the run
    inputs.mkdir(parents=True, exist_ok=True)
    layout = inputs / "key_and_door.toml"                  # the map's name is the file's stem
    layout.write_text(LAYOUT)
    tree = save_tree(TREE, inputs / "key_and_door_tree.json", overwrite=True)

    config = ExperimentConfig.of(method="ldsc", map=str(layout), tree=str(tree),
                                 ddpg=DDPGConfig(hidden=(64, 64)),          # CPU-sized networks
                                 replay_capacity=20_000, smdp_capacity=2_000)
    spec = RunSpec(seeds=args.seeds, episodes=args.episodes, chunk_steps=500, eval_every=1000, eval_episodes=10)
    summary = run(config, spec, out, resume=(out / "config.json").exists(), progress=False)
    greedy = summary["final_eval"]        # the run's last greedy evaluation: 10 episodes per seed, one program
    print(f"trained {args.seeds} seeds for {summary['env_steps_per_seed']} env steps each "
          f"in {summary['train_wall_s']:.0f} s")

    trainer, state, meta = load(out)      # the latest checkpoint, e.g. to evaluate again: evaluate(trainer, state, key, n)
    for seed, (rate, steps) in enumerate(zip(greedy["success_rate"], greedy["steps"])):
        print(f"seed {seed}: greedy success {100 * rate:.0f}% over {greedy['eval_episodes']} episodes, "
              f"{steps:.1f} steps on average")
        for row in option_report(trainer, state, seed):
            print(f"  {row['subgoal']:>5} slot {row['slot']} {row['kind']:<6} {row['status']:<22} "
                  f"coverage {100 * row['coverage']:5.1f}%  executions {row['executions']:>5}  "
                  f"successes {row['successes']:>5}")

if __name__ == "__main__":
    main()
