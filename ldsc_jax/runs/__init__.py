"""The run library: one training run's life, what `python -m experiments.train` and `inspect`
call (a sweep's runs too: `ldsc_jax.sweeps`).

    from ldsc_jax.runs import RunSpec, run, load
    summary = run(ExperimentConfig(map="key_room"), RunSpec(seeds=4, episodes=100), Path("runs/kr"))
    trainer, state, meta = load(Path("runs/kr"))

Modules: `spec` (RunSpec, BadInput), `validation` (user input checked before any compile), `loop`
(one run into a folder: chunks, logs, evaluations, checkpoints, resume), `evaluation`, `health`
(seeds frozen when they go non-finite), `restore` (a run's settings, checkpoints, transfer),
`lock` (one writer per folder), `logs` (JSONL logs that survive crashes), `loggers` (TensorBoard,
Weights & Biases), `report` (option tables, tree values, figures) and `progress` (training
success per seed in windows of episodes, from the episode log).
"""

from ldsc_jax.runs.evaluation import evaluate
from ldsc_jax.runs.loop import Interrupted, RunDied, RunWriteError, interrupted_line, is_fresh, run
from ldsc_jax.runs.restore import (check_checkpoint, check_init_from, init_from, load, load_run_config,
                                   load_trainer, restore_state, resume_settings)
from ldsc_jax.runs.loggers import RunLoggers, check_loggers
from ldsc_jax.runs.spec import EXIT_BAD_INPUT, LOGGERS, BadInput, RunSpec
from ldsc_jax.runs.validation import resolve_devices, validate_config

__all__ = ["BadInput", "EXIT_BAD_INPUT", "Interrupted", "LOGGERS", "RunDied", "RunLoggers", "RunSpec", "RunWriteError", "interrupted_line", "is_fresh", "check_checkpoint", "check_init_from", "check_loggers", "evaluate", "init_from",
           "load", "load_run_config", "load_trainer", "resolve_devices", "restore_state", "resume_settings", "run",
           "validate_config"]
