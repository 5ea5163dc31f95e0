"""Table I from finished runs: each run's summary and episodes (`load_run`), the rows and their
statistics over seeds (`table_rows`), the improvement and per-task tables, reward curves, and
the files they go to (`write_table`: results.md, results.csv, reward_curves.png)."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np

from ldsc_jax.runs.logs import episode_log_path, read_rows, write_atomic
from ldsc_jax.runs.restore import read_summary
from ldsc_jax.stats import (BOOTSTRAP_REPS, bootstrap_band, improvement_interval, probability_of_improvement,
                            summarize)

PAPER = {  # Table I of the paper: success rate %, time
    ("point_maze", "dsc"): ("0 ± 0", "1063 ± 274"), ("point_maze", "ddpg"): ("0 ± 0", "1187 ± 116"),
    ("point_maze", "option_critic"): ("0 ± 0", "1030 ± 147"), ("point_maze", "ldsc"): ("100 ± 0", "485 ± 174"),
    ("four_rooms", "dsc"): ("86 ± 8", "1035 ± 479"), ("four_rooms", "ddpg"): ("0 ± 0", "1331 ± 355"),
    ("four_rooms", "option_critic"): ("0 ± 0", "1181 ± 500"), ("four_rooms", "ldsc"): ("95 ± 2", "678 ± 208"),
    ("e_maze", "dsc"): ("0 ± 0", "1345 ± 145"), ("e_maze", "ddpg"): ("0 ± 0", "1344 ± 83"),
    ("e_maze", "option_critic"): ("0 ± 0", "960 ± 306"), ("e_maze", "ldsc"): ("100 ± 0", "86.5 ± 12.5"),
    ("tunnel", "dsc"): ("0 ± 0", "1368 ± 370"), ("tunnel", "ddpg"): ("0 ± 0", "1527 ± 527"),
    ("tunnel", "option_critic"): ("0 ± 0", "1349 ± 349"), ("tunnel", "ldsc"): ("81.8 ± 3.6", "906 ± 306"),
}


def load_run(run_dir: Path, map_name: str, label: str, settings: dict[str, str] | None = None) -> dict[str, Any]:
    """A finished run's summary and episodes, as `table_rows` takes them, with its values of the
    sweep's varied settings (`settings`); BadInput naming a summary.json that cannot be read."""
    summary = read_summary(run_dir)
    episodes = read_rows(episode_log_path(run_dir))
    return dict(map=map_name, method=label, summary=summary, episodes=episodes, settings=settings or {})


def episodes_to(episodes: list[dict], seed: int, level: float = 0.9, window: int = 10) -> float:
    """First training episode of `seed` at which the success rate of the last `window` episodes
    reaches `level` (NaN if never)."""
    success = np.array([e["success"] for e in episodes if e["seed"] == seed], float)
    if len(success) < window:
        return float("nan")
    hit = np.nonzero(np.convolve(success, np.ones(window) / window, mode="valid") >= level - 1e-9)[0]
    return float(hit[0] + window) if len(hit) else float("nan")


def table_rows(runs: list[dict[str, Any]], step_seconds: float = 0.1, last: int = 50) -> list[dict[str, Any]]:
    """Table I rows: the final greedy evaluation and the training episodes, summarised over
    seeds (mean, std, 95% interval of the mean)."""
    rows = []
    for r in runs:
        ev = r["summary"]["final_eval"]
        success = np.array(ev["success_rate"], float) * 100      # frozen seeds: null, NaN here, skipped
        steps = np.array(ev["steps"], float)
        seeds = r["summary"]["seeds"]
        frozen = {int(s) for s in r["summary"].get("frozen_seeds", {})}        # left out of every mean
        by_seed = [[e for e in r["episodes"] if e["seed"] == s] if s not in frozen else [] for s in range(seeds)]
        returns = np.array([np.mean([e["episode_return"] for e in eps]) if eps else np.nan for eps in by_seed])
        train_success = np.array([100 * np.mean([e["success"] for e in eps[-last:]]) if eps else np.nan
                                  for eps in by_seed])
        to90 = np.array([episodes_to(r["episodes"], s) if s not in frozen else np.nan for s in range(seeds)])
        sr, st, rw, ts = summarize(success), summarize(steps), summarize(returns), summarize(train_success)
        rows.append(dict(map=r["map"], method=r["method"], seeds=seeds,
                         eval_episodes=ev.get("eval_episodes"),
                         success_mean=sr["mean"], success_std=sr["std"], success_ci_low=sr["ci_low"],
                         success_ci_high=sr["ci_high"], success_iqm=sr["iqm"],
                         success_per_seed=" ".join("-" if not np.isfinite(v) else f"{v:.0f}" for v in success),
                         steps_mean=st["mean"], steps_std=st["std"], steps_ci_low=st["ci_low"],
                         steps_ci_high=st["ci_high"],
                         sim_seconds_mean=st["mean"] * step_seconds, sim_seconds_std=st["std"] * step_seconds,
                         train_success_last_mean=ts["mean"], train_success_last_std=ts["std"],
                         train_success_last_iqm=ts["iqm"],
                         avg_reward_mean=rw["mean"], avg_reward_std=rw["std"],
                         episodes_to_90_mean=np.nanmean(to90) if np.isfinite(to90).any() else float("nan"),
                         seeds_reaching_90=int(np.isfinite(to90).sum()),
                         episodes=int(min(r["summary"]["episodes_per_seed"])),
                         episodes_max=int(max(r["summary"]["episodes_per_seed"])),
                         env_steps_per_seed=r["summary"]["env_steps_per_seed"],
                         frozen_seeds=len(frozen),
                         wall_s=r["summary"]["train_wall_s"], compile_s=r["summary"].get("compile_s", float("nan"))))
    return rows


