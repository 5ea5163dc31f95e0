"""Train LDSC on one map with all seeds vmapped in one process; checkpoints and resumes.

    python -m experiments.train --map point_maze --seeds 8 --episodes 500 --out runs/pm
    python -m experiments.train --out runs/pm --resume          # continue an interrupted run
    python -m experiments.train --seeds 8 --devices 2 --out runs/pm2   # 4 seeds on each of 2 devices

Writes into --out: config.json, episodes.jsonl (one row per seed and episode),
evals.jsonl (greedy evaluations), summary.json, and checkpoints/ (orbax).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ldsc_jax.checkpoint import RUN_FORMAT, FormatError, check_format

EXIT_BAD_INPUT = 2


class BadInput(Exception):
    """A user error: printed as one line, exit code 2, before anything is written."""


def config_to_dict(config) -> dict[str, Any]:
    return dataclasses.asdict(config)


# Fields added after run format 2 began, with the values that reproduce the runs written before
# them (a saved config lacking a field resumes as it was trained).
LEGACY_VALUES = {"global_noise_every_step": False, "option_init_updates": 0}


def config_from_dict(data: dict[str, Any]):
    from ldsc_jax.agents.config import LDSCConfig
    from ldsc_jax.classifiers import ClassifierConfig
    from ldsc_jax.learners.ddpg import DDPGConfig
    from ldsc_jax.learners.dqn import DQNConfig

    from ldsc_jax.agents.option_critic import OptionCriticConfig
    nested = {"ddpg": DDPGConfig, "option_dqn": DQNConfig, "subgoal_dqn": DQNConfig, "classifier": ClassifierConfig,
              "option_critic": OptionCriticConfig}
    kwargs = dict(LEGACY_VALUES)
    for key, value in data.items():
        if key in nested:
            value = nested[key](**{k: tuple(v) if isinstance(v, list) else v for k, v in value.items()})
        kwargs[key] = value
    return LDSCConfig(**kwargs)


def apply_overrides(config, overrides: Sequence[str]):
    """`key=value` or `section.key=value` (e.g. `ddpg.actor_lr=3e-4`) applied to a frozen config."""
    for item in overrides:
        if "=" not in item:
            raise BadInput(f"--set {item!r}: expected KEY=VALUE, e.g. --set gestation=3")
        key, raw = item.split("=", 1)
        value = _json_or_text(raw)
        try:
            config = _replace_path(config, key.split("."), tuple(value) if isinstance(value, list) else value, item)
        except (TypeError, ValueError) as err:
            raise BadInput(f"--set {item!r}: {err}") from None
    return config


def _replace_path(obj, parts: list[str], value, item: str):
    names = {f.name for f in dataclasses.fields(obj)}
    if parts[0] not in names:
        raise BadInput(f"--set {item!r}: unknown field {parts[0]!r}; fields are {', '.join(sorted(names))}")
    if len(parts) > 1:
        child = getattr(obj, parts[0])
        if not dataclasses.is_dataclass(child):
            raise BadInput(f"--set {item!r}: {parts[0]!r} is not a config section")
        value = _replace_path(child, parts[1:], value, item)
    else:
        field = next(f for f in dataclasses.fields(obj) if f.name == parts[0])
        if value is None and "None" in str(field.type):
            return dataclasses.replace(obj, **{parts[0]: None})
        value = _coerce(getattr(obj, parts[0]), value, item)
    return dataclasses.replace(obj, **{parts[0]: value})


def _coerce(current, value, item: str):
    """`value` in the type of the field's default (`current`), or BadInput saying what is expected."""
    if current is None or dataclasses.is_dataclass(current):
        return value
    if isinstance(current, tuple):
        if isinstance(value, str):
            value = tuple(_json_or_text(v.strip()) for v in value.strip("()[]").split(",") if v.strip())
        if not isinstance(value, tuple) or not all(_same_kind(current[0] if current else v, v) for v in value):
            kind = type(current[0]).__name__ if current else "value"
            raise BadInput(f"--set {item!r}: expected a list of {kind}s, e.g. [{', '.join(map(str, current))}]")
        return value
    if not _same_kind(current, value):
        name = type(current).__name__
        raise BadInput(f"--set {item!r}: expected {'an' if name[0] in 'aeiou' else 'a'} {name}, e.g. {current!r}")
    return float(value) if isinstance(current, float) else value


