"""A sweep's results from the runs it has finished: OUT/results.md, results.csv and
reward_curves.png (Table I, `sweeps.table`, with a table per `--vary` setting and the sweep's
wall time), rewritten as each run finishes; and the export of its small files (no checkpoints)."""

from __future__ import annotations

import gzip
import shutil
from pathlib import Path
from typing import Any

from ldsc_jax.runs.logs import episode_log_path
from ldsc_jax.runs.loop import is_fresh
from ldsc_jax.runs.spec import BadInput
from ldsc_jax.sweeps import vary as vary_lib
from ldsc_jax.sweeps.config import SweepConfig, load_sweep_config
from ldsc_jax.sweeps.plan import SweepPlan, plan_sweep
from ldsc_jax.sweeps.sweep_time import SWEEP_TIME, sweep_wall_time
from ldsc_jax.sweeps.table import load_run, write_table

EXPORTED = ("config.json", "summary.json", "evals.jsonl", "transfer.json")   # beside episodes.jsonl.gz


def write_results(out: Path, plan: SweepPlan) -> None:
    """OUT/results.md, results.csv and reward_curves.png from the runs that have finished so far
    (a partial sweep's table lists the runs still to come), with the wall time sweep_time.json
    records."""
    runs = load_runs(out, plan)
    if not runs:
        return
    footer = vary_lib.setting_tables(runs, plan.sweep.vary, out)
    missing = [run.name for run in plan.runs if not (out / run.folder / "summary.json").exists()]
    if missing:
        footer += ["", f"Not finished yet ({len(missing)} of {len(plan.runs)} runs): {', '.join(missing)}."]
    wall, invocations = sweep_wall_time(out)
    if invocations:
        footer += ["", f"Sweep wall time{' so far' if missing else ''}: {wall:,.0f} s ({invocations} invocation"
                   f"{'s' if invocations > 1 else ''} of the sweep; `{SWEEP_TIME}` lists each)."]
    write_table(out, runs, settings_lines(plan.sweep), footer)


def load_runs(out: Path, plan: SweepPlan) -> list[dict[str, Any]]:
    """The finished runs of the sweep in `out` (`table.load_run`), in the plan's order."""
    return [load_run(out / run.folder, Path(run.map).stem, run.label, dict(run.settings))
            for run in plan.runs if (out / run.folder / "summary.json").exists()]


def settings_lines(sweep: SweepConfig) -> list[str]:
    """The results file's header: what every run of the sweep shares."""
    per_map = ", ".join(f"{Path(m).stem} {n}" for m, n in sweep.episodes_per_map)
    run = sweep.run
    budget = f"{run.episodes} training episodes per seed" + (f" ({per_map})" if per_map else "")
    seeds = f"seeds {run.base_seed}-{run.base_seed + run.seeds - 1}" if run.seeds > 1 else f"seed {run.base_seed}"
    overrides = ", ".join(f"`{o}`" for o in sweep.overrides) or "none (the defaults as they ship)"
    return [f"Settings: {run.seeds} seeds per run ({seeds}, vmapped); budget {budget}: a run stops once its "
            f"slowest seed has finished them, or after {run.max_steps:,} env steps per seed; {run.chunk_steps} "
            f"env steps per chunk, a greedy evaluation of {run.eval_episodes} episodes per seed every "
            f"{run.eval_every} chunks and at the end. Settings changed from the defaults: {overrides}."]


def check_export_dest(out: Path, dest: Path) -> None:
    """BadInput unless `dest` may receive the export of the sweep in `out`: a folder other than the
    sweep's that holds nothing (`is_fresh`) or an earlier export of this sweep (its sweep.json the
    same), which the export brings up to date."""
    if dest.resolve() == out.resolve():
        raise BadInput(f"--export {dest}: the sweep's own folder; give another folder")
    if is_fresh(dest, "--export"):
        return
    if not ((dest / "sweep.json").is_file() and (dest / "sweep.json").read_bytes() == (out / "sweep.json").read_bytes()):
        raise BadInput(f"--export {dest}: the folder is not empty and holds no export of this sweep (its sweep.json "
                       "is missing or another); give an empty or new folder, or an earlier export of this sweep")


def export_results(out: Path, dest: Path) -> list[str]:
    """Copy the small files of the sweep in `out` into `dest` (the sweep's settings and wall time,
    and each finished run's config, summary, evaluations and gzipped episode log; no checkpoints),
    then write `dest`'s table from them. Returns the runs exported ("MAP/LABEL")."""
    plan = plan_sweep(load_sweep_config(out))
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("sweep.json", SWEEP_TIME):
        if (out / name).exists():
            shutil.copyfile(out / name, dest / name)
    done = []
    for run in plan.runs:
        source, copy = out / run.folder, dest / run.folder
        if not (source / "summary.json").exists():
            continue
        copy.mkdir(parents=True, exist_ok=True)
        for name in EXPORTED:
            if (source / name).exists():
                shutil.copyfile(source / name, copy / name)
        log = episode_log_path(source)
        if log.suffix == ".gz":             # a run that was itself exported: its log is gzipped already
            shutil.copyfile(log, copy / "episodes.jsonl.gz")
        else:
            (copy / "episodes.jsonl.gz").write_bytes(gzip.compress(log.read_bytes(), mtime=0))
        done.append(run.name)
    write_results(dest, plan)
    return done