def write_table(out: Path, runs: list[dict[str, Any]], header: list[str], footer: list[str] = ()) -> None:
    """OUT/results.csv (`table_rows`), OUT/results.md (`header`, the table, what its columns
    mean, the improvement and per-task tables, `footer`) and OUT/reward_curves.png of `runs`
    (`load_run`'s)."""
    rows = table_rows(runs)
    with (out / "results.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    lines = list(header) + [
        "", "| map | method | greedy success % (95% CI) | IQM | per seed | completion time (steps) | "
        "training success, last 50 % | average reward | episodes to 90% (seeds) | episodes per seed | "
        "env steps / seed | training wall (s) | compile (s) | paper success % | paper time |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        paper = PAPER.get((r["map"], r["method"]), ("-", "-"))
        to90 = "never" if not r["seeds_reaching_90"] else f"{r['episodes_to_90_mean']:.0f} ({r['seeds_reaching_90']})"
        ci = f" ({r['success_ci_low']:.0f}-{r['success_ci_high']:.0f})" if np.isfinite(r["success_ci_low"]) else ""
        frozen = f" ({r['frozen_seeds']} of {r['seeds']} seeds frozen: NaN)" if r["frozen_seeds"] else ""
        episodes = str(r["episodes"]) if r["episodes"] == r["episodes_max"] else f"{r['episodes']}-{r['episodes_max']}"
        lines.append(f"| {r['map']} | {r['method']}{frozen} | {r['success_mean']:.1f} ± {r['success_std']:.1f}{ci} | "
                     f"{r['success_iqm']:.1f} | {r['success_per_seed']} | "
                     f"{r['steps_mean']:.0f} ± {r['steps_std']:.0f} | {r['train_success_last_mean']:.1f} ± "
                     f"{r['train_success_last_std']:.1f} | {r['avg_reward_mean']:.1f} ± {r['avg_reward_std']:.1f} | "
                     f"{to90} | {episodes} | {r['env_steps_per_seed']} | {r['wall_s']:.0f} | {r['compile_s']:.0f} | "
                     f"{paper[0]} | {paper[1]} |")
    n_eval = rows[0]["eval_episodes"]
    lines += ["", f"Greedy success and completion time come from the final greedy evaluation ({n_eval or '?'} "
              "episodes per seed and task; failed episodes count as the time limit). ± is the standard deviation "
              "over seeds; the brackets are the 95% percentile interval of the mean by stratified bootstrap over "
              f"seeds ({BOOTSTRAP_REPS:,} resamples); IQM is the interquartile mean over seeds (Agarwal et al., "
              "NeurIPS 2021, as in `rliable`); per seed lists each seed's greedy success %. Training success is "
              "each seed's last 50 training episodes (exploring); average reward is the mean training-episode "
              "return; episodes to 90% is the first training episode at which the last 10 episodes' success rate "
              "reaches 90%, averaged over the seeds that got there (their count in brackets); episodes per seed is "
              "the range over seeds (a run stops once its slowest seed has its budget, so faster seeds have "
              "more). Training wall is the time spent in training chunks and compile the seconds spent compiling "
              "them (every restart's). Paper columns: Table I of the LDSC paper; its 'Time (s)' is not defined "
              "there (some of its values exceed the 1,000-step limit), so it is not comparable with ours."]
    lines += improvement_table(runs)
    lines += task_table(runs)
    lines += footer
    write_atomic(out / "results.md", "\n".join(lines) + "\n")
    plot_curves(runs, out / "reward_curves.png")


def improvement_table(runs: list[dict[str, Any]]) -> list[str]:
    """Markdown lines of the probability that LDSC improves on each other method of its map (final
    greedy success per seed and task), with its 95% interval by independent stratified bootstrap."""
    lines = []
    for map_name in dict.fromkeys(r["map"] for r in runs):
        here = {r["method"]: r for r in runs if r["map"] == map_name}
        if "ldsc" not in here:
            continue
        for label, other in here.items():
            if label == "ldsc":
                continue
            x, y = success_scores(here["ldsc"]), success_scores(other)
            if x.shape[1] != y.shape[1]:
                continue                       # a baseline without the tree's tasks
            low, high = improvement_interval(x, y)
            lines.append(f"| {map_name} | {label} | {probability_of_improvement(x, y):.2f} ({low:.2f}-{high:.2f}) |")
    if not lines:
        return []
    return ["", "Probability that LDSC improves on a method (P(X > Y) + P(X = Y) / 2 for a seed of LDSC and a seed "
            "of the other method, final greedy success; 95% interval by independent stratified bootstrap):", "",
            "| map | against | P(LDSC better) (95% CI) |", "|---|---|---|", *lines]


def success_scores(run: dict[str, Any]) -> np.ndarray:
    """[seeds, tasks] final greedy success % of a run (one task unless its tree has several);
    frozen seeds are NaN, which the estimators leave out."""
    ev = run["summary"]["final_eval"]
    columns = [t["success_rate"] for t in ev["by_task"]] if "by_task" in ev else [ev["success_rate"]]
    return 100 * np.array([[np.nan if v is None else v for v in col] for col in columns], float).T


def task_table(runs: list[dict[str, Any]]) -> list[str]:
    """Markdown lines of the final greedy success per task, for runs whose tree has several tasks."""
    multi = [r for r in runs if "by_task" in r["summary"]["final_eval"]]
    if not multi:
        return []
    lines = ["", "Per task (final greedy evaluation; success means one of the task's plans was followed to the goal):",
             "", "| map | method | task | instruction | success rate % (95% CI) | IQM | completion time (steps) | "
             "episodes of the task to 90% (seeds) |", "|---|---|---|---|---|---|---|---|"]
    for r in multi:
        seeds = r["summary"]["seeds"]
        for t in r["summary"]["final_eval"]["by_task"]:
            success = summarize(100 * np.array([np.nan if v is None else v for v in t["success_rate"]], float))
            steps = np.array([np.nan if v is None else v for v in t["steps"]], float)
            own = [e for e in r["episodes"] if e.get("task", 0) == t["task"]]
            to90 = np.array([episodes_to(own, s) for s in range(seeds)])
            reach = "never" if not np.isfinite(to90).any() else f"{np.nanmean(to90):.0f} ({np.isfinite(to90).sum()})"
            lines.append(f"| {r['map']} | {r['method']} | {t['task']} | {t['instruction']} | "
                         f"{success['mean']:.1f} ± {success['std']:.1f} ({success['ci_low']:.0f}-"
                         f"{success['ci_high']:.0f}) | {success['iqm']:.1f} | {np.nanmean(steps):.0f} ± "
                         f"{np.nanstd(steps):.0f} | "
                         f"{reach} |")
    return lines


def reward_curves(episodes: list[dict], seeds: int, window: int = 10) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                            np.ndarray]:
    """(episode index, mean, low, high) of the moving-average return over seeds: the mean and its
    95% interval by bootstrap over seeds, up to the episode count of the seed with fewest."""
    per_seed = [np.array([e["episode_return"] for e in episodes if e["seed"] == s]) for s in range(seeds)]
    per_seed = [x for x in per_seed if len(x)]           # a frozen seed has no rows
    n = min((len(x) for x in per_seed), default=0)
    if n == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0)
    smooth = np.stack([np.convolve(x[:n], np.ones(window) / window, mode="valid") if n >= window else x[:n]
                       for x in per_seed])
    mean, low, high = bootstrap_band(smooth)
    return np.arange(len(mean)), mean, low, high


def plot_curves(runs: list[dict[str, Any]], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    maps = list(dict.fromkeys(r["map"] for r in runs))
    fig, axes = plt.subplots(1, len(maps), figsize=(4.2 * len(maps), 3.4), squeeze=False)
    for ax, map_name in zip(axes[0], maps):
        for r in (r for r in runs if r["map"] == map_name):
            x, mean, low, high = reward_curves(r["episodes"], r["summary"]["seeds"])
            ax.plot(x, mean, label=r["method"])
            ax.fill_between(x, low, high, alpha=0.25)
        ax.set_title(map_name)
        ax.set_xlabel("episode")
        ax.set_ylabel("episode return")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