def _json_or_text(text: str):
    """`text` decoded as JSON (a number, list, true, null...), or the text itself."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _same_kind(current, value) -> bool:
    if isinstance(current, bool) or isinstance(value, bool):
        return isinstance(current, bool) and isinstance(value, bool)
    if isinstance(current, float):
        return isinstance(value, (int, float))
    return isinstance(value, type(current))


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """What one training run does besides the agent's config."""

    seeds: int = 4
    episodes: int = 50            # stop once every seed has finished this many episodes
    max_steps: int = 2_000_000    # ... or after this many env steps per seed
    chunk_steps: int = 1000
    eval_every: int = 10          # chunks between greedy evaluations
    eval_episodes: int = 5        # greedy episodes per seed in each evaluation
    checkpoint_every: int = 5     # chunks between checkpoints
    base_seed: int = 0
    init_from: str | None = None  # a previous run (or its checkpoints/) whose options this run starts with


def run(config, spec: RunSpec, out: Path, resume: bool = False, progress: bool = True,
        stop_after_chunks: int | None = None, desc: str | None = None,
        devices: int | None = None) -> dict[str, Any]:
    """Train (or resume) one run into `out`; returns the summary. `devices`: how many
    devices share the seeds (None: all; not part of the run, so a run resumes on any
    count). `stop_after_chunks` simulates an interruption (for tests)."""
    import jax
    from ldsc_jax.checkpoint import Checkpoints
    from ldsc_jax.sharding import to_host
    from ldsc_jax.train import make_train

    config = with_schedule_budget(config, spec)
    trainer = make_train(config, spec.seeds, spec.chunk_steps, devices=devices)
    resuming = resume and _has_checkpoint(out / "checkpoints")
    transferring = bool(spec.init_from) and not resuming
    if transferring:       # before any compile or write: a checkpoint that does not fit changes nothing
        old_trainer = check_init_from(trainer, Path(spec.init_from))
    transfer = None
    out.mkdir(parents=True, exist_ok=True)
    ckpt = Checkpoints(out / "checkpoints")
    chunk, wall = 0, 0.0
    if resuming:
        try:
            check_format(ckpt.restore_meta().get("format"), str(out / "checkpoints"))
        except FormatError as err:
            ckpt.close()
            raise BadInput(str(err)) from None
        # Onto this trainer's devices, whatever the count the checkpoint was saved from.
        state, meta = ckpt.restore(trainer.abstract_state())
        chunk, wall = meta["chunk"], meta["wall_s"]
        _truncate_jsonl(out / "episodes.jsonl", chunk)
        _truncate_jsonl(out / "evals.jsonl", chunk)
    else:
        state = trainer.init(jax.random.PRNGKey(spec.base_seed))
        if transferring:
            state, transfer = init_from(trainer, state, Path(spec.init_from), old_trainer)
        if _primary():
            (out / "config.json").write_text(json.dumps({"format": RUN_FORMAT, "config": config_to_dict(config),
                                                         "run": dataclasses.asdict(spec)}, indent=2))
            if transfer is not None:
                (out / "transfer.json").write_text(json.dumps(dict(init_from=spec.init_from, **transfer), indent=2))
    bar = _progress(progress, spec.episodes, desc or trainer.env.name)
    eval_key = jax.random.PRNGKey(10_000 + spec.base_seed)
    done_chunks = 0
    while True:
        episodes, env_steps = to_host((state.episodes, state.env_steps))
        steps = int(env_steps[0])
        if episodes.min() >= spec.episodes or steps >= spec.max_steps:
            break
        if stop_after_chunks is not None and done_chunks >= stop_after_chunks:
            ckpt.close()
            return {"interrupted": True, "chunk": chunk}
        t0 = time.perf_counter()
        state, log = trainer.train_chunk(state)
        jax.block_until_ready(state.env_steps)
        dt = time.perf_counter() - t0
        wall += dt
        chunk += 1
        done_chunks += 1
        rows = log.rows()
        for r in rows:
            r["chunk"] = chunk
        _append_jsonl(out / "episodes.jsonl", rows)
        if chunk % spec.eval_every == 0:
            ev = evaluate(trainer, state, jax.random.fold_in(eval_key, chunk), spec.eval_episodes)
            _append_jsonl(out / "evals.jsonl", [dict(chunk=chunk, env_steps=steps + spec.chunk_steps,
                                                     episodes=to_host(state.episodes).tolist(), **ev)])
        if chunk % spec.checkpoint_every == 0:
            ckpt.save(chunk, state, _meta(config, spec, chunk, wall))
        episodes, env_steps = to_host((state.episodes, state.env_steps))
        if bar is None and (chunk % 10 == 0 or chunk == 1):
            recent = [r["success"] for r in rows]
            print(f"{desc + ': ' if desc else ''}chunk {chunk} steps/seed {int(env_steps[0])} episodes(min) "
                  f"{int(episodes.min())} success(chunk) {np.mean(recent) if recent else float('nan'):.2f} "
                  f"chunk_s {dt:.2f} env_steps/s {spec.seeds * spec.chunk_steps / dt:,.0f}", flush=True)
        if bar is not None:
            recent = [r["success"] for r in rows]
            bar.update(int(episodes.min()) - bar.n)
            bar.set_postfix(success=f"{np.mean(recent):.2f}" if recent else "-",
                            steps_s=f"{spec.seeds * spec.chunk_steps / dt:,.0f}")
    if bar is not None:
        bar.close()
    final = evaluate(trainer, state, jax.random.fold_in(eval_key, 0), spec.eval_episodes)
    if chunk not in ckpt.all_steps():
        ckpt.save(chunk, state, _meta(config, spec, chunk, wall))
    ckpt.close()
    episodes, env_steps = to_host((state.episodes, state.env_steps))
    summary = dict(map=trainer.env.name, method=config.method, seeds=spec.seeds, devices=trainer.devices,
                   chunks=chunk, env_steps_per_seed=int(env_steps[0]), episodes_per_seed=episodes.tolist(),
                   train_wall_s=wall, final_eval=final)
    if hasattr(state, "options"):
        summary["options_in_use"] = to_host(state.options.trained[:, :, 1:].sum((1, 2))).tolist()
    if _primary():
        (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def with_schedule_budget(config, spec: RunSpec):
    """`config` with its exploration schedules stretched to the run's step budget (episodes x
    the time limit, at most max_steps), unless it names `schedule_steps` itself."""
    if config.schedule_steps is not None or config.method == "option_critic":
        return config
    import envs_mjx
    time_limit = envs_mjx.make(config.map, time_limit=config.time_limit).time_limit
    return dataclasses.replace(config, schedule_steps=min(spec.episodes * time_limit, spec.max_steps))


def check_init_from(trainer, path: Path):
    """The trainer of the run checkpointed at `path` (no state is read), or BadInput unless
    its options fit `trainer`'s run."""
    from experiments.inspect import load_trainer
    from ldsc_jax.transfer import TransferError, check_transfer
    try:
        old_trainer = load_trainer(path)[0]
        check_transfer(trainer, old_trainer)
    except (TransferError, FileNotFoundError) as err:
        raise BadInput(f"--init-from {path}: {err}") from None
    return old_trainer


def init_from(trainer, state, path: Path, old_trainer=None):
    """`state` with the options of the run checkpointed at `path` (see ldsc_jax.transfer);
    `old_trainer`: what `check_init_from` returned for it, if already called."""
    from experiments.inspect import restore_state
    from ldsc_jax.transfer import graft_options
    old_trainer = old_trainer or check_init_from(trainer, path)
    old_state, _ = restore_state(old_trainer, path)
    return graft_options(trainer, state, old_trainer, old_state)


def evaluate(trainer, state, key, n_episodes: int) -> dict[str, Any]:
    """Greedy evaluation, `n_episodes` episodes of every task per seed in one compiled program:
    per seed the success rate, mean steps (failures at the time limit) and return; with several
    tasks also `by_task`, the same per task (overall = task mean)."""
    ev = trainer.evaluate_many(state, key, n_episodes)          # [seeds, tasks, episodes]
    per_task = dict(success_rate=ev["success"].mean(-1), steps=ev["steps"].mean(-1),
                    episode_return=ev["episode_return"].mean(-1))
    out = {k: v.mean(-1).tolist() for k, v in per_task.items()}
    out["eval_episodes"] = n_episodes
    if trainer.n_tasks > 1:
        out["by_task"] = [dict(task=i, instruction=name, **{k: v[:, i].tolist() for k, v in per_task.items()})
                          for i, name in enumerate(trainer.task_names)]
    return out


def _meta(config, spec, chunk, wall) -> dict[str, Any]:
    """Checkpoint metadata: the config, progress, and the map and tree files themselves, so a
    checkpoint can be inspected or resumed on a machine that lacks them."""
    import envs_mjx
    from ldsc_jax.tree import resolve_tree_path
    tree = resolve_tree_path(config.tree, Path(config.map).stem) if config.method == "ldsc" else None
    return dict(format=RUN_FORMAT, config=config_to_dict(config), run=dataclasses.asdict(spec), chunk=chunk, wall_s=wall,
                layout_text=envs_mjx.map_path(config.map).read_text(),
                tree_json=Path(tree).read_text() if tree else None)


def _primary() -> bool:
    """Whether this process writes the logs (all of them do under jax.distributed, which
    would duplicate rows; orbax coordinates the checkpoint writes itself)."""
    import jax
    return jax.process_index() == 0


def _append_jsonl(path: Path, rows: list[dict]) -> None:
    if not _primary():
        return
    with path.open("a") as f:
        for r in rows:
            f.write(json.dumps(r) + "\n")


def _truncate_jsonl(path: Path, chunk: int) -> None:
    """Drop rows written after checkpoint `chunk`: resuming regenerates them identically."""
    if not path.exists() or not _primary():
        return
    keep = [ln for ln in path.read_text().splitlines() if ln and json.loads(ln)["chunk"] <= chunk]
    tmp = path.with_suffix(".tmp")
    tmp.write_text("".join(ln + "\n" for ln in keep))
    tmp.replace(path)


def _progress(enabled: bool, total: int, name: str):
    if not enabled:
        return None
    from tqdm import tqdm
    return tqdm(total=total, desc=name, unit="ep", dynamic_ncols=True)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--method", default="ldsc", help="ldsc, dsc, ddpg or option_critic (default ldsc)")
    p.add_argument("--map", default="point_maze", help="map name or layout file (default point_maze)")
    p.add_argument("--tree", default=None, help="subgoal-tree JSON (default: the map's shipped tree)")
    p.add_argument("--seeds", type=int, default=4, help="seeds, vmapped in one process (default 4)")
    p.add_argument("--episodes", type=int, default=50, help="episodes per seed (default 50)")
    p.add_argument("--max-steps", type=int, default=2_000_000, help="env steps per seed at most")
    p.add_argument("--chunk-steps", type=int, default=1000, help="env steps per compiled chunk (default 1000)")
    p.add_argument("--eval-every", type=int, default=10, help="chunks between greedy evaluations")
    p.add_argument("--eval-episodes", type=int, default=5, help="greedy episodes per seed per evaluation")
    p.add_argument("--checkpoint-every", type=int, default=5, help="chunks between checkpoints")
    p.add_argument("--seed", type=int, default=0, help="base random seed")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override an LDSCConfig field, e.g. --set gestation=3 --set ddpg.actor_lr=3e-4")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--resume", action="store_true", help="continue from the last checkpoint in --out")
    p.add_argument("--init-from", metavar="RUN", help="start with the options (learners, classifiers, values) "
                   "of a previous run's checkpoint (its --out directory)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_device_args(p)
    args = p.parse_args(argv)
    out = Path(args.out)
    try:
        devices = device_args(args)
        if args.resume:
            if not (out / "config.json").exists():
                raise BadInput(f"{out}: nothing to resume (no config.json); start a run without --resume")
            config, spec = load_run_config(out)
        else:
            if out.exists() and any(out.iterdir()):
                raise BadInput(f"{out}: the output directory is not empty; pass --resume to continue "
                               "that run or choose another --out")
            from ldsc_jax.agents.config import LDSCConfig
            config = apply_overrides(LDSCConfig(method=args.method, map=args.map, tree=args.tree), args.set)
            spec = RunSpec(seeds=args.seeds, episodes=args.episodes, max_steps=args.max_steps,
                           chunk_steps=args.chunk_steps, eval_every=args.eval_every,
                           eval_episodes=args.eval_episodes, checkpoint_every=args.checkpoint_every,
                           base_seed=args.seed, init_from=args.init_from)
            if min(spec.seeds, spec.episodes, spec.chunk_steps, spec.eval_every, spec.checkpoint_every,
                   spec.eval_episodes) < 1:
                raise BadInput("--seeds, --episodes, --chunk-steps, --eval-every, --eval-episodes and "
                               "--checkpoint-every must be positive")
            validate_config(config)
            if spec.init_from:
                check_checkpoint(Path(spec.init_from), "--init-from")
    except (BadInput, ValueError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        summary = run(config, spec, out, resume=args.resume, progress=not args.no_progress, devices=devices)
    except BadInput as err:   # --init-from a run whose options do not fit: raised before any write
        print(f"error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(json.dumps({k: summary[k] for k in ("map", "seeds", "devices", "env_steps_per_seed", "train_wall_s",
                                              "final_eval")}))
    return 0


