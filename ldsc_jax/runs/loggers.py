"""Experiment loggers: TensorBoard event files and Weights & Biases runs that mirror a run's
JSONL logs (episodes.jsonl and evals.jsonl stay the record).

A run calls `RunLoggers.write` once per chunk with the rows it has just appended; the loggers
write from a thread of their own, so they cost the training loop one queue put per chunk and
nothing inside the compiled program. Every scalar's step is
the env step per seed at which it happened (an episode's end, a chunk's end, an evaluation).
A resumed run continues its loggers: TensorBoard purges the events past the checkpoint it
resumed from (`purge_step`), and since a resume recomputes the rows after it identically, the
Weights & Biases logger skips the steps it has already sent (its run id and last step are kept
in the run folder's loggers.json).
"""

from __future__ import annotations

import importlib.util
import json
import os
import queue
import secrets
import shutil
import string
import sys
import threading
from collections import defaultdict
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ldsc_jax.runs.logs import write_atomic
from ldsc_jax.runs.spec import BadInput, check_logger_names

TENSORBOARD_DIR = "tensorboard"   # event files, in the run folder
STATE_FILE = "loggers.json"       # the loggers' own bookkeeping, in the run folder
_NEEDS = {"tensorboard": ("tensorboardX", 'pip install -e ".[tensorboard]"'),
          "wandb": ("wandb", 'pip install -e ".[wandb]"')}


def check_loggers(names: Sequence[str]) -> None:
    """BadInput for a logger that is unknown or whose package is not installed."""
    check_logger_names(names)
    for name in names:
        module, install = _NEEDS[name]
        if importlib.util.find_spec(module) is None:
            raise BadInput(f"--logger {name} needs the {module} package, which is not installed: {install}")


def chunk_scalars(rows: Sequence[dict], eval_row: dict | None, chunk_end_step: int) -> dict[int, dict[str, float]]:
    """{env step: {tag: value}} for one chunk: each finished episode per seed, the chunk's means
    over its finished episodes, and the evaluation (mean over seeds and per seed)."""
    scalars: dict[int, dict[str, float]] = defaultdict(dict)
    for r in rows:
        at = scalars[int(r["env_steps"])]
        for key in ("episode_return", "success", "episode_steps", "options_in_use", "subgoals_reached"):
            at[f"{key}/seed_{r['seed']}"] = float(r[key])
    if rows:
        at = scalars[int(chunk_end_step)]
        at["train/episodes"] = float(len(rows))
        for key in ("episode_return", "success", "episode_steps", "options_in_use"):
            at[f"train/{key}"] = float(np.mean([r[key] for r in rows]))
    if eval_row is not None:
        _eval_scalars(scalars[int(eval_row["env_steps"])], eval_row, "eval")
    return dict(scalars)


def _eval_scalars(at: dict[str, float], ev: dict, prefix: str) -> None:
    for key in ("success_rate", "steps", "episode_return"):
        values = [v for v in ev[key] if v is not None]          # frozen seeds: null
        if values:
            at[f"{prefix}/{key}"] = float(np.mean(values))
    for seed, value in enumerate(ev["success_rate"]):
        if value is not None:
            at[f"{prefix}_success_rate/seed_{seed}"] = float(value)
    for task in ev.get("by_task", ()):
        values = [v for v in task["success_rate"] if v is not None]
        if values:
            at[f"{prefix}_task_{task['task']}/success_rate"] = float(np.mean(values))


def final_scalars(final_eval: dict, step: int) -> dict[int, dict[str, float]]:
    """The final greedy evaluation (summary.json's `final_eval`) under the tag prefix `final`."""
    at: dict[str, float] = {}
    _eval_scalars(at, final_eval, "final")
    return {int(step): at}


class TensorBoardLogger:
    """Event files in RUN/tensorboard/ (tensorboardX), one event per step holding all its
    scalars; a sweep's runs lie in OUT/MAP/METHOD, so `tensorboard --logdir OUT` shows its
    methods side by side under the same tags."""

    def __init__(self, out: Path, resumed_step: int | None, settings: dict[str, Any]):
        from tensorboardX import FileWriter
        from tensorboardX.proto.event_pb2 import Event, SessionLog
        from tensorboardX.proto.summary_pb2 import Summary
        from tensorboardX.summary import text
        self.summary = Summary
        logdir = out / TENSORBOARD_DIR
        # tensorboardX names an event file by the second it opens and the host, and truncates a file
        # of that name: the numbered suffix keeps a resume in the same second from erasing the events
        # of the invocation before it.
        earlier = len(list(logdir.glob("events.out.tfevents.*"))) if logdir.is_dir() else 0
        self.writer = FileWriter(str(logdir), flush_secs=3600, filename_suffix=f".{earlier:04d}")
        if resumed_step is None:
            self.writer.add_summary(text("settings", f"```\n{json.dumps(settings, indent=2)}\n```"), 0)
        else:   # TensorBoard hides the events at steps past the checkpoint (an interrupted run's)
            self.writer.add_event(Event(step=resumed_step + 1, session_log=SessionLog(status=SessionLog.START)))

    def write(self, scalars: dict[int, dict[str, float]]) -> None:
        value = self.summary.Value
        for step in sorted(scalars):
            self.writer.add_summary(self.summary(value=[value(tag=tag, simple_value=v)
                                                        for tag, v in scalars[step].items()]), step)
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()


