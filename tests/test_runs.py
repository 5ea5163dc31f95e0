"""Runs that survive anything: one writer per folder, damaged checkpoints, partial logs,
interrupts, failed writes, bad sizes (the run library, ldsc_jax.runs)."""

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import jax
import pytest

from experiments import inspect as inspect_mod
from experiments import train as train_mod
from ldsc_jax import runs
from ldsc_jax.agents.config import ExperimentConfig, apply_overrides
from ldsc_jax.checkpoint import Checkpoints
from ldsc_jax.runs.hashes import hash_config
from ldsc_jax.runs.lock import LOCK_NAME

DATA = Path(__file__).parent / "data"
ROOT = Path(__file__).parent.parent
SMALL = ["ddpg.hidden=[32,32]", "replay_capacity=5000", "smdp_capacity=500"]
ARGS = ["--method", "ddpg", "--map", str(DATA / "tiny_room.toml"), "--seeds", "2", "--episodes", "1000",
        "--max-steps", "400", "--chunk-steps", "100", "--eval-every", "2", "--eval-episodes", "1",
        "--checkpoint-every", "1", "--no-progress"] + [a for s in SMALL for a in ("--set", s)]


def config_and_spec():
    config = apply_overrides(ExperimentConfig(method="ddpg", map=str(DATA / "tiny_room.toml"), tree=None), SMALL)
    spec = runs.RunSpec(seeds=2, episodes=1000, max_steps=400, chunk_steps=100, eval_every=2, eval_episodes=1,
                        checkpoint_every=1)
    return config, spec


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    """An uninterrupted run: what every recovered run must end up as."""
    out = tmp_path_factory.mktemp("straight") / "run"
    config, spec = config_and_spec()
    return runs.run(config, spec, out, progress=False), out


def same_files(a: Path, b: Path):
    for name in ("episodes.jsonl", "evals.jsonl"):
        assert (a / name).read_text() == (b / name).read_text(), name