def load_run_config(out: Path):
    """(config, spec) of the run in `out` from its config.json, or BadInput (unreadable, another
    format, unknown fields)."""
    try:
        saved = json.loads((out / "config.json").read_text())
        check_format(saved.get("format"), str(out / "config.json"))
        return config_from_dict(saved["config"]), RunSpec(**saved["run"])
    except FormatError as err:
        raise BadInput(str(err)) from None
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
        raise BadInput(f"{out / 'config.json'}: cannot read the run's settings ({err}); "
                       "start a new run in another --out") from None


def check_checkpoint(path: Path, flag: str) -> None:
    """A run directory (or checkpoints/ folder) holding at least one checkpoint, or BadInput."""
    if not _has_checkpoint(path / "checkpoints" if (path / "checkpoints").is_dir() else path):
        raise BadInput(f"{flag} {path}: no checkpoint found; give the --out directory of a finished or "
                       "interrupted run (it holds checkpoints/)")


def add_device_args(p: argparse.ArgumentParser) -> None:
    """--devices and --distributed, shared by train, sweep and bench train."""
    p.add_argument("--devices", default=None, metavar="N",
                   help="devices that share the seeds (default: every visible device; fewer if N does "
                        "not divide the seed count)")
    p.add_argument("--distributed", action="store_true",
                   help="multi-host: call jax.distributed.initialize() first (run the same command on "
                        "every host; --devices then counts the devices of all hosts)")


