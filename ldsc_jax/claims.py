"""The main job's claim and what holds it in place: the README quotes the figure the main job
(`python -m experiments.sweep`, the quick preset) prints, and docs/results/quick_sweep/ keeps
the files of the run that printed it, with what made them: the sweep's settings (sweep.json),
each run's settings (MAP/METHOD/config.json), digests of the map and tree files it read
(inputs.sha256) and the training hashes of its methods' code (training_hashes.txt, the output of
`scripts/training_hashes.py`). `scripts/record_main_job.py` writes the folder from a finished
run of the main job; tests/test_claims.py fails once the code would no longer make it, or the
README quotes another figure than its results.md.

Everything here reads files; nothing trains but `ldsc_jax.runs.hashes`, which the test calls.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
from pathlib import Path
from typing import Any

import envs_mjx
from ldsc_jax.agents.config import config_to_dict
from ldsc_jax.agents.methods import get_method
from ldsc_jax.formats import RUN_FORMAT
from ldsc_jax.sweeps.config import PRESETS, saved_sweep
from ldsc_jax.sweeps.plan import SweepPlan, plan_sweep, resolve_joint
from ldsc_jax.tree import resolve_tree_path

ROOT = Path(__file__).resolve().parent.parent          # the checkout
RESULTS = ROOT / "docs" / "results" / "quick_sweep"
README = ROOT / "README.md"
HASHES = "training_hashes.txt"
INPUTS = "inputs.sha256"
MAIN_JOB_JOBS = 2           # the main job as the README describes it: its two runs side by side on a 2-core CPU
                            # (the count of worker processes decides `joint`, which is saved in sweep.json)
MARK_START, MARK_END = "<!-- main-job -->", "<!-- /main-job -->"
FIGURE = r"(?<![A-Za-z]){method} (\d+(?:\.\d+)?) ± (\d+(?:\.\d+)?)%"   # e.g. `LDSC 46.0 ± 45.4%`
GREEDY_COLUMN = "greedy success %"

REDO = """\
To bring the main job's claim up to date:
  1. re-run the main job (on a 2-core CPU, as the README describes it):
       python -m experiments.sweep --out runs/sweep-quick
  2. re-export its folder, with the training hashes and input digests of the code that ran it:
       python scripts/record_main_job.py runs/sweep-quick
  3. update the README's quoted figure (between {start} and {end}) to the greedy success in
     docs/results/quick_sweep/results.md; the script prints the line to quote.
Commit the three together.""".format(start=MARK_START, end=MARK_END)


def main_job_plan() -> SweepPlan:
    """The main job's plan, with `joint` as it resolves on the README's 2-core CPU."""
    return resolve_joint(plan_sweep(PRESETS["quick"]), MAIN_JOB_JOBS)


def _as_json(obj: Any) -> Any:
    """`obj` as it reads back from the JSON file it is written to (tuples as lists)."""
    return json.loads(json.dumps(obj))


def sweep_json(plan: SweepPlan) -> dict[str, Any]:
    """The sweep.json the sweep of `plan` writes (`sweeps.execute`)."""
    return _as_json(saved_sweep(plan.sweep))


def run_configs(plan: SweepPlan) -> dict[str, dict[str, Any]]:
    """{MAP/LABEL folder: the config.json its new run writes (`runs.loop.Job.of_run`)} of the plan's runs."""
    return {run.folder.as_posix(): _as_json({"format": RUN_FORMAT, "config": config_to_dict(run.config),
                                             "run": dataclasses.asdict(run.spec.planned(run.config))})
            for run in plan.runs}


def input_files(plan: SweepPlan) -> list[Path]:
    """The map and tree files the plan's runs read, in order, each once."""
    files = []
    for run in plan.runs:
        files.append(envs_mjx.map_path(run.config.map))
        if get_method(run.method).uses_tree:
            files.append(Path(resolve_tree_path(run.config.tree, envs_mjx.load_spec(run.config.map).name)))
    return list(dict.fromkeys(f.resolve() for f in files))


def inputs_text(plan: SweepPlan) -> str:
    """inputs.sha256: `sha256sum`'s lines of the plan's input files, their paths relative to the checkout
    (`sha256sum -c inputs.sha256` run there checks them)."""
    return "".join(f"{hashlib.sha256(f.read_bytes()).hexdigest()}  {f.relative_to(ROOT).as_posix()}\n"
                   for f in input_files(plan))


def hashes_command(methods: tuple[str, ...]) -> str:
    return f"python scripts/training_hashes.py --methods {','.join(methods)}"


