"""Top-down pictures of a map: walls, objects, start positions and optional trajectories.

    python -m envs_mjx.render point_maze --out point_maze.png
    python -m envs_mjx.render my_map.toml --out my_map.png --rollout 3
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

import numpy as np

from envs_mjx.layout import COLORS, LayoutError, MapSpec


def draw_map(ax, spec: MapSpec, show_starts: bool = True, show_labels: bool = True) -> None:
    """Draw walls, objects (with success radius) and start positions on a matplotlib axis."""
    from matplotlib.patches import Circle, Rectangle

    xmin, xmax, ymin, ymax = spec.extent
    ax.add_patch(Rectangle((xmin, ymin), xmax - xmin, ymax - ymin, color="#f4f1ea", zorder=0))
    for x, y, hx, hy in spec.walls:
        ax.add_patch(Rectangle((x - hx, y - hy), 2 * hx, 2 * hy, color="#6b5a4e", zorder=1))
    for obj in spec.objects:
        ax.add_patch(Circle(obj.pos, spec.success_radius, color=COLORS[obj.color], alpha=0.85, zorder=3))
        if show_labels:
            label = obj.name + (" (goal)" if obj.final else "")
            ax.annotate(label, obj.pos, xytext=(0, 9), textcoords="offset points", ha="center",
                        fontsize=8, zorder=5)
    if show_starts:
        starts = np.array(spec.starts)
        ax.scatter(starts[:, 0], starts[:, 1], marker="*", s=140, c="black", zorder=4, label="start")
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def draw_paths(ax, paths: Sequence[np.ndarray], colors: Sequence | None = None, **kwargs) -> None:
    """Draw xy trajectories (each [T, 2]); optional per-point colour arrays colour segments."""
    from matplotlib.collections import LineCollection

    for i, path in enumerate(paths):
        path = np.asarray(path)
        if colors is not None and np.ndim(colors[i]) > 0 and len(colors[i]) == len(path):
            segs = np.stack([path[:-1], path[1:]], axis=1)
            ax.add_collection(LineCollection(segs, colors=colors[i][1:], linewidths=2, zorder=6))
        else:
            ax.plot(path[:, 0], path[:, 1], lw=1.5, zorder=6, **kwargs)


def render_map(spec: MapSpec, out: str | Path, paths: Sequence[np.ndarray] = (), title: str | None = None) -> Path:
    """Write a PNG of the map (and trajectories) to `out`."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xmin, xmax, ymin, ymax = spec.extent
    scale = 6.0 / max(xmax - xmin, ymax - ymin)
    fig, ax = plt.subplots(figsize=(max(3.0, (xmax - xmin) * scale), max(3.0, (ymax - ymin) * scale) + 0.4))
    draw_map(ax, spec)
    draw_paths(ax, paths)
    ax.set_title(title or spec.name)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return out


def random_rollouts(env, n: int, steps: int, seed: int = 0) -> list[np.ndarray]:
    """xy paths of `n` episodes of smoothly varying random actions (a look at the physics)."""
    import jax
    import jax.numpy as jnp

    def one(key):
        k0, k1 = jax.random.split(key)
        state = env.reset(k0)

        def body(carry, k):
            s, a = carry
            a = jnp.clip(0.8 * a + 0.4 * jax.random.normal(k, (2,)), -1, 1).at[0].set(1.0)
            s = env.step(s, a)
            return (s, a), env.xy(s.obs)

        _, xy = jax.lax.scan(body, (state, jnp.zeros(2)), jax.random.split(k1, steps))
        return jnp.concatenate([env.xy(state.obs)[None], xy])

    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    return list(np.asarray(jax.jit(jax.vmap(one))(keys)))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m envs_mjx.render", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("map", help="a shipped map name or the path of a .toml layout file")
    parser.add_argument("--out", required=True, help="PNG file to write")
    parser.add_argument("--rollout", type=int, default=0, metavar="N",
                        help="also draw N random-action trajectories simulated with MJX")
    parser.add_argument("--steps", type=int, default=200, help="steps per random trajectory")
    args = parser.parse_args(argv)
    import envs_mjx

    try:
        spec = envs_mjx.load_spec(args.map)
    except LayoutError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    paths = random_rollouts(envs_mjx.PointMazeEnv(spec), args.rollout, args.steps) if args.rollout else []
    print(render_map(spec, args.out, paths))
    return 0


if __name__ == "__main__":
    sys.exit(main())
