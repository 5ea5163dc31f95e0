"""A run's training progress from its episode log: per seed, the success % of its exploring
episodes in consecutive windows, subgoals per episode and the options in use at the end.

    python -m experiments.progress runs/table1_cpu/four_rooms/dsc
    python -m experiments.progress docs/results/table1_cpu_2034/e_maze/ldsc --window 100 --json progress.json

Reads a run's episodes.jsonl, or the gzipped copy an exported results folder holds; the run may
still be training. Seeds are numbered from 0 within the run (seed s is base seed + s).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

from experiments.cli import check_output_file
from ldsc_jax.runs import EXIT_BAD_INPUT, BadInput
from ldsc_jax.runs.progress import episode_log, format_windows, training_windows


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.progress", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path, help="a run's folder (its episodes.jsonl or episodes.jsonl.gz)")
    p.add_argument("--window", type=int, default=50, help="training episodes per window (default 50)")
    p.add_argument("--json", metavar="FILE", help="also write the windows as JSON")
    args = p.parse_args(argv)
    try:
        if args.json:
            check_output_file(Path(args.json), "--json")
        windows = training_windows(episode_log(args.run), args.window)
    except BadInput as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print("\n".join(format_windows(windows, args.window)))
    if args.json:
        Path(args.json).write_text(json.dumps({str(s): w for s, w in windows.items()}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