def device_args(args) -> int | None:
    """Start jax.distributed if asked (before anything touches a device), then check --devices
    (None: all). BadInput for a count that is not a positive integer or exceeds the devices."""
    import jax
    if args.distributed:
        jax.distributed.initialize()
    if args.devices is None:
        return None
    from ldsc_jax.sharding import available_devices
    try:
        n = int(args.devices)
    except ValueError:
        raise BadInput(f"--devices {args.devices!r}: expected a positive integer (a device count)") from None
    available = available_devices()
    if not 1 <= n <= available:
        raise BadInput(f"--devices {n}: must be between 1 and the {available} visible "
                       f"{jax.devices()[0].platform} device{'s' if available > 1 else ''}")
    return n


def _has_checkpoint(directory: Path) -> bool:
    """Whether `directory` holds a finished orbax checkpoint step (a folder named by its number)."""
    return directory.is_dir() and any(p.name.isdigit() for p in directory.iterdir())


def validate_config(config) -> None:
    """Load the map (and LDSC's tree) now, so bad input fails before any compile or write."""
    import envs_mjx
    from ldsc_jax.agents.ldsc import load_env_tree
    env = envs_mjx.make(config.map, time_limit=config.time_limit)
    if config.method == "ldsc":
        load_env_tree(env, config.tree)


if __name__ == "__main__":
    sys.exit(main())
