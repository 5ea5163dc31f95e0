"""Where one quick-preset run's time goes: chunks (the first includes its compile), classifier
fits, new options' data, greedy evaluations, checkpoints; each phase timed to completion.

    python scripts/profile_run.py ldsc 5 140 /tmp/profile_ldsc      # METHOD SEEDS EPISODES OUT
"""

from __future__ import annotations

import collections
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax

import ldsc_jax.checkpoint as checkpoint
import ldsc_jax.runs.loop as run_loop
from ldsc_jax.runs.sweep import PRESETS, run_config, run_spec

times: dict[str, list[float]] = collections.defaultdict(list)


def timed(obj, name: str, label: str) -> None:
    original = getattr(obj, name)

    def call(*args, **kwargs):
        t = time.perf_counter()
        out = jax.block_until_ready(original(*args, **kwargs))
        times[label].append(time.perf_counter() - t)
        return out
    setattr(obj, name, call)


def main() -> None:
    method, seeds, episodes, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), Path(sys.argv[4])
    sweep = dataclasses.replace(PRESETS["quick"], seeds=seeds, episodes=episodes)
    make = run_loop.make_train

    def make_timed(*args, **kwargs):
        trainer = make(*args, **kwargs)
        for name, label in (("init", "init"), ("_chunk", "chunk"), ("_structural", "structural"),
                            ("_fill", "fill"), ("evaluate_many", "eval")):
            if getattr(trainer, name, None) is not None:
                timed(trainer, name, label)
        return trainer
    run_loop.make_train = make_timed
    timed(checkpoint.Checkpoints, "save", "checkpoint")
    t0 = time.perf_counter()
    summary = run_loop.run(run_config(sweep, "key_room", method), run_spec(sweep, "key_room"), out, progress=False)
    total = time.perf_counter() - t0
    print(json.dumps({k: dict(calls=len(v), total_s=round(sum(v), 1), first_s=round(v[0], 1)) for k, v in times.items()}))
    print(f"total {total:.1f} s; final greedy success per seed {summary['final_eval']['success_rate']}")


if __name__ == "__main__":
    main()
