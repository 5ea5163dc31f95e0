"""Inspect a run's checkpoint: discovered options, the subgoal tree's learned values, progress.

    python -m experiments.inspect runs/sweep-quick/key_room/ldsc
    python -m experiments.inspect runs/pm/checkpoints --plot figures/

Accepts a run directory or its checkpoints/ folder. The config, the map layout and the
subgoal tree travel inside the checkpoint, so no other file is needed. `--plot DIR` writes
per seed the initiation and termination regions of every option over the map (the paper's
Figure 4) and a greedy evaluation trajectory coloured by the option in control (Figure 5).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np

from experiments.train import EXIT_BAD_INPUT, config_from_dict
from ldsc_jax.checkpoint import FormatError, check_format


def checkpoint_dir(path: Path) -> Path:
    if (path / "checkpoints").is_dir():
        return path / "checkpoints"
    return path


def load_trainer(path: Path, step: int | None = None):
    """(trainer, meta) of a checkpointed run, from its metadata alone (no state is read); the
    layout and tree files travel in the metadata, so a moved checkpoint still loads."""
    import dataclasses

    from ldsc_jax.checkpoint import Checkpoints
    from ldsc_jax.train import make_train

    ckpt = Checkpoints(checkpoint_dir(path))
    if ckpt.latest_step() is None:
        ckpt.close()
        raise FileNotFoundError(f"{path}: no checkpoint found (expected a run directory or its checkpoints/)")
    meta = ckpt.restore_meta(step)
    ckpt.close()
    check_format(meta.get("format"), str(checkpoint_dir(path)))
    config = config_from_dict(meta["config"])
    scratch = Path(tempfile.mkdtemp(prefix="ldsc_inspect_"))
    if meta.get("layout_text") and not _is_known_map(config.map):
        layout = scratch / f"{Path(config.map).stem}.toml"
        layout.write_text(meta["layout_text"])
        config = dataclasses.replace(config, map=str(layout))
    if meta.get("tree_json") and config.tree and not Path(config.tree).exists():
        tree = scratch / "tree.json"
        tree.write_text(meta["tree_json"])
        config = dataclasses.replace(config, tree=str(tree))
    return make_train(config, meta["run"]["seeds"], meta["run"]["chunk_steps"]), meta


def restore_state(trainer, path: Path, step: int | None = None):
    """(state, meta) of the run checkpointed at `path`, whose trainer is `trainer` (from
    `load_trainer`), onto this machine's devices."""
    from ldsc_jax.checkpoint import Checkpoints

    ckpt = Checkpoints(checkpoint_dir(path))
    state, meta = ckpt.restore(trainer.abstract_state(), step)
    ckpt.close()
    return state, meta


def load(path: Path, step: int | None = None):
    """(trainer, state, meta) restored from a checkpoint directory, onto this machine's devices."""
    trainer, _ = load_trainer(path, step)
    return (trainer, *restore_state(trainer, path, step))


def _is_known_map(name: str) -> bool:
    import envs_mjx
    return name in envs_mjx.names() or Path(name).exists()


def free_cells(spec, resolution: float = 0.5) -> np.ndarray:
    xmin, xmax, ymin, ymax = spec.extent
    xs = np.arange(xmin + resolution / 2, xmax, resolution)
    ys = np.arange(ymin + resolution / 2, ymax, resolution)
    pts = np.array([(x, y) for y in ys for x in xs if spec.is_free(x, y)], np.float32)
    return pts


def option_report(trainer, state, seed: int) -> list[dict]:
    """One row per option slot in use: subgoal, parent, coverage, executions, successes."""
    import jax
    import jax.numpy as jnp
    from ldsc_jax.classifiers import predict

    t = jax.tree.map(lambda x: np.asarray(x[seed]), state.options)
    names = trainer.env.subgoal_names
    pts = jnp.asarray(free_cells(trainer.env.spec))
    rows = []
    for g in range(t.trained.shape[0]):
        for o in range(t.trained.shape[1]):
            if not t.created[g, o]:
                continue
            clf = jax.tree.map(lambda x: x[g, o], t.classifier)
            coverage = 1.0 if o == 0 else float(np.mean(np.asarray(predict(clf, pts)))) if t.trained[g, o] else 0.0
            kind = "global" if o == 0 else "goal" if o == 1 else "chain"
            rows.append(dict(subgoal=names[g], slot=o, kind=kind,
                             parent=("-" if o <= 1 else f"{names[g]}/{o - 1}"),
                             status="trained" if t.trained[g, o] else f"gestating ({t.hits[g, o]} hits)",
                             coverage=coverage, executions=int(t.executions[g, o]), successes=int(t.successes[g, o]),
                             created_at=int(t.created_at[g, o])))
    return rows


def tree_values(trainer, state, seed: int) -> list[str]:
    """The subgoal tree with Q_phi of each child at a representative state of each node
    (per task when the tree has several)."""
    import jax
    import jax.numpy as jnp
    from ldsc_jax.learners import dqn

    tree, env, agent = trainer.tree, trainer.env, trainer.agent
    if tree is None:
        return [f"(method {trainer.config.method}: no subgoal tree; the only subgoal is the final goal)"]
    params = jax.tree.map(lambda x: x[seed], state.subgoal_dqn.params)
    names = env.subgoal_names
    lines = []
    for t, task in enumerate(tree.tasks):
        if len(tree.tasks) > 1:
            lines.append(f"  task {t}: {task.instruction}")
        nodes, edges = tree.task_graph(t)
        for n, node in enumerate(nodes):
            nxt = [e.subgoal for e in edges if e.parent == n]
            if not nxt:
                continue
            flags = np.array([name in node for name in names], np.float32)
            last = [o.pos for o in env.spec.objects if o.name in node]
            xy = last[-1] if last else env.spec.starts[0]
            obs = jnp.concatenate([jnp.array([xy[0], xy[1], 1.0, 0.0, 0.0, 0.0, 0.0]), jnp.asarray(flags)])
            q = np.asarray(dqn.q_values(params, agent.subgoal_input(obs, jnp.int32(t))))
            label = "{" + ", ".join(sorted(node)) + "}" if node else "{} (start)"
            vals = ", ".join(f"{c}: {q[names.index(c)]:.1f}" for c in nxt)
            lines.append(f"  {label} -> {vals}")
    return lines


