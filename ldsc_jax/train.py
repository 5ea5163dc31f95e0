"""Training: all seeds vmapped, one compiled `lax.scan` per chunk, structural work between chunks.

    trainer = make_train(ExperimentConfig(map="point_maze"), n_seeds=8)
    state = trainer.init(jax.random.PRNGKey(0))
    state, episodes = trainer.train_chunk(state)        # all seeds advance chunk_steps env steps
    report = trainer.evaluate(state)                    # greedy, noise-free, per seed

The seed axis is split over `devices` devices (default: all, see `ldsc_jax.sharding`):
each device runs the same per-seed program on its seeds, and the state stays sharded
between calls. The device count changes the results only by float rounding (README,
"Several GPUs").
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import json
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P

import envs_mjx
from ldsc_jax.agents.config import ExperimentConfig, config_to_dict
from ldsc_jax.agents.ldsc import LDSC, GridPadding, LDSCState, Problem, load_env_tree
from ldsc_jax.agents.methods import get_method
from ldsc_jax.agents.option_critic import OptionCritic
from ldsc_jax.agents.types import Agent, StepInfo
from ldsc_jax.learners.common import select
from ldsc_jax.sharding import AXIS, abstract, devices_for, per_device, seed_mesh, seed_sharding, to_host
from ldsc_jax.tree import resolve_tree_path

# Trainers built in this process with the same settings share their programs (`Trainer._setup`):
# a second one of a run (a resume, an inspection, a test) then traces nothing. The newest
# PROGRAM_CACHE_SIZE settings are kept.
PROGRAM_CACHE_SIZE = 8
_PROGRAMS: "collections.OrderedDict[tuple, dict]" = collections.OrderedDict()
_PROGRAM_FIELDS = ("mesh", "sharding", "_init", "_chunk", "_chunk_some", "_structural", "_fill", "_evaluate",
                   "_nonfinite", "_put_seed", "_evaluate_many")


@dataclasses.dataclass
class EpisodeLog:
    """Finished episodes of one chunk, one row per (seed, episode)."""

    seed: np.ndarray
    episode: np.ndarray
    env_steps: np.ndarray      # the seed's total env steps when the episode ended
    episode_return: np.ndarray
    success: np.ndarray
    episode_steps: np.ndarray
    subgoals_reached: np.ndarray
    options_in_use: np.ndarray
    option_executions: np.ndarray
    task: np.ndarray           # index of the episode's task in the tree file (0 with one task)

    def rows(self) -> list[dict[str, Any]]:
        fields = [f.name for f in dataclasses.fields(self)]
        return [{f: getattr(self, f)[i].item() for f in fields} for i in range(len(self.seed))]


def nonfinite_parameters(state: Any) -> jax.Array:
    """Whether any learned parameter of one seed's state (every leaf under a `*params*` field:
    online and target networks of every learner) is NaN or infinite."""
    bad = [~jnp.all(jnp.isfinite(leaf)) for path, leaf in jax.tree_util.tree_flatten_with_path(state)[0]
           if jnp.issubdtype(leaf.dtype, jnp.floating) and "params" in jax.tree_util.keystr(path)]
    return jnp.any(jnp.stack(bad)) if bad else jnp.bool_(False)


class Trainer:
    """The compiled programs of one (config, n_seeds, devices): `init`, `train_chunk`, `evaluate`.

    `devices`: how many devices share the seeds (None: every device; fewer when that count
    does not divide n_seeds, see `sharding.devices_for`)."""

    def __init__(self, config: ExperimentConfig, n_seeds: int, chunk_steps: int = 1000, devices: int | None = None,
                 padding: GridPadding | None = None):
        env = envs_mjx.make(config.map, time_limit=config.time_limit, physics=config.physics, padding=padding and padding.env)
        tree = load_env_tree(env, config.tree) if get_method(config.method).uses_tree else None
        agent = build_agent(config, env, tree, padding)
        self.padding = padding
        self._setup(config, env, tree, agent, [agent.problem] * n_seeds, np.arange(n_seeds), chunk_steps, devices,
                    programs_key(type(self), [(config, env)], n_seeds, chunk_steps, devices, padding))

    def _setup(self, config: ExperimentConfig, env, tree, agent: Agent, problems: list, seeds: np.ndarray,
               chunk_steps: int, devices: int | None, key: tuple) -> None:
        """The programs of `agent` run on one element per (problem, seed number) pair; `key`
        (`programs_key`) names what they compute, so that trainers of one key share them."""
        self.config, self.n_seeds, self.chunk_steps = config, len(problems), chunk_steps
        self.devices = devices_for(self.n_seeds, devices)
        self.method = get_method(config.method)
        self.env, self.tree, self.agent = env, tree, agent
        self.compile_s = 0.0            # seconds spent compiling training programs (see `compile`)
        # The programs depend only on `key` (the problems and seed numbers are their arguments):
        # a trainer of a key seen before takes that one's, already traced and compiled.
        if key in _PROGRAMS:
            _PROGRAMS.move_to_end(key)
            for name, program in _PROGRAMS[key].items():
                setattr(self, name, program)
        else:
            self._build_programs()
            _PROGRAMS[key] = {name: getattr(self, name) for name in _PROGRAM_FIELDS}
            while len(_PROGRAMS) > PROGRAM_CACHE_SIZE:
                _PROGRAMS.popitem(last=False)
        # What each element solves (`agent.bind`) and its seed number, laid out like the state.
        self.problems = jax.device_put(jax.tree.map(lambda *xs: jnp.stack(xs), *problems), self.sharding)
        self.seed_numbers = jax.device_put(jnp.asarray(seeds, jnp.int32), self.sharding)
        # [seeds] each element's episode length (a failed evaluation episode counts as this).
        self.time_limits = np.array([int((p.env if isinstance(p, Problem) else p).time_limit) for p in problems])

    def _build_programs(self) -> None:
        """The device mesh, the state's sharding and the (lazily compiled) programs."""
        self.mesh = seed_mesh(self.devices)
        self.sharding = seed_sharding(self.mesh)          # of every state leaf: seeds first
        # Each device runs the vmapped per-seed program on its own seeds (see sharding.py).
        seeds, steps_seeds, mesh = P(AXIS), P(None, AXIS), self.mesh   # state / chunk infos [T, seeds]
        self._init = per_device(self._init_impl, mesh, (P(), seeds, seeds), seeds)
        self._chunk = per_device(self._train_chunk, mesh, (seeds, seeds), (seeds, steps_seeds), donate_argnums=0)
        self._chunk_some = per_device(self._train_chunk_some, mesh, (seeds, seeds, seeds), (seeds, steps_seeds),
                                      donate_argnums=0)
        self._structural = per_device(self._structural_impl, mesh, (seeds, seeds), seeds, donate_argnums=0)
        self._fill = per_device(self._fill_one_seed, mesh, (seeds, seeds), seeds, donate_argnums=0) \
            if hasattr(self.agent, "fill_option_data") else None
        self._evaluate = per_device(self._evaluate_impl, mesh, (seeds, seeds, P(), P()), seeds)
        self._nonfinite = per_device(jax.vmap(nonfinite_parameters), mesh, seeds, seeds)
        self._put_seed = jax.jit(lambda state, s, one: jax.tree.map(lambda x, y: x.at[s].set(y), state, one),
                                 donate_argnums=0)
        self._evaluate_many: dict[int, Any] = {}

    def init(self, key: jax.Array, first_seed: int = 0) -> LDSCState:
        """Independent initial states, element i keyed by `fold_in(key, its seed number)` (seeds
        first_seed.. of a run), so a seed starts the same whether it runs alone or in a batch,
        on any number of devices."""
        return self._init(key, self.seed_numbers + jnp.int32(first_seed), self.problems)

    def _init_impl(self, key: jax.Array, seeds: jax.Array, problems) -> LDSCState:
        return jax.vmap(lambda i, p: self.agent.bind(p).init(jax.random.fold_in(key, i)))(seeds, problems)

    def abstract_state(self) -> LDSCState:
        """Shapes, dtypes and this trainer's shardings of the state, without computing it
        (what `Checkpoints.restore` needs to place a checkpoint on these devices)."""
        return abstract(jax.eval_shape(self.init, jax.random.PRNGKey(0)), self.sharding)

    def shard(self, state: LDSCState) -> LDSCState:
        """`state` on this trainer's devices (a no-op for a state that is already there)."""
        return jax.device_put(state, self.sharding)

    def compile(self) -> float:
        """Compile the chunk program now instead of at its first call; returns the seconds it
        took. The structural programs compile at their first use (many runs never need them);
        `compile_s` adds up every compile of this trainer, which a run reports apart from its
        training time."""
        self._chunk = self._compiled(self._chunk, self.abstract_state(), self.problems)
        return self.compile_s

    def _compiled(self, program, *args):
        """`program` compiled ahead of time for the shapes of `args` (the time goes to `compile_s`)."""
        if not hasattr(program, "lower"):
            return program                     # compiled already
        t0 = time.perf_counter()
        compiled = program.lower(*args).compile()
        self.compile_s += time.perf_counter() - t0
        return compiled

    def _train_chunk(self, state: LDSCState, problems) -> tuple[LDSCState, StepInfo]:
        step = jax.vmap(lambda s, p: self.agent.bind(p).step(s, learn=True, explore=True))
        return jax.lax.scan(lambda s, _: step(s, problems), state, None, length=self.chunk_steps)

    def _train_chunk_some(self, state: LDSCState, problems, active) -> tuple[LDSCState, StepInfo]:
        """The chunk, after which the seeds that are not `active` are as they were before it."""
        new, info = self._train_chunk(state, problems)
        return select(active, new, state), info

    def _structural_impl(self, state: LDSCState, problems) -> LDSCState:
        return jax.vmap(lambda s, p: self.agent.bind(p).structural_update(s))(state, problems)

    def train_chunk(self, state: LDSCState, active: np.ndarray | None = None) -> tuple[LDSCState, EpisodeLog]:
        """Advance every seed `chunk_steps` env steps, then do any pending structural work.
        `active` [seeds] bool: only those seeds advance, the others stay as they were (their
        episodes still appear in the log; a grid's finished cells)."""
        state = self.shard(state)
        start_steps, start_episodes = to_host((state.env_steps, state.episodes))
        if active is None:
            state, info = self._chunk(state, self.problems)
        else:
            self._chunk_some = self._compiled(self._chunk_some, state, self.problems, self.shard(jnp.asarray(active)))
            state, info = self._chunk_some(state, self.problems, self.shard(jnp.asarray(active)))
        return self.structural(state), self._episodes(info, start_steps, start_episodes)

    def _fill_one_seed(self, state: LDSCState, problems) -> LDSCState:
        """One new option's data and first steps, for the first seed of this device that has one
        pending; the other seeds are untouched and cost nothing (the work is not vmapped over
        seeds, so a call costs one seed's work whatever the batch)."""
        pending = jax.vmap(self.agent.pending_fill)(state)
        s = jnp.argmax(pending)

        def fill(state):
            agent = self.agent.bind(jax.tree.map(lambda x: x[s], problems))
            one = agent.fill_option_data(jax.tree.map(lambda x: x[s], state))
            return jax.tree.map(lambda x, y: x.at[s].set(y), state, one)
        return jax.lax.cond(pending.any(), fill, lambda state: state, state)

    def structural(self, state: LDSCState) -> LDSCState:
        """The rare structural work between chunks: classifier fits and new options (when some
        seed asked for them), then the data of each new option, one option per call."""
        if bool(jnp.any(self.agent.pending_structural(state))):
            self._structural = self._compiled(self._structural, state, self.problems)
            state = self._structural(state, self.problems)
        while self._fill is not None and bool(jnp.any(self.agent.pending_fill(state))):
            self._fill = self._compiled(self._fill, state, self.problems)
            state = self._fill(state, self.problems)
        return state

    def nonfinite_seeds(self, state: LDSCState) -> np.ndarray:
        """[seeds] bool: which seeds have a NaN or infinite learned parameter (one host sync)."""
        self._nonfinite = self._compiled(self._nonfinite, state)
        return np.asarray(to_host(self._nonfinite(state)))

    def put_seed(self, state: LDSCState, seed: int, one: LDSCState) -> LDSCState:
        """`state` (donated) with seed `seed` replaced by the one-seed state `one`."""
        seed = jnp.int32(seed)
        self._put_seed = self._compiled(self._put_seed, state, seed, one)
        return self._put_seed(state, seed, one)

    def _episodes(self, info: StepInfo, start_steps, start_episodes) -> EpisodeLog:
        info = to_host(info)
        t, s = np.nonzero(info.episode_done)            # [T, seeds] -> rows
        order = np.lexsort((t, s))
        t, s = t[order], s[order]
        ep_index = np.zeros_like(s)
        for seed in np.unique(s):
            sel = s == seed
            ep_index[sel] = start_episodes[seed] + np.arange(sel.sum())
        pick = lambda x: np.asarray(x)[t, s]
        return EpisodeLog(seed=s, episode=ep_index, env_steps=start_steps[s] + t + 1,
                          episode_return=pick(info.episode_return), success=pick(info.success),
                          episode_steps=pick(info.episode_steps), subgoals_reached=pick(info.subgoals_reached),
                          options_in_use=pick(info.options_in_use), option_executions=pick(info.option_executions),
                          task=pick(info.task))

    @property
    def n_tasks(self) -> int:
        return self.agent.T

    @property
    def task_names(self) -> tuple[str, ...]:
        return self.tree.instructions if self.tree is not None else ("reach the goal",)

    def _episode(self, s: LDSCState, problem, key: jax.Array, task: jax.Array, path: bool):
        """One greedy, noise-free episode of one seed: the info of its last step (and the path)."""
        agent = self.agent.bind(problem)
        s = agent.begin_episode(s, key, task)

        def body(carry, _):
            s, done, out = carry
            s2, info = agent.step(s, learn=False, explore=False)
            first = info.episode_done & ~done
            out = jax.tree.map(lambda o, n: jnp.where(first, n, o), out, info)
            return (s2, done | info.episode_done, out), ((info.xy, info.option, info.subgoal) if path else None)

        out0 = jax.tree.map(jnp.zeros_like, jax.eval_shape(lambda: agent.step(s, learn=False, explore=False)[1]))
        (_, _, out), trace = jax.lax.scan(body, (s, jnp.bool_(False), out0), None,
                                         length=int(self.time_limits.max()))
        return out, trace

    def _evaluate_impl(self, state: LDSCState, problems, key: jax.Array, task: jax.Array):
        # Derived from each seed's own key, so a seed evaluates the same alone or in a batch.
        tag = jax.random.bits(key, dtype=jnp.uint32)
        keys = jax.vmap(lambda k: jax.random.fold_in(k, tag))(state.key)
        return jax.vmap(lambda s, p, k: self._episode(s, p, k, task, path=True))(state, problems, keys)

    def _evaluate_many_impl(self, state: LDSCState, problems, key: jax.Array, n_episodes: int):
        """[seeds, tasks, episodes] outcomes: every task n_episodes times, all in one program."""
        tag = jax.random.bits(key, dtype=jnp.uint32)
        tasks = jnp.repeat(jnp.arange(self.n_tasks, dtype=jnp.int32), n_episodes)

        def per_seed(s: LDSCState, problem):
            base = jax.random.fold_in(s.key, tag)
            keys = jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(tasks.shape[0]))
            out, _ = jax.vmap(lambda k, t: self._episode(s, problem, k, t, path=False))(keys, tasks)
            return jax.tree.map(lambda x: x.reshape((self.n_tasks, n_episodes) + x.shape[1:]), out)

        return jax.vmap(per_seed)(state, problems)

    def evaluate_many(self, state: LDSCState, key: jax.Array, n_episodes: int) -> dict[str, np.ndarray]:
        """Greedy, noise-free evaluation of every task, `n_episodes` episodes each, in one compiled
        program: success, steps (the time limit for failures) and return, each [seeds, tasks, episodes]."""
        if n_episodes not in self._evaluate_many:
            seeds = P(AXIS)
            self._evaluate_many[n_episodes] = per_device(
                lambda s, p, k: self._evaluate_many_impl(s, p, k, n_episodes), self.mesh, (seeds, seeds, P()), seeds)
        out = to_host(self._evaluate_many[n_episodes](self.shard(state), self.problems, key))
        return dict(success=out.success, steps=np.where(out.success, out.episode_steps, self.time_limits[:, None, None]),
                    episode_return=out.episode_return, subgoals_reached=out.subgoals_reached)

    def evaluate(self, state: LDSCState, key: jax.Array | None = None, task: int = 0) -> dict[str, np.ndarray]:
        """One greedy, noise-free episode of `task` per seed: success, steps, return (and the path)."""
        if not 0 <= task < self.n_tasks:
            raise ValueError(f"task {task} out of range: the tree has {self.n_tasks} task(s)")
        key = jax.random.PRNGKey(12345) if key is None else key
        out, (xy, option, subgoal) = to_host(self._evaluate(self.shard(state), self.problems, key, jnp.int32(task)))
        return dict(success=out.success, steps=np.where(out.success, out.episode_steps, self.time_limits),
                    episode_return=out.episode_return, subgoals_reached=out.subgoals_reached,
                    xy=xy, option=option, subgoal=subgoal)


