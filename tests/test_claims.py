"""Claims that cannot drift: the README's figure for the main job (`python -m experiments.sweep`,
the quick preset) is the one its committed results hold (docs/results/quick_sweep/), and those
results are what the code would make now: the same sweep and run settings, map and tree files,
and training hashes of the methods it runs (`ldsc_jax.claims`). Each failure says how to bring the
claim up to date (`claims.REDO`)."""

import json

import jax
import numpy as np
import pytest

from ldsc_jax import claims
from ldsc_jax.runs.hashes import host_key, training_hash_line


def fail(what: str) -> None:
    pytest.fail(f"{what}\n\n{claims.REDO}", pytrace=False)


@pytest.fixture(scope="module")
def plan():
    return claims.main_job_plan()


def test_main_job_settings_are_the_recorded_ones(plan):
    recorded = json.loads((claims.RESULTS / "sweep.json").read_text())
    now = claims.sweep_json(plan)
    if recorded != now:
        changed = sorted(k for k in {*recorded, *now} if recorded.get(k) != now.get(k))
        fail("the quick preset's settings are no longer those the main job's results were made with "
             "(docs/results/quick_sweep/sweep.json): " +
             "; ".join(f"{k}: recorded {recorded.get(k)!r}, now {now.get(k)!r}" for k in changed))
    configs = claims.run_configs(plan)
    for folder, config in configs.items():
        path = claims.RESULTS / folder / "config.json"
        if not path.is_file():
            fail(f"the main job now runs {folder}, which docs/results/quick_sweep/ does not hold")
        saved = json.loads(path.read_text())
        if saved != config:
            changed = [f"{section}.{k}" for section in ("config", "run") for k in {*saved[section], *config[section]}
                       if saved[section].get(k) != config[section].get(k)]
            changed += [k for k in ("format",) if saved.get(k) != config.get(k)]
            fail(f"the main job's run {folder} would now train with other settings than "
                 f"docs/results/quick_sweep/{folder}/config.json records: {', '.join(sorted(changed))}")
    recorded_runs = sorted(p.parent.relative_to(claims.RESULTS).as_posix()
                           for p in claims.RESULTS.glob("*/*/config.json"))
    if recorded_runs != sorted(configs):
        fail(f"docs/results/quick_sweep/ holds the runs {recorded_runs}, the main job now runs {sorted(configs)}")


def test_main_job_inputs_are_the_recorded_ones(plan):
    recorded = (claims.RESULTS / claims.INPUTS).read_text()
    now = claims.inputs_text(plan)
    if recorded != now:
        fail(f"the map and tree files the main job reads are no longer those its results were made with "
             f"(docs/results/quick_sweep/{claims.INPUTS}):\nrecorded:\n{recorded}now:\n{now}")


def test_main_job_training_hashes_are_the_recorded_ones(plan):
    """The training hashes of the methods the main job runs, as `scripts/training_hashes.py` prints
    them (the same function), against those recorded with its results on a host like this one
    (`host_key`): a change to how any of them trains (bitwise) fails here. Training's bits differ
    between processors, so on a host of no recorded kind there is nothing to compare with."""
    command, hosts = claims.read_hashes()
    methods = plan.sweep.methods
    if command != claims.hashes_command(methods) or any(list(found) != list(methods) for found in hosts.values()):
        fail(f"docs/results/quick_sweep/{claims.HASHES} records `{command}` "
             f"({'; '.join(', '.join(found) for found in hosts.values())}); the main job runs {', '.join(methods)}: "
             f"`{claims.hashes_command(methods)}`")
    host = host_key()
    if host not in hosts:
        pytest.skip(f"docs/results/quick_sweep/{claims.HASHES} records training hashes for {' and '.join(hosts)}, "
                    f"not for this host ({host}); compare `{command}` before and after a change here")
    recorded = hosts[host]
    now = {method: training_hash_line(method) for method in methods}
    changed = [m for m in methods if now[m] != recorded[m]]
    if changed:
        fail("the code no longer trains the main job's methods as when its results were made (`" + command +
             f"`, host {host}):\n" + "\n".join(f"recorded: {recorded[m]}\nnow:      {now[m]}" for m in changed))


def test_main_job_results_agree_with_their_runs(plan):
    """results.md's greedy success is its runs' (summary.json's final evaluation: mean ± SD over seeds)."""
    figure = claims.results_figure()
    for run in plan.runs:
        success = 100 * np.asarray(json.loads((claims.RESULTS / run.folder / "summary.json").read_text())
                                   ["final_eval"]["success_rate"], dtype=float)
        expected = f"{success.mean():.1f} ± {success.std():.1f}"
        if figure.get(run.label) != expected:
            fail(f"docs/results/quick_sweep/results.md gives {run.label} {figure.get(run.label)}, its "
                 f"{run.folder}/summary.json {expected}")


def test_readme_quotes_the_main_job(plan):
    """The README's figure for the main job, between `<!-- main-job -->` and `<!-- /main-job -->`
    (missing marks fail), is the one docs/results/quick_sweep/results.md holds."""
    results = claims.results_figure()
    try:
        quoted = claims.readme_figure(plan.sweep.methods)
    except ValueError as err:
        fail(str(err))
    wrong = [m for m in plan.sweep.methods if quoted[m] != results.get(m)]
    if wrong:
        fail("README.md quotes another figure for the main job than docs/results/quick_sweep/results.md holds: " +
             "; ".join(f"{m.upper()} {quoted[m]}% in the README, {results.get(m)}% in results.md" for m in wrong) +
             f"\nthe README's line: {claims.readme_line(results, plan.sweep.run.seeds)}")


def test_training_hashes_keep_a_section_per_host(tmp_path, monkeypatch):
    line = lambda m, h: f"{m:14s} state {h * 16} episodes {'1' * 16} evals {'2' * 16} chunks 7"
    printed = f"chunk 1 steps/seed 100\n# host: B fma; jax 1\n{line('ldsc', 'a')}\n{line('dsc', 'b')}\n"
    hosts = claims.hash_lines(printed)
    assert hosts == {"B fma; jax 1": {"ldsc": line("ldsc", "a"), "dsc": line("dsc", "b")}}
    text = claims.hashes_text("python scripts/training_hashes.py --methods ldsc,dsc",
                              {**hosts, "A avx2; jax 1": {"ldsc": line("ldsc", "c"), "dsc": line("dsc", "d")}})
    (tmp_path / claims.HASHES).write_text(text)
    command, read = claims.read_hashes(tmp_path)
    assert command == "python scripts/training_hashes.py --methods ldsc,dsc"
    assert read == {"B fma; jax 1": {"ldsc": line("ldsc", "a"), "dsc": line("dsc", "b")},
                    "A avx2; jax 1": {"ldsc": line("ldsc", "c"), "dsc": line("dsc", "d")}}
    (tmp_path / claims.HASHES).write_text(text.split("\n", 1)[1])          # no command line
    with pytest.raises(ValueError, match="first line is not"):
        claims.read_hashes(tmp_path)
    monkeypatch.setenv("XLA_FLAGS", "--xla_llvm_disable_expensive_passes=true --xla_cpu_max_isa=AVX2")
    key = host_key()
    assert "XLA_FLAGS=--xla_cpu_max_isa=AVX2;" in key and "expensive" not in key and key.endswith(f"jax {jax.__version__}")
