"""Reports of a trained run: the option table, the subgoal tree's learned values, and the
paper's Figures 4 (option regions) and 5 (a greedy trajectory coloured by option)."""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ldsc_jax.agents.methods import get_method
from ldsc_jax.classifiers import predict
from ldsc_jax.learners import dqn


def free_cells(spec, resolution: float = 0.5) -> np.ndarray:
    xmin, xmax, ymin, ymax = spec.extent
    xs = np.arange(xmin + resolution / 2, xmax, resolution)
    ys = np.arange(ymin + resolution / 2, ymax, resolution)
    pts = np.array([(x, y) for y in ys for x in xs if spec.is_free(x, y)], np.float32)
    return pts


def option_report(trainer, state, seed: int) -> list[dict]:
    """One row per option slot in use: subgoal, parent, coverage, executions, successes."""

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
            obs = env.observation_at(jnp.asarray(xy), jnp.asarray(flags))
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
        if get_method(trainer.config.method).ldsc_agent:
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
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from envs_mjx.render import draw_map, draw_paths

    directory.mkdir(parents=True, exist_ok=True)
    spec, names = trainer.env.spec, trainer.env.subgoal_names
    pts = free_cells(spec, resolution=spec.cell_size / 4 if spec.cell_size >= 1 else spec.cell_size)
    written = []
    ev = trainer.evaluate(state)
    for seed in range(trainer.n_seeds):
        rows = [r for r in option_report(trainer, state, seed) if r["slot"] >= 1 and r["status"] == "trained"] \
            if get_method(trainer.config.method).ldsc_agent else []
        if not rows:
            print(f"seed {seed}: no options figure (no learned option of this seed is trained yet)")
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