class GridTrainer(Trainer):
    """One compiled program for several (map, method, tree) cells of the LDSC family, `n_seeds`
    seeds each: element i is cell `element_cell[i]` with seed number `seed_numbers[i]`.

    Maps, methods and trees are data (`LDSC.bind`): every cell is padded to `padding` (by
    default the smallest that covers them), so the grid has one shape whatever its cells. An
    element's random streams come from its own seed number alone, so its results do not depend
    on what else the batch holds, given the same padding. The cells must share one agent config
    (`ExperimentConfig.agent`, including `schedule_steps`) and one physics (`ExperimentConfig.physics`)."""

    def __init__(self, configs: list[ExperimentConfig], n_seeds: int, chunk_steps: int = 1000,
                 devices: int | None = None, padding: GridPadding | None = None, first_seed: int = 0):
        configs = list(configs)
        if not configs:
            raise ValueError("a grid needs at least one cell")
        for c in configs:
            if not get_method(c.method).skill_chaining:
                raise ValueError(f"method {c.method!r} has its own agent: it cannot join a grid of the LDSC family")
            if c.agent != configs[0].agent or c.physics != configs[0].physics:
                raise ValueError(f"the cells {configs[0].map}/{configs[0].method} and {c.map}/{c.method} have different "
                                 "agent or physics settings; a grid shares one (run them as separate grids)")
        specs = [envs_mjx.load_spec(c.map) for c in configs]
        plain = [envs_mjx.make(c.map, time_limit=c.time_limit, physics=c.physics) for c in configs]
        trees = [load_env_tree(env, c.tree) if get_method(c.method).uses_tree else None for c, env in zip(configs, plain)]
        if padding is None:
            shapes = [t.plan_arrays().task_plans.shape for t in trees if t is not None] or [(1, 1, 1)]
            padding = GridPadding(envs_mjx.Padding.covering(specs), tasks=max(s[0] for s in shapes),
                                  plans=max(s[1] for s in shapes))
        envs = [envs_mjx.make(c.map, time_limit=c.time_limit, physics=c.physics, padding=padding.env) for c in configs]
        agents = [build_agent(c, env, tree, padding) for c, env, tree in zip(configs, envs, trees)]
        self.cells, self.padding, self.cell_agents = configs, padding, agents
        self.element_cell = np.repeat(np.arange(len(configs)), n_seeds)
        # [cells, n_seeds] the elements of each cell, in its own seed order
        self.cell_elements = np.arange(len(configs) * n_seeds).reshape(len(configs), n_seeds)
        seeds = first_seed + np.tile(np.arange(n_seeds), len(configs))
        self._setup(configs[0], envs[0], trees[0], agents[0], [agents[c].problem for c in self.element_cell],
                    seeds, chunk_steps, devices,
                    programs_key(type(self), list(zip(configs, plain)), n_seeds, chunk_steps, devices, padding))