class WandbLogger:
    """A Weights & Biases run (files in RUN/wandb/; `WANDB_MODE=offline` works with no network,
    `WANDB_PROJECT` names the project, default ldsc-jax). A resumed run logs to the same run id
    and skips what it has already sent (loggers.json keeps the last step and the tags sent at it)."""

    def __init__(self, out: Path, resumed_step: int | None, settings: dict[str, Any], name: str, state: dict):
        import wandb
        self.state = state
        if resumed_step is None or "id" not in state:
            state.clear()
            state.update(id=_new_run_id(), step=-1, tags=[])
        config = settings["config"]
        self.run = wandb.init(project=os.environ.get("WANDB_PROJECT", "ldsc-jax"), name=name, id=state["id"],
                              resume="allow", dir=str(out), config=settings, job_type=config["method"],
                              tags=[Path(str(config["map"])).stem, config["method"]],
                              settings=wandb.Settings(quiet=True, console="off"))   # our streams stay ours

    def write(self, scalars: dict[int, dict[str, float]]) -> None:
        for step in sorted(scalars):
            if step < self.state["step"]:
                continue
            if step > self.state["step"]:
                self.state.update(step=step, tags=[])
            data = {tag: value for tag, value in scalars[step].items() if tag not in self.state["tags"]}
            if data:
                self.run.log(data, step=step)
                self.state["tags"] += list(data)

    def close(self) -> None:
        self.run.finish()


def _new_run_id() -> str:
    """A W&B run id: 8 characters from [a-z0-9], as W&B makes them."""
    return "".join(secrets.choice(string.ascii_lowercase + string.digits) for _ in range(8))


class RunLoggers:
    """The loggers of one run, opened once the run knows where it starts (none: every call
    does nothing). They write from a thread of their own: `write` only queues a chunk's
    scalars, so the training loop never waits for them; `close` waits until all is written."""

    def __init__(self, names: Sequence[str], out: Path, settings: dict[str, Any], name: str):
        self.names, self.out, self.settings, self.name = tuple(names), out, settings, name
        self.loggers, self.state, self.keeps_state = [], {}, "wandb" in names
        self.queue: queue.Queue | None = None
        self.thread: threading.Thread | None = None
        self.failed = False

    def open(self, resumed_step: int | None) -> None:
        """Start the loggers; `resumed_step`: the env step per seed of the checkpoint a resumed
        run continues from (None: a new run)."""
        if not self.names:
            return
        path = self.out / STATE_FILE
        self.state = json.loads(path.read_text()) if resumed_step is not None and path.exists() else {}
        for logger in self.names:
            if logger == "tensorboard":
                self.loggers.append(TensorBoardLogger(self.out, resumed_step, self.settings))
            elif logger == "wandb":
                self.loggers.append(WandbLogger(self.out, resumed_step, self.settings, self.name,
                                                self.state.setdefault("wandb", {})))
        if self.keeps_state:
            self._save()
        self.queue = queue.Queue()
        self.thread = threading.Thread(target=self._drain, name="ldsc-loggers", daemon=True)
        self.thread.start()

    def write(self, scalars: dict[int, dict[str, float]]) -> None:
        if self.queue is not None and scalars:
            self.queue.put(scalars)

    def write_chunk(self, rows: Sequence[dict], eval_row: dict | None, chunk_end_step: int, active=None) -> None:
        """A chunk's episode rows and evaluation row (see `chunk_scalars`); `active`: which seeds
        trained in it (a joint program's finished cells stay out of its logs; one run's seeds all do)."""
        if self.queue is not None:
            self.write(chunk_scalars(rows, eval_row, chunk_end_step))

    def write_final(self, final_eval: dict, step: int) -> None:
        if self.queue is not None:
            self.write(final_scalars(final_eval, step))

    def close(self) -> None:
        if self.thread is not None:
            self.queue.put(None)
            self.thread.join()
            self.thread = self.queue = None
        for logger in self.loggers:
            logger.close()
        self.loggers = []

    def _drain(self) -> None:
        while (scalars := self.queue.get()) is not None:
            if self.failed:
                continue
            try:
                for logger in self.loggers:
                    logger.write(scalars)
                if self.keeps_state:
                    self._save()
            except Exception as err:     # a logger's failure stops the loggers, never the run
                self.failed = True
                print(f"warning: {self.out}: logging to {', '.join(self.names)} stopped ({type(err).__name__}: "
                      f"{err}); the JSONL logs go on", file=sys.stderr)

    def _save(self) -> None:
        write_atomic(self.out / STATE_FILE, json.dumps(self.state, indent=2))


def forget(out: Path) -> None:
    """Remove what loggers wrote into `out` (a run that starts over)."""
    shutil.rmtree(out / TENSORBOARD_DIR, ignore_errors=True)
    (out / STATE_FILE).unlink(missing_ok=True)
