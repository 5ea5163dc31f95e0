"""Experiment loggers (ldsc_jax.runs.loggers): TensorBoard and Weights & Biases mirror the JSONL
logs, resume without duplicates, and missing packages are a clear exit 2."""

import dataclasses
import importlib.machinery
import importlib.util
import json
import struct
import sys
import types
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from experiments import sweep as sweep_mod
from experiments import train as train_mod
from ldsc_jax import runs
from ldsc_jax.runs import loggers as loggers_mod
from ldsc_jax.runs.logs import read_rows
from ldsc_jax.sweeps.config import PRESETS, sweep_from_dict, sweep_to_dict
from ldsc_jax.sweeps.plan import plan_sweep
from tests.test_runs import ARGS, config_and_spec


def tensorboard_scalars(logdir: Path) -> dict[str, dict[int, float]]:
    """{tag: {step: value}} as TensorBoard shows it: event files in order, a SessionLog START
    at step p (tensorboardX's purge_step) hiding every earlier event at step >= p."""
    from tensorboardX.proto.event_pb2 import Event, SessionLog
    scalars: dict[str, dict[int, float]] = defaultdict(dict)
    for path in sorted(logdir.glob("events.out.tfevents.*")):
        data, at = path.read_bytes(), 0
        while at < len(data):
            (length,) = struct.unpack("<Q", data[at:at + 8])
            event = Event.FromString(data[at + 12:at + 12 + length])
            at += 12 + length + 4
            if event.HasField("session_log") and event.session_log.status == SessionLog.START:
                for values in scalars.values():
                    for step in [s for s in values if s >= event.step]:
                        del values[step]
            for value in event.summary.value:
                if value.HasField("simple_value"):
                    scalars[value.tag][event.step] = value.simple_value
    return {tag: values for tag, values in scalars.items() if values}


def test_chunk_scalars_by_hand():
    rows = [dict(seed=0, env_steps=60, episode_return=-60, success=False, episode_steps=60, options_in_use=0,
                 subgoals_reached=0),
            dict(seed=1, env_steps=35, episode_return=-34, success=True, episode_steps=35, options_in_use=2,
                 subgoals_reached=1)]
    ev = dict(env_steps=100, success_rate=[1.0, None, 0.5], steps=[20.0, None, 40.0],
              episode_return=[-19.0, None, -39.0])
    got = loggers_mod.chunk_scalars(rows, ev, 100)
    assert sorted(got) == [35, 60, 100]
    assert got[35] == {"episode_return/seed_1": -34.0, "success/seed_1": 1.0, "episode_steps/seed_1": 35.0,
                       "options_in_use/seed_1": 2.0, "subgoals_reached/seed_1": 1.0}
    assert got[60]["episode_return/seed_0"] == -60.0 and got[60]["success/seed_0"] == 0.0
    assert got[100] == {"train/episodes": 2.0, "train/episode_return": -47.0, "train/success": 0.5,
                        "train/episode_steps": 47.5, "train/options_in_use": 1.0,
                        "eval/success_rate": 0.75, "eval/steps": 30.0, "eval/episode_return": -29.0,
                        "eval_success_rate/seed_0": 1.0, "eval_success_rate/seed_2": 0.5}   # frozen seed 1: none
    assert loggers_mod.chunk_scalars([], None, 200) == {}
    assert loggers_mod.final_scalars(dict(success_rate=[1.0, 0.0], steps=[10.0, 30.0], episode_return=[-9.0, -30.0]),
                                     400)[400]["final/success_rate"] == 0.5


def expected_scalars(out: Path) -> dict[str, dict[int, float]]:
    """What the loggers must show for the run in `out`, from its JSONL logs and summary."""
    expected: dict[str, dict[int, float]] = defaultdict(dict)
    for r in read_rows(out / "episodes.jsonl"):
        expected[f"episode_return/seed_{r['seed']}"][r["env_steps"]] = float(r["episode_return"])
        expected[f"success/seed_{r['seed']}"][r["env_steps"]] = float(r["success"])
    for ev in read_rows(out / "evals.jsonl"):
        expected["eval/success_rate"][ev["env_steps"]] = float(np.mean(ev["success_rate"]))
    summary = json.loads((out / "summary.json").read_text())
    expected["final/episode_return"][summary["env_steps_per_seed"]] = float(np.mean(summary["final_eval"]["episode_return"]))
    return expected