HASH_LINE = re.compile(r"\S+ +state [0-9a-f]{16} episodes [0-9a-f]{16} evals [0-9a-f]{16} chunks \d+")
HOST_LINE = re.compile(r"# host: (.+)")


def hash_lines(printed: str) -> dict[str, dict[str, str]]:
    """{host: {method: its hash line}} of what `scripts/training_hashes.py` printed, one or more
    hosts' (each `# host: KEY` line, then its lines; the runs' progress lines left out)."""
    hosts: dict[str, dict[str, str]] = {}
    host = None
    for line in printed.splitlines():
        if match := HOST_LINE.fullmatch(line):
            host = match.group(1)
            hosts.setdefault(host, {})
        elif HASH_LINE.fullmatch(line) and host is not None:
            hosts[host][line.split()[0]] = line
    return hosts


def hashes_text(command: str, hosts: dict[str, dict[str, str]]) -> str:
    """training_hashes.txt: `# COMMAND`, then each host's `# host: KEY` line and its hash lines."""
    lines = [f"# {command}"]
    for host, found in hosts.items():
        lines += [f"# host: {host}", *found.values()]
    return "".join(f"{line}\n" for line in lines)


def read_hashes(folder: Path = RESULTS) -> tuple[str, dict[str, dict[str, str]]]:
    """(the command that printed them, {host: {method: its line}}) of the folder's
    training_hashes.txt (`hashes_text`)."""
    lines = (folder / HASHES).read_text().splitlines()
    if not lines or not lines[0].startswith("# ") or HOST_LINE.fullmatch(lines[0]):
        raise ValueError(f"{folder / HASHES}: its first line is not `# COMMAND`")
    return lines[0][2:], hash_lines("\n".join(lines[1:]))


def results_figure(folder: Path = RESULTS) -> dict[str, str]:
    """{method: `MEAN ± SD`} of the final greedy success in the folder's results.md (the main job's
    single map): the table's greedy-success cell without its interval."""
    lines = (folder / "results.md").read_text().splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith("|"))
    table = lines[first:next((i for i in range(first, len(lines)) if not lines[i].startswith("|")), len(lines))]
    rows = [[c.strip() for c in line.strip().strip("|").split("|")] for line in table]   # its first table
    header = rows[0]
    column = next(i for i, name in enumerate(header) if name.startswith(GREEDY_COLUMN))
    method = header.index("method")
    figure = {}
    for row in rows[2:]:
        match = re.match(r"(\d+(?:\.\d+)?) ± (\d+(?:\.\d+)?)", row[column])
        if match is None:
            raise ValueError(f"{folder / 'results.md'}: greedy success {row[column]!r} is not `MEAN ± SD`")
        figure[row[method]] = f"{match[1]} ± {match[2]}"
    return figure


def readme_figure(methods: tuple[str, ...], readme: Path = README) -> dict[str, str]:
    """{method: `MEAN ± SD`} the README quotes for the main job: `METHOD MEAN ± SD%` (the method's
    name in capitals) between its `<!-- main-job -->` and `<!-- /main-job -->` marks; ValueError if
    the marks, or a method's figure between them, are missing or there twice."""
    text = readme.read_text()
    if text.count(MARK_START) != 1 or text.count(MARK_END) != 1:
        raise ValueError(f"{readme}: needs the main job's figure between one {MARK_START} and one {MARK_END} "
                         f"(found {text.count(MARK_START)} and {text.count(MARK_END)})")
    quoted = text[text.index(MARK_START) + len(MARK_START):text.index(MARK_END)]
    figure = {}
    for method in methods:
        found = re.findall(FIGURE.format(method=re.escape(method.upper())), quoted)
        if len(found) != 1:
            raise ValueError(f"{readme}: between {MARK_START} and {MARK_END}, `{method.upper()} MEAN ± SD%` "
                             f"appears {len(found)} times, not once: {quoted.strip()!r}")
        figure[method] = f"{found[0][0]} ± {found[0][1]}"
    return figure


def readme_line(figure: dict[str, str], seeds: int) -> str:
    """The README's marked sentence for `figure` (results_figure's)."""
    ldsc, dsc = figure["ldsc"], figure["dsc"]
    return (f"{MARK_START}The default sweep gives LDSC {ldsc}% final greedy success against DSC {dsc}% "
            f"({seeds} seeds; [docs/results/quick_sweep](docs/results/quick_sweep/results.md)){MARK_END}")
