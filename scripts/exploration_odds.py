"""How often undirected exploration reaches each subgoal of a map: the odds a method without a
plan starts from.

Each episode runs a freshly initialised DDPG actor (its own random weights, as a learner's
global option starts) with the Ornstein-Uhlenbeck exploration noise of the default config,
for the map's time limit, and records which subgoal flags got set (a flag needs its
prerequisites, so `door` on a lock-and-key map means key, then door). Used to choose the quick
sweep's map (docs/RESULTS.md, "The quick sweep").

    python scripts/exploration_odds.py key_room far_key
    python scripts/exploration_odds.py far_key --start 11,4     # from the key: the second leg alone
    python scripts/exploration_odds.py point_maze --start 8,0 --achieved key,remote   # Point Maze's door leg
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

import envs_mjx
from ldsc_jax.learners import ddpg


def reach_rates(env: envs_mjx.PointMazeEnv, episodes: int, config: ddpg.DDPGConfig, seed: int = 0,
                achieved: np.ndarray | None = None) -> np.ndarray:
    """[n_subgoals] fraction of episodes in which each subgoal flag was set; `achieved`: flags
    set from the start (a later leg of a plan on its own)."""
    preset = jnp.zeros(env.n_subgoals, bool) if achieved is None else jnp.asarray(achieved, bool)

    def episode(key):
        k_init, k_reset, k_run = jax.random.split(key, 3)
        learner = ddpg.init(k_init, config, env.observation_size, env.action_size)
        state = env.reset(k_reset)
        flags = state.achieved | preset
        state = state.replace(achieved=flags, obs=env.observe(state.data, flags))

        def step(carry, k):
            state, learner = carry
            action, learner = ddpg.act(learner, config, state.obs, k, True, 0.0)
            after = env.step(state, action)
            state = jax.tree.map(lambda new, old: jnp.where(state.done, old, new), after, state)
            return (state, learner), None

        (state, _), _ = jax.lax.scan(step, (state, learner), jax.random.split(k_run, env.time_limit))
        return state.achieved

    achieved = jax.jit(jax.vmap(episode))(jax.random.split(jax.random.PRNGKey(seed), episodes))
    return np.asarray(achieved).mean(axis=0)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("maps", nargs="+", help="map names or layout files")
    parser.add_argument("--episodes", type=int, default=512, help="episodes per map (default 512)")
    parser.add_argument("--start", help="X,Y: start every episode here instead of the map's start cells")
    parser.add_argument("--achieved", help="comma-separated subgoals achieved from the start")
    parser.add_argument("--hidden", default="64,64", help="actor widths (default 64,64, the quick sweep's)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    config = ddpg.DDPGConfig(hidden=tuple(int(h) for h in args.hidden.split(",")))
    for name in args.maps:
        env = envs_mjx.make(name)
        if args.start:
            start = np.array([[float(v) for v in args.start.split(",")]], np.float32)
            env = env.bind(env.params.replace(starts=start, n_starts=np.int32(1)))
        achieved = None
        if args.achieved:
            unknown = set(args.achieved.split(",")) - set(env.subgoal_names)
            if unknown:
                parser.error(f"--achieved: {env.name} has no subgoal {', '.join(sorted(unknown))} "
                             f"(its subgoals: {', '.join(env.subgoal_names)})")
            achieved = np.isin(env.subgoal_names, args.achieved.split(","))
        rates = reach_rates(env, args.episodes, config, args.seed, achieved)
        print(f"{env.name} (time limit {env.time_limit}, {args.episodes} episodes): "
              + ", ".join(f"{n} {100 * r:.1f}%" for n, r in zip(env.subgoal_names, rates)))


if __name__ == "__main__":
    main()