def test_a_second_writer_is_refused_and_a_stale_lock_is_taken_over(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    writer = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (out / LOCK_NAME).write_text(json.dumps({"pid": writer.pid, "host": os.uname().nodename}))
        assert train_mod.main(ARGS + ["--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"another run is writing here (pid {writer.pid}" in err
        assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME]        # nothing written
    finally:
        writer.kill()
        writer.wait()
    # The writer is gone: its lock is stale and the run takes the folder.
    config, spec = config_and_spec()
    partial = runs.run(config, spec, out, progress=False, stop_after_chunks=1)
    assert partial["interrupted"] and not (out / LOCK_NAME).exists()


def test_a_new_run_into_a_folder_being_written_names_the_writer_not_resume(tmp_path, capsys):
    from experiments import sweep as sweep_mod
    out = tmp_path / "run"
    out.mkdir()
    (out / "config.json").write_text("{}")                  # what a run or sweep that is writing has there
    (out / "sweep.json").write_text("{}")
    writer = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (out / LOCK_NAME).write_text(json.dumps({"pid": writer.pid, "host": os.uname().nodename}))
        assert train_mod.main(ARGS + ["--out", str(out)]) == 2
        assert sweep_mod.main(["--maps", str(DATA / "tiny_room.toml"), "--methods", "ddpg", "--out", str(out)]) == 2
        said = capsys.readouterr().err.splitlines()
        assert len(said) == 2
        for err in said:
            assert err.startswith(f"error: {out}: another run is writing here (pid {writer.pid} on "), err
    finally:
        writer.kill()
        writer.wait()


def test_a_lock_being_taken_is_never_removed_as_stale(tmp_path):
    from ldsc_jax.runs.lock import RunLock
    out = tmp_path / "run"
    out.mkdir()
    (out / LOCK_NAME).write_text("")            # what a holder between creating the file and writing its pid leaves
    with pytest.raises(runs.BadInput, match="names no process"):
        RunLock(out).acquire()
    assert (out / LOCK_NAME).read_text() == ""
    (out / LOCK_NAME).unlink()
    # The lock appears whole: whoever reads it, however soon, finds its holder.
    first = RunLock(out)
    first.acquire()
    assert json.loads((out / LOCK_NAME).read_text())["pid"] == os.getpid()
    with pytest.raises(runs.BadInput, match="another run is writing here"):
        RunLock(out).acquire()
    first.release()
    assert sorted(p.name for p in out.iterdir()) == []


TAKE_OVER = """
import os, sys, time
from ldsc_jax.runs import BadInput
from ldsc_jax.runs.lock import RunLock
seen = RunLock._stale
RunLock._stale = staticmethod(lambda holder: (seen(holder), time.sleep(0.5))[0])   # both find it stale, then go on
print("ready", flush=True)
while not os.path.exists(sys.argv[2]):
    time.sleep(0.01)
try:
    lock = RunLock(sys.argv[1]); lock.acquire(); print("held", flush=True); time.sleep(3); lock.release()
except BadInput:
    print("refused", flush=True)
"""


def test_two_processes_taking_over_one_stale_lock_leave_one_holder(tmp_path):
    out, go = tmp_path / "run", tmp_path / "go"
    out.mkdir()
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    (out / LOCK_NAME).write_text(json.dumps({"pid": gone.pid, "host": os.uname().nodename}))
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parent.parent))
    takers = [subprocess.Popen([sys.executable, "-c", TAKE_OVER, str(out), str(go)], stdout=subprocess.PIPE,
                               text=True, env=env) for _ in range(2)]
    assert [p.stdout.readline() for p in takers] == ["ready\n"] * 2
    go.touch()
    said = sorted(p.communicate(timeout=120)[0].strip() for p in takers)
    assert said == ["held", "refused"]
    assert sorted(p.name for p in out.iterdir()) == []


def test_the_lock_works_where_the_file_system_has_no_hard_links(tmp_path, monkeypatch):
    import errno
    from ldsc_jax.runs.lock import RunLock

    def no_link(*args):
        raise OSError(errno.EPERM, "Operation not permitted")
    monkeypatch.setattr(os, "link", no_link)
    first = RunLock(tmp_path)
    first.acquire()
    assert json.loads((tmp_path / LOCK_NAME).read_text())["pid"] == os.getpid()
    with pytest.raises(runs.BadInput, match="another run is writing here"):
        RunLock(tmp_path).acquire()
    first.release()
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_damaged_latest_checkpoint_falls_back_to_the_newest_intact_one(straight, tmp_path, capsys):
    summary, reference = straight
    out = tmp_path / "run"
    config, spec = config_and_spec()
    runs.run(config, spec, out, progress=False, stop_after_chunks=3)
    latest = out / "checkpoints" / "3"
    for f in (latest / "state").rglob("*"):          # every data file of the newest checkpoint cut in half
        if f.is_file() and f.stat().st_size > 1:
            f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    assert inspect_mod.main([str(out)]) == 0
    err = capsys.readouterr().err
    assert "checkpoint 3 cannot be read" in err and "using checkpoint 2" in err and len(err) < 600
    with (out / "episodes.jsonl").open("a") as f:
        f.write('{"seed": 0, "episode": 99, "env_st')        # a crash in the middle of a write
    resumed = runs.run(config, spec, out, resume=True, progress=False)
    assert "checkpoint 3 cannot be read" in capsys.readouterr().err
    assert resumed["final_eval"] == summary["final_eval"]
    same_files(reference, out)


def test_inspect_reads_the_newest_checkpoint_of_a_run_that_rotates_them_while_it_reads(straight, tmp_path,
                                                                                        monkeypatch, capsys):
    # A run that trains saves checkpoints and removes the oldest it keeps: between listing them
    # and reading one, every listed checkpoint can be gone, a newer one in their place.
    _, reference = straight
    out = tmp_path / "run"
    shutil.copytree(reference, out)
    folder = out / "checkpoints"
    listed = Checkpoints(folder).all_steps()
    restore_meta = Checkpoints.restore_meta

    def rotated_first(self, step=None):
        if (folder / str(listed[-1])).exists():
            os.rename(folder / str(listed[-1]), folder / "9")        # as if saved after the listing
            for old in listed[:-1]:
                shutil.rmtree(folder / str(old))
        return restore_meta(self, step)
    monkeypatch.setattr(Checkpoints, "restore_meta", rotated_first)
    assert inspect_mod.main([str(out)]) == 0
    captured = capsys.readouterr()
    assert captured.err == "" and "method ddpg, map tiny_room, 2 seeds" in captured.out


@pytest.mark.parametrize("flag, where, phrase", [("--json", "nowhere/x.json", "there is no folder"),
                                                ("--json", "file/x.json", "is a file, not a folder"),
                                                ("--json", ".", "a folder; give a file name"),
                                                ("--plot", "file/plots", "is a file, not a folder")])
def test_inspect_checks_its_output_paths_before_any_work(straight, tmp_path, capsys, flag, where, phrase):
    _, reference = straight
    (tmp_path / "file").write_text("not a folder")
    target = tmp_path / where
    assert inspect_mod.main([str(reference), flag, str(target)]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.startswith(f"error: {flag} {target}: ") and phrase in captured.err
    assert captured.err.count("\n") == 1 and sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def cut_in_half(checkpoint: Path):
    """Every data file of a checkpoint's state cut to half its size (a damaged disk or copy)."""
    for f in (checkpoint / "state").rglob("*"):
        if f.is_file() and f.stat().st_size > 1:
            f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])