@pytest.fixture(scope="module")
def tb_straight(tmp_path_factory):
    """An uninterrupted run with TensorBoard (checkpoints every 2 chunks of 4)."""
    out = tmp_path_factory.mktemp("tb") / "run"
    config, spec = config_and_spec()
    spec = dataclasses.replace(spec, checkpoint_every=2, loggers=("tensorboard",))
    runs.run(config, spec, out, progress=False)
    return config, spec, out


def test_tensorboard_mirrors_the_logs(tb_straight):
    _, _, out = tb_straight
    shown = tensorboard_scalars(out / "tensorboard")
    for tag, values in expected_scalars(out).items():
        assert shown[tag] == pytest.approx(values), tag
    assert {"train/success", "options_in_use/seed_1", "eval_success_rate/seed_0"} <= set(shown)
    assert max(shown["train/episodes"]) == 400                         # the last chunk's end


def test_a_resume_purges_the_tensorboard_events_past_its_checkpoint(tb_straight, tmp_path):
    config, spec, reference = tb_straight
    out = tmp_path / "run"
    runs.run(config, spec, out, progress=False, stop_after_chunks=3)      # chunk 3 logged, checkpoint 2 kept
    assert max(tensorboard_scalars(out / "tensorboard")["train/episodes"]) == 300
    runs.run(config, spec, out, resume=True, progress=False)              # from chunk 2: purge step 201
    assert len(list((out / "tensorboard").glob("events.out.tfevents.*"))) == 2
    assert tensorboard_scalars(out / "tensorboard") == tensorboard_scalars(reference / "tensorboard")


def test_a_resume_in_the_same_second_keeps_the_earlier_event_file(tmp_path, monkeypatch):
    import tensorboardX.event_file_writer as event_file_writer
    monkeypatch.setattr(event_file_writer, "time", types.SimpleNamespace(time=lambda: 1_800_000_000.0))
    first = loggers_mod.TensorBoardLogger(tmp_path, None, {"config": {}})
    first.write({100: {"train/episodes": 1.0}, 200: {"train/episodes": 2.0}})
    first.close()
    second = loggers_mod.TensorBoardLogger(tmp_path, 100, {"config": {}})      # resumed from step 100
    second.write({200: {"train/episodes": 3.0}})
    second.close()
    assert len(list((tmp_path / "tensorboard").glob("events.out.tfevents.1800000000.*"))) == 2
    assert tensorboard_scalars(tmp_path / "tensorboard")["train/episodes"] == {100: 1.0, 200: 3.0}


class FakeWandb(types.ModuleType):
    """A stand-in for the wandb package: records every run it is asked to start and log."""

    def __init__(self):
        super().__init__("wandb")
        self.__spec__ = importlib.machinery.ModuleSpec("wandb", None)
        self.runs = []
        self.Settings = lambda **kwargs: kwargs

    def init(self, **kwargs):
        run = types.SimpleNamespace(kwargs=kwargs, logged=[], finished=False)
        run.log = lambda data, step: run.logged.append((step, dict(data)))
        run.finish = lambda: setattr(run, "finished", True)
        self.runs.append(run)
        return run


