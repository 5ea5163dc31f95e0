"""Record a finished run of the main job (`python -m experiments.sweep`, the quick preset) as its
committed results, docs/results/quick_sweep/: its small files (`experiments.table --export`), the
training hashes of the code that ran it (`scripts/training_hashes.py` for its methods, into
training_hashes.txt) and the digests of the map and tree files it read (inputs.sha256); then
print the README line that quotes its figure. tests/test_claims.py checks all of it.

    python -m experiments.sweep --out runs/sweep-quick
    python scripts/record_main_job.py runs/sweep-quick

Run it with the code that ran the sweep: the hashes it records are those of the checkout it runs in.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import jax

from ldsc_jax import claims
from ldsc_jax.sweeps.results import export_results
from ldsc_jax.sweeps.sweep_time import sweep_wall_time


def git(*args: str) -> str:
    try:
        return subprocess.run(["git", *args], cwd=claims.ROOT, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def folder_readme(dest: Path, plan, note: str) -> str:
    """The folder's README.md: what it holds, the figure per seed, how it was recorded and how to redo it."""
    figure = claims.results_figure(dest)
    per_seed = []
    for run in plan.runs:
        summary = json.loads((dest / run.folder / "summary.json").read_text())
        seeds = " ".join(f"{100 * s:.0f}" for s in summary["final_eval"]["success_rate"])
        per_seed.append(f"| {run.label} | {figure[run.label]} | {seeds} | {summary['train_wall_s']:.0f} s "
                        f"({summary['compile_s']:.0f} s) |")
    wall, invocations = sweep_wall_time(dest)
    dirty = " (with uncommitted changes)" if git("status", "--porcelain", "--untracked-files=no") else ""
    return "\n".join([
        "# The main job: `python -m experiments.sweep` (the quick preset)", "",
        f"{', '.join(plan.sweep.maps)}, {' against '.join(m.upper() for m in plan.sweep.methods)}, "
        f"{plan.sweep.run.seeds} seeds (base {plan.sweep.run.base_seed}), {plan.sweep.run.episodes} episodes; "
        "final greedy success % (mean ± SD over seeds, 10 greedy episodes per seed):", "",
        "| method | greedy success % | per seed | training wall (compile) |", "|---|---|---|---|", *per_seed, "",
        f"Sweep wall time: {wall:.1f} s ({invocations} invocation{'s' if invocations != 1 else ''}; "
        f"`sweep_time.json`), jax {jax.__version__}, {os.cpu_count()} CPU cores. {note}".rstrip(), "",
        f"Recorded by `python scripts/record_main_job.py` at commit {git('rev-parse', '--short', 'HEAD')}{dirty}. "
        f"`{claims.HASHES}` holds the training hashes of the code that ran it (`{claims.hashes_command(plan.sweep.methods)}`), "
        f"`{claims.INPUTS}` the digests of the map and tree files it read, `sweep.json` and each run's `config.json` its "
        "settings; `tests/test_claims.py` fails once the code would no longer make this folder, or the README quotes "
        "another figure than `results.md`. Then:", "", "```", claims.REDO, "```", ""])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", type=Path, help="the main job's folder (default runs/sweep-quick)", nargs="?",
                   default=Path("runs/sweep-quick"))
    p.add_argument("--note", default="", help="a sentence for the folder's README.md (the host, its load)")
    p.add_argument("--keep-other-hosts", action="store_true",
                   help="keep the training hashes recorded on other hosts even where this host has none to compare "
                        "(only when the code trains as it did when they were recorded: check on such a host)")
    args = p.parse_args()
    plan = claims.main_job_plan()
    saved = json.loads((args.out / "sweep.json").read_text())
    if saved != claims.sweep_json(plan):
        print(f"error: {args.out}/sweep.json is not the main job's settings (the quick preset, its two runs side "
              "by side); run `python -m experiments.sweep --out DIR` on a 2-core CPU", file=sys.stderr)
        return 2
    missing = [run.name for run in plan.runs if not (args.out / run.folder / "summary.json").exists()]
    if missing:
        print(f"error: {args.out}: runs not finished: {', '.join(missing)}; finish them with "
              f"`python -m experiments.sweep --out {args.out} --resume`", file=sys.stderr)
        return 2
    dest = claims.RESULTS
    command = claims.hashes_command(plan.sweep.methods)
    printed = subprocess.run([sys.executable, *command.split()[1:]], cwd=claims.ROOT, check=True,
                             capture_output=True, text=True).stdout
    hosts = claims.hash_lines(printed)
    if len(hosts) != 1 or list(next(iter(hosts.values()))) != list(plan.sweep.methods):
        print(f"error: `{command}` printed no host line or no hash line for some of "
              f"{', '.join(plan.sweep.methods)}:\n{printed}", file=sys.stderr)
        return 1
    host, lines = next(iter(hosts.items()))
    previous = claims.read_hashes(dest)[1] if (dest / claims.HASHES).is_file() else {}
    others = {h: found for h, found in previous.items() if h != host}
    # Other hosts' lines stay true while the code trains as when they were recorded: as this host's show.
    unchanged = previous.get(host) == lines
    kept = others if unchanged or args.keep_other_hosts else {}
    if others and not kept:
        print(f"note: the training hashes recorded for {', '.join(others)} are dropped: this host's are not those "
              "recorded with them (or were not recorded); --keep-other-hosts keeps them", file=sys.stderr)
    if dest.exists():
        shutil.rmtree(dest)
    export_results(args.out, dest)
    (dest / claims.HASHES).write_text(claims.hashes_text(command, {host: lines, **kept}))
    (dest / claims.INPUTS).write_text(claims.inputs_text(plan))
    (dest / "README.md").write_text(folder_readme(dest, plan, args.note))
    print(f"recorded {args.out} in {dest.relative_to(claims.ROOT)}/; training hashes:\n"
          f"{(dest / claims.HASHES).read_text()}")
    print("the README's quoted figure (its status paragraph):")
    print(claims.readme_line(claims.results_figure(dest), plan.sweep.run.seeds))
    return 0


if __name__ == "__main__":
    sys.exit(main())