def test_a_resume_rewrites_a_damaged_final_checkpoint_and_moves_the_damaged_one_aside(straight, tmp_path, capsys):
    summary, reference = straight
    out = tmp_path / "run"
    shutil.copytree(reference, out)
    final = max(Checkpoints(reference / "checkpoints").all_steps())
    cut_in_half(out / "checkpoints" / str(final))
    config, spec = config_and_spec()
    resumed = runs.run(config, spec, out, resume=True, progress=False)
    err = capsys.readouterr().err
    assert f"checkpoint {final} cannot be read" in err and "checkpoints-damaged" in err
    assert (out / "checkpoints-damaged" / str(final) / "state").is_dir()
    assert resumed["final_eval"] == summary["final_eval"]
    same_files(reference, out)
    # Every checkpoint the run now holds reads back, the final one included.
    for step in Checkpoints(out / "checkpoints").all_steps():
        _, _, meta = runs.load(out, step)
        assert meta["chunk"] == step
    _, _, meta = runs.load(out)
    assert meta["chunk"] == final and "cannot be read" not in capsys.readouterr().err


def test_init_from_a_damaged_run_falls_back_or_refuses_in_one_line_leaving_nothing(straight, tmp_path, capsys):
    _, reference = straight
    source = tmp_path / "source"
    shutil.copytree(reference, source)
    steps = Checkpoints(source / "checkpoints").all_steps()
    for step in steps:
        cut_in_half(source / "checkpoints" / str(step))
    out = tmp_path / "run"
    assert train_mod.main(ARGS + ["--init-from", str(source), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"error: --init-from {source}: ") and "no checkpoint can be read" in err
    assert not out.exists()
    # With only the newest damaged, the run starts from the newest intact one, as a resume would.
    shutil.rmtree(source)
    shutil.copytree(reference, source)
    cut_in_half(source / "checkpoints" / str(steps[-1]))
    assert train_mod.main(ARGS + ["--init-from", str(source), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert f"checkpoint {steps[-1]} cannot be read" in err and f"using checkpoint {steps[-2]}" in err
    assert json.loads((out / "transfer.json").read_text())["init_from"] == str(source)


def test_a_damaged_line_in_the_middle_of_a_log_is_said_and_kept_aside_on_resume(straight, tmp_path, capsys):
    _, reference = straight
    out = tmp_path / "run"
    shutil.copytree(reference, out)
    lines = (reference / "episodes.jsonl").read_text().splitlines(keepends=True)
    (out / "episodes.jsonl").write_text("".join(lines[:2] + ["GARBAGE{{\n"] + lines[3:]))
    shutil.rmtree(out / "checkpoints" / str(max(Checkpoints(out / "checkpoints").all_steps())))
    (out / "summary.json").unlink()
    assert train_mod.main(["--out", str(out), "--resume", "--no-progress"]) == 0
    said, backend = capsys.readouterr().err.splitlines()          # the resume's notes come first
    assert backend.startswith("jax ") and said == (f"{out / 'episodes.jsonl'}: line 3 cannot be read (not a row); moved to "
                    f"{out / 'episodes.jsonl'}.damaged, the run goes on without it")
    assert (out / "episodes.jsonl.damaged").read_text() == "GARBAGE{{\n"
    assert (out / "episodes.jsonl").read_text() == "".join(lines[:2] + lines[3:])
    assert (out / "evals.jsonl").read_text() == (reference / "evals.jsonl").read_text()


def test_a_resume_refuses_other_settings_extends_a_budget_and_compiles_only_what_it_trains(straight, tmp_path,
                                                                                          capsys):
    summary, reference = straight
    out = tmp_path / "run"
    shutil.copytree(reference, out)
    saved = (out / "config.json").read_text()
    assert train_mod.main(["--out", str(out), "--resume", "--seeds", "3", "--set", "ddpg.critic_lr=0.5",
                           "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--seeds 3 (the run has 2)" in err and "--set ddpg.critic_lr=0.5" in err, err
    assert (out / "config.json").read_text() == saved
    # A finished run given its own settings again: nothing to train, nothing compiled.
    assert train_mod.main(["--out", str(out), "--resume", "--seeds", "2", "--no-progress"] + ARGS[-6:]) == 0
    again = json.loads((out / "summary.json").read_text())
    assert again["compile_s"] == summary["compile_s"] and again["final_eval"] == summary["final_eval"]
    # A larger budget is said and trained to; the run keeps it.
    assert train_mod.main(["--out", str(out), "--resume", "--max-steps", "500", "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "--max-steps 500: the run goes on from its last checkpoint to the larger budget (started with 400)" in err
    extended = json.loads((out / "summary.json").read_text())
    assert extended["chunks"] == summary["chunks"] + 1 and extended["env_steps_per_seed"] == 500
    assert json.loads((out / "config.json").read_text())["run"]["max_steps"] == 500
    assert train_mod.main(["--out", str(out), "--resume", "--no-progress"]) == 0
    assert json.loads((out / "summary.json").read_text())["chunks"] == extended["chunks"]


def test_a_config_json_edited_against_its_checkpoints_is_one_line_naming_both(straight, tmp_path, capsys):
    _, reference = straight
    out = tmp_path / "run"
    shutil.copytree(reference, out)
    (out / "summary.json").unlink()
    saved = json.loads((out / "config.json").read_text())
    saved["run"]["seeds"], saved["config"]["agent"]["ddpg"]["hidden"] = 3, [16]
    (out / "config.json").write_text(json.dumps(saved))
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert train_mod.main(["--out", str(out), "--resume", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"error: {out / 'config.json'}: its settings are not those its "
                                                   "checkpoints were saved with (config.agent.ddpg.hidden [16] (the "
                                                   "checkpoint has [32, 32]); run.seeds 3 (the checkpoint has 2)); "), err
    assert "/meta/metadata), or start a new run in another --out" in err
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_no_seed_trains_more_than_max_steps_whatever_the_chunk_length(straight, tmp_path):
    import dataclasses
    config, spec = config_and_spec()
    spec = dataclasses.replace(spec, step_budget=400)     # the agent of `straight`: its programs are compiled
    longer = runs.run(config, dataclasses.replace(spec, max_steps=100, chunk_steps=1000), tmp_path / "longer",
                      progress=False)
    assert (longer["chunks"], longer["env_steps_per_seed"]) == (1, 100)
    odd = dataclasses.replace(spec, max_steps=350)      # three chunks of 100 steps, then one of 50
    summary = runs.run(config, odd, tmp_path / "odd", progress=False)
    assert (summary["chunks"], summary["env_steps_per_seed"]) == (4, 350)
    rows = [json.loads(line) for line in (tmp_path / "odd" / "episodes.jsonl").read_text().splitlines()]
    assert max(r["env_steps"] for r in rows) <= 350 and {r["chunk"] for r in rows} == {1, 2, 3, 4}
    evals = [json.loads(line) for line in (tmp_path / "odd" / "evals.jsonl").read_text().splitlines()]
    assert [e["env_steps"] for e in evals] == [200, 350]
    runs.run(config, odd, tmp_path / "resumed", progress=False, stop_after_chunks=2)
    runs.run(config, odd, tmp_path / "resumed", resume=True, progress=False)
    same_files(tmp_path / "odd", tmp_path / "resumed")


def test_a_run_killed_before_its_first_checkpoint_starts_over_on_resume(straight, tmp_path, capsys):
    summary, reference = straight
    out = tmp_path / "run"
    config, spec = config_and_spec()
    runs.run(config, runs.RunSpec(**{**spec.__dict__, "checkpoint_every": 100}), out, progress=False,
             stop_after_chunks=2)
    assert (out / "episodes.jsonl").exists() and not any((out / "checkpoints").iterdir())
    assert train_mod.main(["--out", str(out), "--resume"]) == 0
    assert "no checkpoint yet; starting the run over" in capsys.readouterr().err
    same_files(reference, out)
    # A folder that only a kill during compilation left behind is a fresh start.
    shutil.rmtree(out)
    (out / "checkpoints").mkdir(parents=True)
    assert runs.is_fresh(out) and not runs.is_fresh(reference)


def test_bad_sizes_exit_2_before_anything_is_created(tmp_path, capsys):
    for bad in ("ddpg.hidden=[0]", "option_dqn.hidden=[]", "ddpg.batch_size=0", "ddpg.actor_lr=-1",
                "ddpg.actor_adam_eps=0", "global_actor_wait_hits=-1", "option_dqn.huber_delta=0", "ddpg.ou_sigma=-1",
                "subgoal_dqn.eps_end=7", "ddpg.critic_weight_decay=-5"):
        out = tmp_path / bad.split("=")[0]
        assert train_mod.main(ARGS + ["--set", bad, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error:") and err.count("\n") == 1 and not out.exists(), (bad, err)


@pytest.mark.parametrize("flag,value", [("--max-steps", "-1"), ("--max-steps", "0"), ("--episodes", "0"),
                                        ("--seeds", "-2")])
def test_every_count_is_checked_before_anything_starts(tmp_path, capsys, flag, value):
    out = tmp_path / "run"
    assert train_mod.main(ARGS + [flag, value, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err == f"error: {flag} must be a positive integer, got {value}\n" and not out.exists()


@pytest.mark.parametrize("flag,value", [("--max-steps", "10000000000"), ("--episodes", "2147483648"),
                                        ("--seed", "9223372036854775808"), ("--seed", "4294967296"), ("--seed", "-1")])
def test_counts_and_seeds_too_large_for_the_run_exit_2_before_anything_is_written(tmp_path, capsys, flag, value):
    out = tmp_path / "run"
    assert train_mod.main(ARGS + ["--episodes", "1000000000", flag, value, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {flag} must be ") and err.count("\n") == 1 and not out.exists(), err


@pytest.mark.parametrize("where", ["file/sub", "file"])
def test_an_unwritable_out_is_one_line_exit_2(tmp_path, capsys, where):
    from experiments import sweep as sweep_mod
    (tmp_path / "file").write_text("not a folder")
    out = tmp_path / where
    assert train_mod.main(ARGS + ["--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"error: {out}") and err.endswith("; choose another --out\n"), err
    assert (tmp_path / "file").read_text() == "not a folder"
    assert sweep_mod.main(["--maps", str(DATA / "tiny_room.toml"), "--methods", "ddpg", "--out", str(out),
                           "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"error: {out}") and err.endswith("; choose another --out\n"), err


def test_an_unknown_logger_is_one_line_exit_2(tmp_path, capsys):
    from experiments import sweep as sweep_mod
    out = tmp_path / "run"
    assert train_mod.main(ARGS + ["--logger", "nonsense", "--out", str(out)]) == 2
    assert capsys.readouterr().err == "error: --logger nonsense: unknown logger; choose from tensorboard, wandb\n"
    assert sweep_mod.main(["--logger", "nonsense", "--out", str(out)]) == 2
    assert capsys.readouterr().err == "error: --logger nonsense: unknown logger; choose from tensorboard, wandb\n"
    assert not out.exists()


def out_of_range(rule) -> list:
    """Values that break a setting's declared range (see validation.check_ranges)."""
    if isinstance(rule, tuple):
        return ["nonsense"]
    if rule.startswith("null or "):
        return out_of_range(rule.removeprefix("null or "))
    simple = {"bool": [2], "text": ["", 5], "widths": [(), (0,), (64, -1)], "finite": [float("inf"), float("nan")]}
    if rule in simple:
        return simple[rule]
    whole, rule = rule.startswith("int "), rule.removeprefix("int ")
    if rule[0] in "([":
        low, high = (float(x) for x in rule[1:-1].split(","))
        return [low - 1 if rule[0] == "[" else low, high + 1 if rule[-1] == "]" else high]
    op, bound = rule.split()
    below = float(bound) if op == ">" else float(bound) - 1
    return [int(below), 1.5, "7"] if whole else [below, float("inf"), "7"]


def test_every_setting_declares_its_range_and_is_checked_against_it():
    import copy
    import config_fields
    from ldsc_jax.runs.validation import check_ranges

    def settings(config):               # (path of names, rule) of every setting below `config`
        for path, field, _ in config_fields.settings(config):
            yield path, config_fields.range_of(field)

    def with_value(config, path, value):  # as a hand-written config.json could hold it (no constructor checks)
        config = copy.copy(config)
        object.__setattr__(config, path[0], value if len(path) == 1 else with_value(getattr(config, path[0]),
                                                                                 path[1:], value))
        return config
    default = ExperimentConfig()
    check_ranges(default)
    found = list(settings(default))
    assert len(found) > 90
    for path, rule in found:
        name = ".".join(p for p in path if p != "agent")
        for value in out_of_range(rule):
            with pytest.raises(runs.BadInput, match=f"^--set {name}="):
                check_ranges(with_value(default, path, value))


def test_a_failed_checkpoint_write_is_one_line_exit_1_and_the_last_checkpoint_stays(tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    save = Checkpoints.save

    def full_disk(self, step, state, meta):
        if step >= 2:
            raise OSError(28, "No space left on device")
        save(self, step, state, meta)
    monkeypatch.setattr(Checkpoints, "save", full_disk)
    assert train_mod.main(ARGS + ["--out", str(out)]) == 1
    backend, error = capsys.readouterr().err.splitlines()      # what it ran on, then the one error line
    assert backend.startswith(f"jax {jax.__version__} on cpu: ")
    assert "cannot write checkpoint 2 (" in error and "checkpoint 1 is intact" in error
    monkeypatch.setattr(Checkpoints, "save", save)
    assert Checkpoints(out / "checkpoints").all_steps() == [1]
    assert train_mod.main(["--out", str(out), "--resume"]) == 0


FULL_DISK = """
import resource, signal, sys
from experiments import train
from ldsc_jax.checkpoint import Checkpoints
save = Checkpoints.save

def full_disk(self, step, state, meta):        # orbax's own writes fail, in its threads, as on a full disk
    if step < 2:
        return save(self, step, state, meta)
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (4096, resource.RLIM_INFINITY))
    save(self, step, state, meta)
Checkpoints.save = full_disk
sys.exit(train.main(sys.argv[1:]))
"""


def test_a_full_disk_during_a_save_prints_only_our_line(tmp_path):
    out = tmp_path / "run"
    done = subprocess.run([sys.executable, "-c", FULL_DISK, *ARGS, "--out", str(out)], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 1, done.stderr[-3000:]
    assert len(done.stderr.splitlines()) == 2, done.stderr[-5000:]
    backend, error = done.stderr.splitlines()          # what it ran on, then the one error line
    assert backend.startswith("jax ") and error.startswith(f"error: {out / 'checkpoints'}: cannot write checkpoint 2 (")
    assert error.endswith("checkpoint 1 is intact")
    assert Checkpoints(out / "checkpoints").all_steps() == [1]
    assert not list((out / "checkpoints").glob("2.orbax-checkpoint-tmp*"))     # the failed save's space is freed


def test_a_signal_during_a_save_names_the_checkpoint_that_save_completed(tmp_path, monkeypatch):
    out = tmp_path / "run"
    save = Checkpoints.save

    def terminated_while_saving(self, step, state, meta):
        if step == 2:
            os.kill(os.getpid(), signal.SIGTERM)       # arrives while the save is in progress
        save(self, step, state, meta)
    monkeypatch.setattr(Checkpoints, "save", terminated_while_saving)
    config, spec = config_and_spec()
    with pytest.raises(runs.Interrupted) as stopped:
        runs.run(config, spec, out, progress=False)
    assert stopped.value.signum == signal.SIGTERM and Checkpoints(out / "checkpoints").all_steps() == [1, 2]
    line = runs.interrupted_line(stopped.value, "RESUME")
    assert line == "interrupted (SIGTERM); checkpoint 2 is the last one; continue with: RESUME"


def test_an_interrupt_whose_handler_runs_in_a_gc_callback_stops_the_run_at_the_next_safe_point(straight, tmp_path,
                                                                                               monkeypatch):
    # A signal's handler runs wherever the main thread is, also inside a garbage-collection
    # callback (XLA registers one), where Python ignores any exception. Delivered there at each
    # call of the loop's collaborators in turn, it must stop the run once that chunk is saved.
    import gc
    from ldsc_jax.runs import loop
    from ldsc_jax.train import Trainer
    _, reference = straight
    config, spec = config_and_spec()
    places = {"train_chunk": (Trainer, 4), "evaluate": (loop, 3), "save": (Checkpoints, 4)}
    calls, target, deliver_at = {}, [], [None]      # deliver_at: (place, its call number) of the next signal

    def in_gc_callback(phase, info):
        if phase == "start" and target:
            target.pop()
            signal.getsignal(signal.SIGINT)(signal.SIGINT, None)

    def counted(name, original):
        def call(*args, **kwargs):
            calls[name] = calls.get(name, 0) + 1
            if (name, calls[name]) == deliver_at[0]:
                target.append(True)
                gc.collect()
                assert not target                      # the handler ran inside gc's callback
            return original(*args, **kwargs)
        return call
    for name, (owner, _) in places.items():
        monkeypatch.setattr(owner, name, counted(name, getattr(owner, name)))
    gc.callbacks.append(in_gc_callback)
    try:
        for point in [(name, k) for name, (_, n) in places.items() for k in range(1, n + 1)]:
            calls.clear()
            deliver_at[0] = point
            out = tmp_path / f"{point[0]}{point[1]}"
            with pytest.raises(runs.Interrupted) as stopped:
                runs.run(config, spec, out, progress=False)
            steps = Checkpoints(out / "checkpoints").all_steps()
            assert stopped.value.signum == signal.SIGINT and stopped.value.last_checkpoint == max(steps), point
            assert not (out / "summary.json").exists() and not (out / LOCK_NAME).exists(), point
            if point in (("train_chunk", 2), ("evaluate", 3)):
                deliver_at[0] = None
                runs.run(config, spec, out, resume=True, progress=False)
                same_files(reference, out)
    finally:
        gc.callbacks.remove(in_gc_callback)


def test_ctrl_c_stops_with_exit_130_and_names_the_resume_command(tmp_path):
    out = tmp_path / "run"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "experiments.train", *ARGS, "--max-steps", "100000",
                             "--out", str(out)], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    for line in proc.stdout:                 # the first progress line: training has started
        if line.startswith("chunk 1 "):
            break
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    backend, interrupted = err.splitlines()          # what it ran on, then the one line about the stop
    assert backend.startswith("jax ") and "interrupted (SIGINT)" in interrupted
    assert f"--out {out} --resume" in interrupted
    assert not (out / LOCK_NAME).exists()


def test_a_seed_whose_parameters_become_nan_is_frozen_and_the_others_go_on_bitwise(straight):
    import jax
    import jax.numpy as jnp
    import numpy as np
    from ldsc_jax.runs.health import FrozenSeeds
    from ldsc_jax.sweeps.table import table_rows
    from ldsc_jax.train import make_train
    config, spec = config_and_spec()
    trainer = make_train(config, 2, 100, run_steps=spec.planned(config).step_budget)
    reference = trainer.init(jax.random.PRNGKey(0))
    for _ in range(3):
        reference, _ = trainer.train_chunk(reference)
    state, _ = trainer.train_chunk(trainer.init(jax.random.PRNGKey(0)))
    poison = lambda x: x.at[1].set(jnp.nan) if jnp.issubdtype(x.dtype, jnp.floating) else x
    state = state.replace(learners=state.learners.replace(actor_params=jax.tree.map(poison, state.learners.actor_params)))
    frozen = FrozenSeeds(trainer)
    state = frozen.after_chunk(state, 1)
    assert frozen.at == {1: 1} and frozen.as_json() == {"1": 1}
    kept = jax.tree.map(lambda x: np.asarray(x[1]), state)
    for chunk in (2, 3):
        state, log = trainer.train_chunk(state)
        state = frozen.after_chunk(state, chunk)
        assert {r["seed"] for r in frozen.keep_rows(log.rows())} <= {0}
    same = lambda a, b: all(np.array_equal(x, y, equal_nan=True) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))
    assert same(jax.tree.map(lambda x: x[0], state), jax.tree.map(lambda x: x[0], reference))   # seed 0 unharmed
    assert same(jax.tree.map(lambda x: x[1], state), kept)                                      # seed 1 frozen
    ev = frozen.blank(runs.evaluate(trainer, state, jax.random.PRNGKey(1), 1))
    assert ev["success_rate"][1] is None and ev["success_rate"][0] is not None
    # The tables leave the frozen seed out of every mean and say so.
    summary = dict(straight[0], final_eval=ev, frozen_seeds=frozen.as_json())
    episodes = [dict(seed=s, episode=0, success=True, episode_return=-5.0) for s in (0, 1)]
    row = table_rows([dict(map="tiny_room", method="ddpg", summary=summary, episodes=episodes)])[0]
    assert row["frozen_seeds"] == 1 and row["success_mean"] == 100 * ev["success_rate"][0]


def test_one_diverging_seed_of_a_run_leaves_the_others_bitwise_the_same(straight, tmp_path, monkeypatch, capsys):
    import jax.numpy as jnp
    import numpy as np
    from ldsc_jax.runs.health import FrozenSeeds
    summary, reference = straight
    after_chunk = FrozenSeeds.after_chunk

    def diverge_seed_1(self, state, chunk, desc=None):     # seed 1's actor becomes NaN in chunk 2
        if chunk == 2:
            poison = lambda x: x.at[1].set(jnp.nan) if jnp.issubdtype(x.dtype, jnp.floating) else x
            state = state.replace(learners=state.learners.replace(
                actor_params=jax.tree.map(poison, state.learners.actor_params)))
        return after_chunk(self, state, chunk, desc)
    monkeypatch.setattr(FrozenSeeds, "after_chunk", diverge_seed_1)
    out = tmp_path / "run"
    config, spec = config_and_spec()
    diverged = runs.run(config, spec, out, progress=False)
    assert "seed 1: parameters became NaN or Inf in chunk 2" in capsys.readouterr().err
    assert diverged["frozen_seeds"] == {"1": 2} and diverged["final_eval"]["success_rate"][1] is None
    rows = lambda run_dir, seed: [r for r in map(json.loads, (run_dir / "episodes.jsonl").read_text().splitlines())
                                  if r["seed"] == seed]
    assert rows(out, 0) == rows(reference, 0) and max(r["chunk"] for r in rows(out, 1)) <= 2
    for key in ("success_rate", "steps"):
        assert diverged["final_eval"][key][0] == summary["final_eval"][key][0]
    (_, healthy, _), (_, mixed, _) = runs.load(reference), runs.load(out)
    for x, y in zip(jax.tree.leaves(healthy), jax.tree.leaves(mixed)):
        np.testing.assert_array_equal(np.asarray(x)[0], np.asarray(y)[0])


def test_checkpoint_saves_log_no_orbax_wait_warning(tmp_path, monkeypatch, caplog):
    # Checkpoints.save waits for each save; orbax would then warn on the next save that it had
    # to wait for the previous one. Threshold 0: orbax's warning fires on every save.
    import jax.numpy as jnp
    from orbax.checkpoint import checkpoint_manager
    monkeypatch.setattr(checkpoint_manager, "_WAIT_FOR_PREV_SAVE_WARNING_THRESHOLD_SECS", -1.0)
    store = Checkpoints(tmp_path / "ck")
    with caplog.at_level("WARNING"):
        for step in range(3):
            store.save(step, {"x": jnp.arange(3.0) + step}, {"chunk": step})
    assert store.all_steps() == [0, 1, 2]
    passed = [r for r in caplog.records if "previous save" in r.getMessage()]
    assert passed == []


def test_a_save_over_a_cut_one_logs_nothing(tmp_path, caplog):
    # A save cut off by a kill leaves its temporary folder; the next save of that step removes it
    # (orbax warns that it does), which a resume has already said in its own line.
    import jax.numpy as jnp
    store = Checkpoints(tmp_path / "ck")
    store.save(0, {"x": jnp.arange(3.0)}, {"chunk": 0})
    (tmp_path / "ck" / "1.orbax-checkpoint-tmp").mkdir()
    with caplog.at_level("WARNING"):
        store.save(1, {"x": jnp.arange(3.0) + 1}, {"chunk": 1})
    assert store.all_steps() == [0, 1] and not (tmp_path / "ck" / "1.orbax-checkpoint-tmp").exists()
    assert [r.getMessage() for r in caplog.records] == []


def test_backend_line_and_the_gpu_warning(monkeypatch):
    from experiments import cli
    monkeypatch.setattr(cli, "nvidia_gpu_present", lambda: False)
    (line,) = cli.backend_lines()
    assert line == f"jax {jax.__version__} on cpu: {len(jax.devices())} device{'s' if len(jax.devices()) > 1 else ''} " \
                   f"({len(jax.devices())} x cpu)"
    monkeypatch.setattr(cli, "nvidia_gpu_present", lambda: True)
    line, warning = cli.backend_lines()
    assert warning.startswith("warning: this machine has an NVIDIA GPU but JAX runs on the CPU")
    assert 'pip install -e ".[cuda12]"' in warning


def test_gpu_extras_install_cuda_builds_of_jax():
    import tomllib
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    for cuda in ("cuda12", "cuda13"):
        (requirement,) = extras[cuda]
        assert requirement.startswith(f"jax[{cuda}]")


def documented_fields(section: str) -> list[str]:
    """The `field` column of the table under `## {section}` in docs/FILES.md."""
    text = (ROOT / "docs" / "FILES.md").read_text()
    body = text.split(f"\n## {section}\n", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in body.splitlines() if line.startswith("| `")]
    return [line.split("`")[1] for line in rows]


def test_a_checkpoint_opens_with_orbax_alone_as_docs_files_describes(straight):
    import numpy as np
    import orbax.checkpoint as ocp
    from ldsc_jax.formats import RUN_FORMAT
    _, out = straight
    step = max(int(p.name) for p in (out / "checkpoints").iterdir() if p.name.isdigit())
    flat = ocp.StandardCheckpointer().restore((out / "checkpoints" / str(step) / "state").absolute())
    meta = json.loads((out / "checkpoints" / str(step) / "meta" / "metadata").read_text())
    assert meta["format"] == RUN_FORMAT and meta["chunk"] == step
    assert sorted(meta) == sorted(documented_fields("Checkpoints"))
    trainer, state, _ = runs.load(out)
    leaves = {jax.tree_util.keystr(path): np.asarray(leaf)
              for path, leaf in jax.tree_util.tree_flatten_with_path(state)[0] if leaf.size}
    assert set(flat) == set(leaves)
    for path, leaf in leaves.items():
        np.testing.assert_array_equal(flat[path], leaf, err_msg=path)


def test_the_logs_hold_the_fields_docs_files_lists(straight):
    summary, out = straight
    episode = json.loads((out / "episodes.jsonl").read_text().splitlines()[0])
    assert sorted(episode) == sorted(documented_fields("episodes.jsonl"))
    evaluation = json.loads((out / "evals.jsonl").read_text().splitlines()[0])
    assert sorted(evaluation) == sorted(documented_fields("evals.jsonl"))
    documented = set(documented_fields("summary.json"))
    assert set(summary) == documented
    assert sorted(summary["final_eval"]) == sorted(set(evaluation) - {"chunk", "env_steps", "episodes"})


def test_a_hash_runs_overrides_apply_on_top_of_its_own_small_settings():
    base, unrolled = hash_config("ldsc"), hash_config("ldsc", overrides=("physics.unroll=true",))
    assert not base.physics.unroll and unrolled.physics.unroll
    assert unrolled.agent.ddpg.hidden == base.agent.ddpg.hidden == (32, 32)      # the hash runs' SMALL networks kept