def test_wandb_resumes_its_run_and_sends_every_step_once(tb_straight, tmp_path, monkeypatch):
    config, spec, reference = tb_straight
    fake = FakeWandb()
    monkeypatch.setitem(sys.modules, "wandb", fake)
    spec = dataclasses.replace(spec, loggers=("wandb",))
    out = tmp_path / "run"
    runs.run(config, spec, out, progress=False, stop_after_chunks=3, desc="tiny/ddpg")
    runs.run(config, spec, out, resume=True, progress=False, desc="tiny/ddpg")
    first, second = fake.runs
    run_id = first.kwargs["id"]
    assert len(run_id) == 8 and second.kwargs["id"] == run_id and second.kwargs["resume"] == "allow"
    assert first.kwargs["name"] == "tiny/ddpg" and first.kwargs["dir"] == str(out)
    assert first.kwargs["settings"]["console"] == "off"                   # our stdout and stderr stay ours
    assert first.kwargs["config"]["config"]["method"] == "ddpg" and first.finished and second.finished
    steps = [step for run in fake.runs for step, _ in run.logged]
    assert steps == sorted(steps)                                         # never back in time
    sent_pairs = [(step, tag) for run in fake.runs for step, data in run.logged for tag in data]
    assert len(sent_pairs) == len(set(sent_pairs))                        # nothing sent twice
    sent: dict[str, dict[int, float]] = defaultdict(dict)
    for run in fake.runs:
        for step, data in run.logged:
            for tag, value in data.items():
                sent[tag][step] = value
    shown = tensorboard_scalars(reference / "tensorboard")                # float32 there
    assert sent.keys() == shown.keys(), set(sent) ^ set(shown)
    for tag, values in shown.items():
        assert sent[tag] == pytest.approx(values, rel=1e-6), tag
    kept = json.loads((out / "loggers.json").read_text())["wandb"]
    assert kept["id"] == run_id and kept["step"] == max(steps) == 400 and "final/success_rate" in kept["tags"]


def test_a_missing_logger_package_is_exit_2_before_anything_is_written(tmp_path, capsys, monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name in ("wandb", "tensorboardX")
                        else real(name, *a))
    out = tmp_path / "run"
    assert train_mod.main(ARGS + ["--logger", "wandb", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and 'needs the wandb package' in err and 'pip install -e ".[wandb]"' in err
    assert not out.exists()
    assert sweep_mod.main(["--logger", "tensorboard", "--out", str(out)]) == 2
    assert 'pip install -e ".[tensorboard]"' in capsys.readouterr().err and not out.exists()
    assert train_mod.main(ARGS + ["--logger", "mlflow", "--out", str(out)]) == 2
    assert capsys.readouterr().err == "error: --logger mlflow: unknown logger; choose from tensorboard, wandb\n"
    with pytest.raises(runs.BadInput, match="unknown logger"):
        runs.RunSpec(loggers=("mlflow",))


def test_a_sweep_keeps_its_loggers_for_every_run_and_on_resume():
    quick = PRESETS["quick"]
    sweep = dataclasses.replace(quick, run=dataclasses.replace(quick.run, loggers=("tensorboard", "wandb")))
    assert [run.spec.loggers for run in plan_sweep(sweep).runs] == [("tensorboard", "wandb")] * 2
    saved = json.loads(json.dumps(sweep_to_dict(sweep)))
    assert sweep_from_dict(saved) == sweep
    del saved["loggers"]                                                   # a sweep.json of an older version
    assert sweep_from_dict(saved).run.loggers == ()
    parsed, *_ = sweep_mod.parse_args(["--logger", "tensorboard", "--logger", "tensorboard", "--out", "/nonexistent/x"])
    assert parsed.run.loggers == ("tensorboard",)


def test_loggers_write_off_the_training_loop_and_a_failure_stops_only_them(tmp_path, monkeypatch, capsys):
    import threading
    fake, release = FakeWandb(), threading.Event()
    monkeypatch.setitem(sys.modules, "wandb", fake)
    settings = {"config": {"method": "ldsc", "map": "far_key"}, "run": {}}
    loggers = loggers_mod.RunLoggers(("wandb",), tmp_path, settings, "far_key/ldsc")
    loggers.open(None)
    fake.runs[0].log = lambda data, step: (release.wait(), fake.runs[0].logged.append((step, data)))
    loggers.write({10: {"train/success": 1.0}})              # returns while the logger is still blocked
    assert fake.runs[0].logged == []
    release.set()
    loggers.close()
    assert fake.runs[0].logged == [(10, {"train/success": 1.0})] and fake.runs[0].finished
    broken = loggers_mod.RunLoggers(("wandb",), tmp_path / "b", settings, "far_key/ldsc")
    (tmp_path / "b").mkdir()
    broken.open(None)
    fake.runs[1].log = lambda data, step: 1 / 0
    for step in (10, 20):
        broken.write({step: {"train/success": 1.0}})
    broken.close()
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "logging to wandb stopped (ZeroDivisionError" in err
