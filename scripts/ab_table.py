"""Markdown table of finished training runs (folders written by `python -m experiments.train`).

    python scripts/ab_table.py [LABEL=]RUN_DIR [...] [--json FILE]

One row per run: its label (default: the folder's name), method, map, seeds, the final greedy success rate
over seeds (mean, std, 95% t-interval, per seed), the last-50-episode training success and the
training wall time. What docs/RESULTS.md's A/B tables are made with.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from ldsc_jax.stats import summarize


def run_row(run: Path, label: str) -> dict:
    summary = json.loads((run / "summary.json").read_text())
    config = json.loads((run / "config.json").read_text())
    greedy = np.asarray(summary["final_eval"]["success_rate"], float)
    episodes = [json.loads(line) for line in (run / "episodes.jsonl").read_text().splitlines() if line.strip()]
    late = [np.mean([e["success"] for e in episodes if e["seed"] == s][-50:]) for s in range(summary["seeds"])]
    return dict(name=label, method=config["config"]["method"], map=config["config"]["map"],
                seeds=summary["seeds"], base_seed=config["run"]["base_seed"],
                eval_episodes=summary["final_eval"].get("eval_episodes", config["run"]["eval_episodes"]), greedy=summarize(100 * greedy),
                greedy_per_seed=greedy.round(2).tolist(), train_last50=summarize(100 * np.asarray(late)),
                train_wall_s=round(summary["train_wall_s"]))


def markdown(rows: list[dict]) -> str:
    lines = ["| run | method | seeds | greedy success % (mean ± std) | 95% interval | per seed | "
             "last-50 training success % | wall (s) |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        g, t = r["greedy"], r["train_last50"]
        seeds = f"{r['base_seed']}-{r['base_seed'] + r['seeds'] - 1}"
        lines.append(f"| {r['name']} | {r['method']} | {seeds} | {g['mean']:.1f} ± {g['std']:.1f} | "
                     f"± {g['ci95']:.1f} | {r['greedy_per_seed']} | {t['mean']:.1f} ± {t['std']:.1f} | "
                     f"{r['train_wall_s']} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", metavar="[LABEL=]RUN_DIR")
    p.add_argument("--json", type=Path, help="also write the rows as JSON lines")
    args = p.parse_args(argv)
    runs = [(Path(a.split("=", 1)[1]), a.split("=", 1)[0]) if "=" in a else (Path(a), Path(a).name)
            for a in args.runs]
    missing = [str(r) for r, _ in runs if not (r / "summary.json").exists()]
    if missing:
        print(f"error: no summary.json (unfinished run?) in: {', '.join(missing)}", file=sys.stderr)
        return 2
    rows = [run_row(r, label) for r, label in runs]
    print(markdown(rows))
    if args.json:
        args.json.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