def print_report(trainer, state, meta, out=None) -> None:
    out = out or sys.stdout
    seeds = meta["run"]["seeds"]
    print(f"run: method {trainer.config.method}, map {trainer.env.name}, {seeds} seeds, chunk {meta['chunk']}, "
          f"{int(np.asarray(state.env_steps)[0])} env steps per seed, training wall {meta.get('wall_s', 0):.0f} s",
          file=out)
    for seed in range(seeds):
        print(f"\nseed {seed}: {int(np.asarray(state.episodes)[seed])} episodes", file=out)
        if hasattr(state, "options"):
            print("  subgoal      slot kind    parent         status              coverage  execs  successes",
                  file=out)
            for r in option_report(trainer, state, seed):
                print(f"  {r['subgoal']:<12} {r['slot']:>4} {r['kind']:<7} {r['parent']:<14} {r['status']:<19} "
                      f"{r['coverage']:>7.0%} {r['executions']:>6} {r['successes']:>10}", file=out)
            print("  subgoal values Q_phi at each tree node:", file=out)
            for line in tree_values(trainer, state, seed):
                print("  " + line, file=out)


def plot(trainer, state, directory: Path) -> list[Path]:
    """Figure 4 (initiation/termination sets per option) and Figure 5 (trajectory by option)."""
    import jax
    import jax.numpy as jnp
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from envs_mjx.render import draw_map, draw_paths
    from ldsc_jax.classifiers import predict

    directory.mkdir(parents=True, exist_ok=True)
    spec, names = trainer.env.spec, trainer.env.subgoal_names
    pts = free_cells(spec, resolution=spec.cell_size / 4 if spec.cell_size >= 1 else spec.cell_size)
    written = []
    ev = trainer.evaluate(state)
    for seed in range(trainer.n_seeds):
        rows = [r for r in option_report(trainer, state, seed) if r["slot"] >= 1 and r["status"] == "trained"]
        if rows:
            fig, axes = plt.subplots(1, len(rows), figsize=(3.2 * len(rows), 3.4), squeeze=False)
            t = jax.tree.map(lambda x: x[seed], state.options)
            for ax, r in zip(axes[0], rows):
                g, o = names.index(r["subgoal"]), r["slot"]
                clf = jax.tree.map(lambda x: x[g, o], t.classifier)
                inside = np.asarray(predict(clf, jnp.asarray(pts)))
                if o >= 2:
                    parent = jax.tree.map(lambda x: x[g, o - 1], t.classifier)
                    term = np.asarray(predict(parent, jnp.asarray(pts)))
                else:
                    goal = np.array(spec.objects[g].pos)
                    term = np.linalg.norm(pts - goal, axis=1) <= spec.success_radius
                draw_map(ax, spec, show_labels=False)
                ax.scatter(*pts[inside & ~term].T, s=6, c="tab:orange", marker="s", alpha=0.6, label="initiation")
                ax.scatter(*pts[term].T, s=6, c="tab:green", marker="s", alpha=0.6, label="termination")
                ax.set_title(f"{r['subgoal']} option {o} ({r['kind']})", fontsize=9)
            axes[0][0].legend(fontsize=7, loc="lower right")
            fig.tight_layout()
            path = directory / f"options_seed{seed}.png"
            fig.savefig(path, dpi=110)
            plt.close(fig)
            written.append(path)
        steps = int(ev["steps"][seed])
        xy = ev["xy"][seed][:steps]
        key = ev["subgoal"][seed][:steps] * 100 + ev["option"][seed][:steps]
        colors = plt.get_cmap("tab10")(np.unique(key, return_inverse=True)[1] % 10)
        fig, ax = plt.subplots(figsize=(4.5, 4.5))
        draw_map(ax, spec)
        draw_paths(ax, [xy], [colors])
        for k in np.unique(key):
            ax.plot([], [], color=plt.get_cmap("tab10")(list(np.unique(key)).index(k) % 10),
                    label=f"{names[k // 100]} / option {k % 100}")
        ax.legend(fontsize=7, loc="lower right")
        ax.set_title(f"seed {seed}: greedy episode, {'success' if ev['success'][seed] else 'failure'} "
                     f"in {steps} steps", fontsize=9)
        path = directory / f"trajectory_seed{seed}.png"
        fig.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(fig)
        written.append(path)
    return written


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.inspect", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", help="a run directory or its checkpoints/ folder")
    p.add_argument("--step", type=int, default=None, help="checkpoint step (default: the latest)")
    p.add_argument("--plot", metavar="DIR", help="write the option and trajectory figures into DIR")
    p.add_argument("--json", metavar="FILE", help="also write the option table as JSON")
    args = p.parse_args(argv)
    path = Path(args.checkpoint)
    if not path.exists():
        print(f"error: {path}: no such directory", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        trainer, state, meta = load(path, args.step)
    except (FileNotFoundError, ValueError, KeyError) as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print_report(trainer, state, meta)
    if args.json and hasattr(state, "options"):
        Path(args.json).write_text(json.dumps({s: option_report(trainer, state, s) for s in range(trainer.n_seeds)},
                                              indent=2))
    if args.plot:
        for f in plot(trainer, state, Path(args.plot)):
            print(f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