def programs_key(kind: type, cells: list[tuple[ExperimentConfig, Any]], n_seeds: int, chunk_steps: int,
                 devices: int | None, padding: GridPadding | None) -> tuple:
    """What a trainer's programs compute: its class, each (config, env) cell's settings with the
    contents of its map and tree files (a file edited in between gives a new key), the seed count,
    chunk length, device count and padding."""
    digest = lambda path: hashlib.sha1(Path(path).read_bytes()).hexdigest()
    keys = []
    for c, env in cells:
        files = [digest(envs_mjx.map_path(c.map))]
        if get_method(c.method).uses_tree:
            files.append(digest(resolve_tree_path(c.tree, env.name)))
        keys.append((json.dumps(config_to_dict(c), sort_keys=True, default=str), *files))
    return (kind.__qualname__, tuple(keys), n_seeds, chunk_steps, devices,
            None if padding is None else json.dumps(dataclasses.asdict(padding), sort_keys=True, default=str))


def build_agent(config: ExperimentConfig, env, tree, padding: GridPadding | None = None) -> Agent:
    """The agent of `config`'s method on `env` (LDSC's machinery, or Option-Critic)."""
    if get_method(config.method).skill_chaining:
        return LDSC(config.agent, env, tree, config.method, padding)
    return OptionCritic(config.option_critic, env)


def make_train(config: ExperimentConfig, n_seeds: int, chunk_steps: int = 1000, devices: int | None = None,
               padding: GridPadding | dict | None = None) -> Trainer:
    """Build the trainer of a configuration (compiles lazily on first use); `padding`: the counts
    of the grid it was a cell of (`GridTrainer`), whose state it then reads and writes."""
    return Trainer(config, n_seeds, chunk_steps, devices, padding_from(padding))


def padding_from(padding: GridPadding | dict | None) -> GridPadding | None:
    """A `GridPadding`, from itself or its `dataclasses.asdict` form (as run settings keep it)."""
    if padding is None or isinstance(padding, GridPadding):
        return padding
    return GridPadding(env=envs_mjx.Padding(**padding["env"]), tasks=padding["tasks"], plans=padding["plans"])
