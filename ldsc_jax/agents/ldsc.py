"""The LDSC agent as pure functions over one seed's state (vmapped over seeds by the trainer).

Three levels (paper Sec. IV): a subgoal DQN chooses among the next steps of the LLM's plans
that the episode still follows, i.e. the children of its node of the subgoal tree (eq. 5-6);
an option DQN chooses among the options of that subgoal available here (eq. 7-10); the
chosen option's DDPG policy acts. Skill chaining per subgoal grows the option table (see
`options.py`); the rare structural work (fitting classifiers, creating options, gathering a
new option's data) runs between training chunks.
"""

from __future__ import annotations

import copy
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs_mjx.point_robot import EnvState, PointMazeEnv
from ldsc_jax import classifiers, replay
from ldsc_jax.agents import options as opt
from ldsc_jax.agents.config import LDSCConfig
from ldsc_jax.agents.methods import get_method
from ldsc_jax.agents.types import JointPadding, Problem, StepInfo
from ldsc_jax.learners import ddpg, dqn
from ldsc_jax.learners.common import select
from ldsc_jax.learners.types import SMDPTransition, Transition
from ldsc_jax.networks import map_output_layer
from ldsc_jax.tree import SubgoalTree


@struct.dataclass
class EnvTransition:
    """What the shared replay keeps; each option relabels the reward from next_obs."""

    obs: jax.Array
    action: jax.Array
    next_obs: jax.Array


@struct.dataclass
class OptionTransition:
    """An option-level SMDP transition. `next_avail` always holds the options feasible at
    next_obs under the current classifiers: classifiers change only in `structural_update`,
    which recomputes it for every row (DSC recomputes it whenever a transition is replayed)."""

    obs: jax.Array        # env observation where the option (or the rest of its execution) started
    subgoal: jax.Array    # int32
    option: jax.Array     # int32 slot of the subgoal
    reward: jax.Array     # discounted option reward until the option ended
    discount: jax.Array   # gamma^steps, 0 when the subgoal was achieved or the episode terminated
    next_obs: jax.Array
    next_avail: jax.Array  # [O] bool: the subgoal's options available at next_obs


@struct.dataclass
class Control:
    """Where a seed is in the hierarchy: its subgoal, its option, and their running returns."""

    subgoal: jax.Array       # int32, -1 = choose one
    option: jax.Array        # int32, -1 = choose one
    sg_obs: jax.Array        # observation when the subgoal was chosen
    sg_return: jax.Array     # discounted env reward since then
    sg_steps: jax.Array
    opt_obs: jax.Array
    opt_return: jax.Array    # discounted option reward since the option started
    opt_steps: jax.Array
    exec_obs: jax.Array      # [L, obs] observation at each step of the running option's execution
    exec_reward: jax.Array   # [L] option reward of each of those steps
    exec_in_init: jax.Array  # [L] bool: that step started inside the option's initiation set
    window_xy: jax.Array     # [W, 2] last W positions of this episode (ring)
    window_n: jax.Array      # positions written this episode
    ep_return: jax.Array
    ep_option_execs: jax.Array
    task: jax.Array          # int32: the instruction this episode follows
    plan_pos: jax.Array      # [P] int32: next step of each of the task's plans; -1: broken (out of order) or absent


@struct.dataclass
class StepContext:
    """What the phases of `LDSC.step` pass each other: one env transition and where it leaves the options."""

    control: Control      # the active subgoal and option (chosen this step if needed) and their returns so far
    obs: jax.Array        # observation the step started from
    flags: jax.Array      # [S] subgoals achieved there
    init: jax.Array       # [S, O] initiation predicates there
    action: jax.Array
    env_next: EnvState    # the step's outcome: its obs is the next observation, even at an episode end
    env_after: EnvState   # where the next step starts: a fresh episode where this one ended
    next_init: jax.Array  # [S, O] initiation predicates at the next observation
    next_term: jax.Array  # [S, O] termination predicates there
    reached: jax.Array    # the option reached its termination set
    timed_out: jax.Array
    opt_end: jax.Array    # the option's execution ended
    sg_end: jax.Array     # the subgoal ended: a tracked subgoal was achieved or the episode ended
    success: jax.Array    # the episode ended by completing the task (on one of its plans when following them)

    @property
    def g(self) -> jax.Array:
        return self.control.subgoal

    @property
    def o(self) -> jax.Array:
        return self.control.option

    @property
    def next_flags(self) -> jax.Array:
        return self.env_next.achieved

    @property
    def g_done(self) -> jax.Array:
        """The active subgoal holds at the next observation."""
        return self.env_next.achieved[self.control.subgoal]


@struct.dataclass
class LDSCState:
    """The whole training state of one seed (everything a checkpoint needs)."""

    env: EnvState
    control: Control
    learners: ddpg.DDPGState        # leaves [S, O, ...]
    option_data: opt.OptionData     # which replay rows each option learns from
    option_dqn: dqn.DQNState        # outputs [S * O]: slot o of subgoal g is output g * O + o
    subgoal_dqn: dqn.DQNState
    replay: replay.ReplayBuffer     # EnvTransition
    option_replay: replay.ReplayBuffer   # OptionTransition
    subgoal_replay: replay.ReplayBuffer  # SMDPTransition
    options: opt.OptionTable
    key: jax.Array
    env_steps: jax.Array            # int32
    episodes: jax.Array             # int32
    task_success_ema: jax.Array     # [T] success rate of each task, exponential average (rate 0.1)
    task_stage: jax.Array           # int32: curriculum schedule, tasks 0..stage are being trained


class LDSC:
    """Builds the pure functions of one configuration: `init`, `step` and the structural work.

    `method` is a name of the registry (ldsc_jax.agents.methods) whose agent this is.
    The baselines reuse the same machinery: `method="dsc"` has a single subgoal, the task's
    final goal (no LLM tree; the subgoal flags stay in the observation), so one skill chain
    grows backwards from it; `method="ddpg"` has only the final goal's global option, i.e.
    one DDPG learner acting every step on the task reward.

    A tree with several tasks trains them all at once: each episode draws its task
    (`config.task_schedule`), the subgoal DQN sees the task (one-hot) and only that task's
    tree edges, and options, being per subgoal, are shared by every task.
    """

    def __init__(self, config: LDSCConfig, env: PointMazeEnv, tree: SubgoalTree | None, method: str = "ldsc",
                 padding: JointPadding | None = None, run_steps: int | None = None):
        self.config, self.env, self.tree = config, env, tree
        # The run's step budget stretches the exploration schedules unless the config names its own.
        self.ddpg_config, self.option_dqn_config, self.subgoal_dqn_config = config.scaled_learners(run_steps)
        self.S = env.n_subgoals
        self.method = get_method(method)
        if not self.method.ldsc_agent:
            raise ValueError(f"method {method!r} has its own agent, not LDSC")
        if self.method.uses_tree and tree is None:
            raise ValueError(f"method {method!r} needs a subgoal tree")
        if padding is not None and padding.env != env.padding:
            raise ValueError(f"the agent's padding {padding.env} differs from its env's {env.padding}")
        slots = 1 + config.max_options if self.method.learned_options else 1
        self.O = slots if padding is None else 1 + config.max_options
        if self.method.uses_tree:
            plans, tree_subgoals = tree.plan_arrays()
            tracked = np.ones(len(tree_subgoals), bool)
        else:  # one subgoal, the final goal: a single one-step plan
            tree_subgoals = np.eye(len(env.spec.objects), dtype=bool)[env.final_index]
            plans = np.full((1, 1, len(tree_subgoals)), -1, np.int32)
            plans[0, 0, 0] = env.final_index
            tracked = tree_subgoals
        n_tasks = plans.shape[0]
        follow_plan = self.method.uses_tree and (n_tasks > 1 if config.follow_plan is None else config.follow_plan)
        T, P = (n_tasks, plans.shape[1]) if padding is None else (padding.tasks, padding.plans)
        if n_tasks > T or plans.shape[1] > P:
            raise ValueError(f"the tree's {n_tasks} task(s) of up to {plans.shape[1]} plans exceed {padding}")
        S = self.S
        pad = lambda x, shape, value: np.pad(x, [(0, n - m) for n, m in zip(shape, x.shape)], constant_values=value)
        plans = pad(plans, (T, P, S), -1)
        self.T = T
        self.task_input = self.T if self.T > 1 else 0   # the subgoal DQN's task one-hot (none for one task)
        # Ending the episode off the task's plans is worth as much as never ending it.
        off_plan = -1.0 / (1.0 - config.gamma) if config.gamma < 1 else -float(env.time_limit)
        self.problem = Problem(
            env=env.params, plans=jnp.asarray(plans), plan_len=jnp.asarray((plans >= 0).sum(-1), jnp.int32),
            plan_members=jnp.asarray((np.arange(S) == plans[..., None]).any(-2)),
            tracked=jnp.asarray(pad(tracked, (S,), False)), tree_subgoals=jnp.asarray(pad(tree_subgoals, (S,), False)),
            n_tasks=jnp.int32(n_tasks), follow_plan=jnp.bool_(follow_plan), off_plan_reward=jnp.float32(off_plan),
            option_slots=jnp.int32(slots))
        self.obs_size = env.observation_size
        # Counts that set shapes: the config's own, or the joint program's largest (its padding).
        own = {"exec_len": max(config.option_timeout, config.global_option_steps),   # longest option execution
               "gestation": config.gestation, "init_updates": config.option_init_updates}
        padded = {k: n if padding is None or getattr(padding, k) is None else getattr(padding, k)
                  for k, n in own.items()}
        for k, n in own.items():
            if padded[k] < n:
                raise ValueError(f"{k} {n} exceeds the padding's {padded[k]}")
        self.exec_len, self.trigger_rows, self.init_updates = padded.values()
        self.memory = config.option_memory or config.replay_capacity

    def bind(self, problem: Problem) -> "LDSC":
        """This agent solving `problem` (arrays, possibly traced under vmap) instead of its own:
        the agent of another element of the same padded joint program, with that element's `settings`."""
        agent = copy.copy(self)
        agent.problem, agent.env = problem, self.env.bind(problem.env)
        for path, value in problem.settings.items():
            name, *rest = path.split(".")
            setattr(agent, name, _with_value(getattr(agent, name), rest, value))
        return agent

    @staticmethod
    def data_leaves(key: str) -> tuple[str, ...]:
        """The attributes the agent reads of the setting `key` (as --set names it, e.g.
        "ddpg.actor_lr") while it computes: of its config, and of the learner configs with their
        schedules stretched (`LDSCConfig.scaled_learners`), which `schedule_steps` acts through."""
        if key == "schedule_steps":
            return ("ddpg_config.eps_decay", "ddpg_config.eps_decay_option", "option_dqn_config.eps_linear_steps",
                    "subgoal_dqn_config.eps_linear_steps")
        section, _, name = key.rpartition(".")
        if section in ("ddpg", "option_dqn", "subgoal_dqn"):
            return (f"config.{key}", f"{section}_config.{name}")
        return (f"config.{key}",)

    def setting_values(self, keys) -> dict[str, jax.Array]:
        """{attribute path: value} of the settings `keys` (`data_leaves`) as this agent has them:
        the `Problem.settings` that make them data."""
        values = {}
        for key in keys:
            for path in self.data_leaves(key):
                value = self
                for name in path.split("."):
                    value = getattr(value, name)
                values[path] = jnp.asarray(value, jnp.int32 if isinstance(value, int) else jnp.float32)
        return values

    # ----------------------------------------------------------------- init
    def init(self, key: jax.Array) -> LDSCState:
        c, S, O, D = self.config, self.S, self.O, self.obs_size
        k_env, k_learn, k_opt, k_sg, k_task, key = jax.random.split(key, 6)
        learners = jax.vmap(lambda k: ddpg.init(k, self.ddpg_config, D, self.env.action_size))(
            jax.random.split(k_learn, S * O))
        learners = jax.tree.map(lambda x: x.reshape((S, O) + x.shape[1:]), learners)
        obs0 = jnp.zeros(D)
        f0, i0 = jnp.float32(0), jnp.int32(0)
        option_item = OptionTransition(obs=obs0, subgoal=i0, option=i0, reward=f0, discount=f0, next_obs=obs0,
                                       next_avail=jnp.zeros(O, bool))
        sg0 = jnp.zeros(D + self.task_input)
        subgoal_item = SMDPTransition(obs=sg0, action=i0, reward=f0, discount=f0, next_obs=sg0,
                                      next_mask=jnp.zeros(S, bool))
        env_state = self.env.reset(k_env)
        stage = jnp.int32(0)
        return LDSCState(
            env=env_state, control=self._fresh_control(env_state.obs, self.draw_task(k_task, i0, stage)),
            learners=learners, option_data=opt.init_data(S, O, self.memory),
            option_dqn=dqn.init(k_opt, self.option_dqn_config, D + S, S * O),
            subgoal_dqn=dqn.init(k_sg, self.subgoal_dqn_config, D + self.task_input, S),
            replay=replay.init(c.replay_capacity, EnvTransition(obs0, jnp.zeros(2), obs0)),
            option_replay=replay.init(c.smdp_capacity, option_item),
            subgoal_replay=replay.init(c.smdp_capacity, subgoal_item),
            options=opt.init_table(S, O, c.example_capacity, c.start_memory,
                                   self.problem.tree_subgoals & (self.problem.option_slots > 1), self.trigger_rows, D),
            key=key, env_steps=i0, episodes=i0, task_success_ema=jnp.zeros(self.T), task_stage=stage)

    def _fresh_control(self, obs: jax.Array, task: jax.Array) -> Control:
        W, L = self.config.positive_window, self.exec_len
        f0, i0 = jnp.float32(0), jnp.int32(0)
        return Control(subgoal=jnp.int32(-1), option=jnp.int32(-1), sg_obs=obs, sg_return=f0, sg_steps=i0,
                       opt_obs=obs, opt_return=f0, opt_steps=i0, exec_obs=jnp.zeros((L, self.obs_size)),
                       exec_reward=jnp.zeros(L), exec_in_init=jnp.zeros(L, bool),
                       window_xy=jnp.zeros((W, 2)), window_n=i0,
                       ep_return=f0, ep_option_execs=i0, task=jnp.asarray(task, jnp.int32),
                       plan_pos=jnp.where(self.problem.plan_len[task] > 0, 0, -1).astype(jnp.int32))

    def draw_task(self, key: jax.Array, episode: jax.Array, stage: jax.Array) -> jax.Array:
        """The task of episode number `episode` under the configured schedule."""
        if self.T == 1:
            return jnp.int32(0)
        schedule = self.config.task_schedule
        if schedule == "round_robin":
            return (episode % self.problem.n_tasks).astype(jnp.int32)
        high = stage + 1 if schedule == "curriculum" else self.problem.n_tasks
        return jax.random.randint(key, (), 0, high, dtype=jnp.int32)

    def curriculum_stage(self, success_ema: jax.Array, stage: jax.Array) -> jax.Array:
        """The next stage: one task further once the newest task's success average reaches the threshold."""
        mastered = success_ema[stage] >= self.config.curriculum_threshold
        return jnp.minimum(stage + mastered, self.problem.n_tasks - 1).astype(jnp.int32)

    def begin_episode(self, state: LDSCState, key: jax.Array, task: jax.Array | None = None) -> LDSCState:
        """The state with a fresh episode (env reset, no active subgoal or option) of `task`
        (default: drawn by the schedule)."""
        env_state = self.env.reset(key)
        if task is None:
            task = self.draw_task(jax.random.fold_in(key, 1), state.episodes, state.task_stage)
        return state.replace(env=env_state, control=self._fresh_control(env_state.obs, task), key=key)

    # -------------------------------------------------------------- helpers
    def next_steps(self, plan_pos: jax.Array, task: jax.Array) -> jax.Array:
        """[P] the next subgoal of each plan still followed (-1 if broken or complete)."""
        pos = jnp.clip(plan_pos, 0, self.S - 1)
        step = jnp.take_along_axis(self.problem.plans[task], pos[:, None], axis=1)[:, 0]
        return jnp.where((plan_pos >= 0) & (plan_pos < self.problem.plan_len[task]), step, -1)

    def subgoal_mask(self, plan_pos: jax.Array, achieved: jax.Array, task: jax.Array) -> jax.Array:
        """The next steps of the task's plans still followed; once every plan is broken, the
        map's reachable subgoals (the paper's tree has no node there)."""
        steps = self.next_steps(plan_pos, task)
        mask = jnp.any(steps[:, None] == jnp.arange(self.S), axis=0) & ~achieved
        ready = ~jnp.any(self.problem.env.requires & ~achieved[None, :], axis=-1) & ~achieved
        return jnp.where(jnp.any(plan_pos >= 0), mask, ready)

    def advance_plans(self, plan_pos: jax.Array, newly: jax.Array, task: jax.Array) -> jax.Array:
        """Plan positions after the subgoals `newly` were achieved: a plan whose next step was
        reached advances; one that saw another of its own steps first is broken; subgoals
        outside a plan leave it as it is (optional detours are allowed)."""
        steps = self.next_steps(plan_pos, task)
        hit_next = (steps >= 0) & newly[jnp.maximum(steps, 0)]
        others = newly[None, :] & self.problem.plan_members[task] & (jnp.arange(self.S) != steps[:, None])
        broken = (plan_pos >= 0) & jnp.any(others, axis=1)
        return jnp.where(broken, -1, plan_pos + hit_next).astype(jnp.int32)

    def subgoal_input(self, obs: jax.Array, task: jax.Array) -> jax.Array:
        return jnp.concatenate([obs, jax.nn.one_hot(task, self.T)], axis=-1) if self.task_input else obs

    def option_input(self, obs: jax.Array, g: jax.Array) -> jax.Array:
        return jnp.concatenate([obs, jax.nn.one_hot(g, self.S)], axis=-1)

    def option_values(self, params, obs: jax.Array, g: jax.Array) -> jax.Array:
        """[..., O] values of subgoal g's option slots at obs (the option DQN's outputs of g)."""
        q = dqn.q_values(params, self.option_input(obs, g))
        q = q.reshape(q.shape[:-1] + (self.S, self.O))
        return jnp.take_along_axis(q, jnp.asarray(g)[..., None, None], axis=-2)[..., 0, :]

    # ----------------------------------------------------------------- step
    def step(self, state: LDSCState, learn: bool = True, explore: bool = True) -> tuple[LDSCState, StepInfo]:
        """One env step of one seed: choose a subgoal and an option (if needed), act, learn, and bookkeep."""
        key, k_sg, k_opt, k_act, k_ddpg, k_odqn, k_sdqn, k_reset, k_task = jax.random.split(state.key, 9)
        state, control = self._choose_subgoal(state, k_sg, learn, explore)
        state, control, init = self._choose_option(state, control, k_opt, explore)
        state, ctx = self._act(state, control, init, k_act, k_reset, explore)
        if learn:
            state = self._learn(state, ctx, k_ddpg, k_odqn, k_sdqn)
        return self._bookkeep(state, ctx, k_task, key)

    @jax.named_scope("subgoal_choice")
    def _choose_subgoal(self, state: LDSCState, key, learn: bool, explore: bool) -> tuple[LDSCState, Control]:
        """Subgoal level: with no active subgoal, choose among the next steps of the task's plans (eq. 5-6)."""
        ctl, obs, flags = state.control, state.env.obs, state.env.achieved
        need = ctl.subgoal < 0
        mask = self.subgoal_mask(ctl.plan_pos, flags, ctl.task)
        q = dqn.q_values(state.subgoal_dqn.params, self.subgoal_input(obs, ctl.task))
        chosen = dqn.epsilon_greedy(q, mask, dqn.epsilon(state.subgoal_dqn, self.subgoal_dqn_config), key, explore)
        g = jnp.where(need, chosen, ctl.subgoal)
        subgoal_dqn = state.subgoal_dqn.replace(n_decisions=state.subgoal_dqn.n_decisions + need)
        options = opt.record_subgoal_start(state.options, g, self.env.xy(obs), need) if learn else state.options
        control = ctl.replace(subgoal=g, option=jnp.where(need, -1, ctl.option),
                              sg_obs=jnp.where(need, obs, ctl.sg_obs), sg_return=jnp.where(need, 0.0, ctl.sg_return),
                              sg_steps=jnp.where(need, 0, ctl.sg_steps))
        return state.replace(subgoal_dqn=subgoal_dqn, options=options), control

    @jax.named_scope("option_choice")
    def _choose_option(self, state: LDSCState, ctl: Control, key, explore: bool) -> tuple[LDSCState, Control, jax.Array]:
        """Option level: with no running option, choose among the subgoal's available options
        (eq. 7-8). Also returns the initiation predicates [S, O] here."""
        obs, g = state.env.obs, ctl.subgoal
        init = opt.in_initiation(state.options, self.env.xy(obs))
        avail = opt.available(state.options, init, opt.termination(init, state.env.achieved), g)
        need = ctl.option < 0
        q = self.option_values(state.option_dqn.params, obs, g)
        chosen = dqn.epsilon_greedy(q, avail, dqn.epsilon(state.option_dqn, self.option_dqn_config), key, explore)
        o = jnp.where(need, chosen, ctl.option)
        option_dqn = state.option_dqn.replace(n_decisions=state.option_dqn.n_decisions + need)
        control = ctl.replace(option=o, opt_obs=jnp.where(need, obs, ctl.opt_obs),
                              opt_return=jnp.where(need, 0.0, ctl.opt_return), opt_steps=jnp.where(need, 0, ctl.opt_steps))
        return state.replace(option_dqn=option_dqn), control, init

    def _act(self, state: LDSCState, ctl: Control, init, k_act, k_reset, explore: bool) -> tuple[LDSCState, StepContext]:
        """Action level: the option's DDPG policy acts (OU noise while training); the env steps
        (a fresh episode where it ends) and the step's outcome is taken stock of."""
        g, o = ctl.subgoal, ctl.option
        learner = jax.tree.map(lambda x: x[g, o], state.learners)
        decay = jnp.where(o == 0, self.ddpg_config.eps_decay, self.ddpg_config.eps_decay_option)
        action, acted = ddpg.act(learner, self.ddpg_config, state.env.obs, k_act, explore, decay)
        epsilon = state.learners.epsilon.at[g, o].set(acted.epsilon)
        if self.config.global_noise_every_step and explore:
            # DSC decays the global solver's epsilon on every step another option of it runs.
            global_eps = ddpg.decayed_epsilon(epsilon[g, 0], self.ddpg_config, self.ddpg_config.eps_decay)
            epsilon = epsilon.at[g, 0].set(jnp.where(o == 0, epsilon[g, 0], global_eps))
        learners = state.learners.replace(ou_noise=state.learners.ou_noise.at[g, o].set(acted.ou_noise),
                                          epsilon=epsilon)
        env_next, env_after = self.env.auto_reset_step(state.env, action, k_reset)
        ctx = self._outcome(state, ctl, init, action, env_next, env_after)
        return state.replace(learners=learners), ctx

    def _outcome(self, state: LDSCState, ctl: Control, init, action, env_next: EnvState,
                 env_after: EnvState) -> StepContext:
        """The step's context: whether the option and the subgoal ended, the plans' progress, and
        the running returns, execution rows and position window with this step added."""
        c, env = self.config, self.env
        obs, flags, g, o, task = state.env.obs, state.env.achieved, ctl.subgoal, ctl.option, ctl.task
        next_xy, next_flags = env.xy(env_next.obs), env_next.achieved
        g_done = next_flags[g]
        progressed = jnp.any((next_flags != flags) & self.problem.tracked)
        next_init = opt.in_initiation(state.options, next_xy)
        next_term = opt.termination(next_init, next_flags)
        reached = next_term[g, o]
        limit = jnp.where(o == 0, c.global_option_steps, c.option_timeout)
        timed_out = (ctl.opt_steps + 1 >= limit) & ~reached
        opt_end = reached | timed_out | progressed | env_next.done
        sg_end = progressed | env_next.done

        plan_pos = self.advance_plans(ctl.plan_pos, next_flags & ~flags, task)
        completed = jnp.any((plan_pos >= 0) & (plan_pos == self.problem.plan_len[task]))
        off_plan = self.problem.follow_plan & ~completed
        success = env_next.terminated & ~off_plan
        task_reward = jnp.where(env_next.terminated & off_plan, self.problem.off_plan_reward, env_next.reward)

        # The execution so far: one row per step, for the intra-option transitions at its end.
        gamma, opt_steps, sg_steps = c.gamma, ctl.opt_steps, ctl.sg_steps + 1
        option_reward = jnp.where(g_done, 0.0, -1.0)
        control = ctl.replace(
            exec_obs=ctl.exec_obs.at[opt_steps].set(obs), exec_reward=ctl.exec_reward.at[opt_steps].set(option_reward),
            exec_in_init=ctl.exec_in_init.at[opt_steps].set(init[g, o]),
            opt_return=ctl.opt_return + gamma ** opt_steps.astype(jnp.float32) * option_reward,
            opt_steps=opt_steps + 1, sg_steps=sg_steps,
            sg_return=ctl.sg_return + gamma ** (sg_steps - 1).astype(jnp.float32) * task_reward,
            window_xy=ctl.window_xy.at[ctl.window_n % c.positive_window].set(next_xy), window_n=ctl.window_n + 1,
            plan_pos=plan_pos)
        return StepContext(control=control, obs=obs, flags=flags, init=init, action=action, env_next=env_next,
                           env_after=env_after, next_init=next_init, next_term=next_term, reached=reached,
                           timed_out=timed_out, opt_end=opt_end, sg_end=sg_end, success=success)

    def _learn(self, state: LDSCState, ctx: StepContext, k_ddpg, k_odqn, k_sdqn) -> LDSCState:
        """Every level learns from the step: the options' DDPG learners, the option DQN, the
        subgoal DQN, and the classifiers' examples."""
        S, O, g, o, ctl = self.S, self.O, ctx.g, ctx.o, ctx.control
        # Shared replay of env transitions; every option relabels it with its own reward and
        # learns from the rows that started in its initiation set (or while it ran).
        insertion = state.replay.added
        buf = replay.add(state.replay, EnvTransition(ctx.obs, ctx.action, ctx.env_next.obs))
        running = jax.nn.one_hot(g, S, dtype=bool)[:, None] & jax.nn.one_hot(o, O, dtype=bool)[None, :]
        # A global option learns from the whole replay; its ring, where kept, holds the rows that reached its subgoal.
        reached = ctx.next_flags & ~ctx.flags if self.config.global_success_share > 0 else jnp.zeros_like(ctx.flags)
        members = (ctx.init | running).at[:, 0].set(reached)
        option_data = opt.record_data(state.option_data, members, insertion)
        learners = self._update_learners(state.learners, option_data, state.options, buf, g, o, ctx.init, k_ddpg)

        # Option DQN (eq. 10): at the end of an execution, an SMDP transition from its start or,
        # intra-option (DSC), from every step of it that started in the initiation set.
        with jax.named_scope("option_dqn"):
            next_avail = opt.available(state.options, ctx.next_init, ctx.next_term, g)
            option_replay = replay.add_many(state.option_replay, *self._execution_transitions(
                ctl.exec_obs, ctl.exec_reward, ctl.exec_in_init, ctl.opt_steps, g, o, ctx.env_next.obs, next_avail,
                ctx.g_done | ctx.env_next.terminated, ctx.opt_end))
            option_dqn = dqn.replay_update(state.option_dqn, self.option_dqn_config, option_replay, k_odqn,
                                           self._option_dqn_transitions)

        # Subgoal DQN: an SMDP transition whenever the node of the tree changes or the episode ends (eq. 6).
        with jax.named_scope("subgoal_dqn"):
            subgoal_replay = replay.add(state.subgoal_replay, self._subgoal_transition(ctx), ctx.sg_end)
            subgoal_dqn = dqn.replay_update(state.subgoal_dqn, self.subgoal_dqn_config, subgoal_replay, k_sdqn)

        return state.replace(learners=learners, option_data=option_data, option_dqn=option_dqn,
                             subgoal_dqn=subgoal_dqn, replay=buf, option_replay=option_replay,
                             subgoal_replay=subgoal_replay, options=self._collect_examples(state.options, ctx))

    def _bookkeep(self, state: LDSCState, ctx: StepContext, k_task, key) -> tuple[LDSCState, StepInfo]:
        """The step's info; the task schedule; at an episode end a fresh control state (and
        task), cleared hit latches and (optionally) OU noise."""
        ctl, env_next, task, done = ctx.control, ctx.env_next, ctx.control.task, ctx.env_next.done
        ep_return = ctl.ep_return + env_next.reward
        ep_execs = ctl.ep_option_execs + ctx.opt_end
        table, learners = state.options, state.learners
        info = StepInfo(episode_done=done, episode_return=ep_return, success=ctx.success,
                        episode_steps=env_next.steps, subgoals_reached=jnp.sum(ctx.next_flags),
                        options_in_use=jnp.sum(table.trained[:, 1:]), option_executions=ep_execs,
                        subgoal=ctx.g, option=ctx.o, xy=self.env.xy(env_next.obs), task=task)

        # Task schedule: per-task success averages, the curriculum stage, the next episode's task.
        ema = state.task_success_ema
        ema = ema.at[task].add(jnp.where(done, 0.1 * (ctx.success - ema[task]), 0.0))
        stage = self.curriculum_stage(ema, state.task_stage)
        next_task = self.draw_task(k_task, state.episodes + 1, stage)

        cont = ctl.replace(subgoal=jnp.where(ctx.sg_end, -1, ctx.g), option=jnp.where(ctx.opt_end, -1, ctx.o),
                           ep_return=ep_return, ep_option_execs=ep_execs)
        control = select(done, self._fresh_control(ctx.env_after.obs, next_task), cont)
        table = table.replace(hit_latch=table.hit_latch & ~done)
        if self.ddpg_config.ou_reset:
            learners = learners.replace(ou_noise=jnp.where(done, 0.0, learners.ou_noise))
        new_state = state.replace(env=ctx.env_after, control=control, learners=learners, options=table, key=key,
                                  env_steps=state.env_steps + 1, episodes=state.episodes + done,
                                  task_success_ema=ema, task_stage=stage)
        return new_state, info

    # ------------------------------------------------------------- learning
    def _execution_transitions(self, exec_obs, exec_reward, exec_in_init, tau, g, o, next_obs, next_avail,
                               terminal, end):
        """(OptionTransition rows [L], valid [L]) written when an execution of `tau` steps ends.

        Row i is the rest of the execution from step i: reward sum_{k>=i} gamma^(k-i) r_k,
        discount gamma^(tau-i) (0 if terminal). Intra-option learning (DSC's make_smdp_update)
        keeps every row whose step started in the option's initiation set; without it only
        row 0, the paper's single SMDP transition."""
        gamma, L = self.config.gamma, self.exec_len
        i = jnp.arange(L)
        inside = i < tau
        powers = gamma ** i.astype(jnp.float32)
        later = jnp.cumsum((jnp.where(inside, exec_reward, 0.0) * powers)[::-1])[::-1]   # sum_{k>=i} gamma^k r_k
        rows = OptionTransition(obs=exec_obs, subgoal=jnp.full(L, g, jnp.int32), option=jnp.full(L, o, jnp.int32),
                                reward=later / powers,
                                discount=jnp.where(terminal, 0.0, gamma ** (tau - i).astype(jnp.float32)),
                                next_obs=jnp.broadcast_to(next_obs, exec_obs.shape),
                                next_avail=jnp.broadcast_to(next_avail, (L,) + next_avail.shape))
        keep = exec_in_init if self.config.intra_option else i == 0
        return rows, end & inside & keep

    def _option_dqn_transitions(self, batch: OptionTransition) -> SMDPTransition:
        """Option replay rows as the option DQN's transitions (outputs g * O + o), the bootstrap
        masked to the subgoal's feasible options."""
        S, O = self.S, self.O
        mask = (jnp.arange(S)[None, :, None] == batch.subgoal[:, None, None]) & batch.next_avail[:, None, :]
        return SMDPTransition(obs=self.option_input(batch.obs, batch.subgoal), action=batch.subgoal * O + batch.option,
                              reward=batch.reward, discount=batch.discount,
                              next_obs=self.option_input(batch.next_obs, batch.subgoal),
                              next_mask=mask.reshape(-1, S * O))

    def _subgoal_transition(self, ctx: StepContext) -> SMDPTransition:
        """The subgoal DQN's SMDP transition from where the active subgoal was chosen to the next observation."""
        ctl, env_next = ctx.control, ctx.env_next
        discount = jnp.where(env_next.terminated, 0.0, self.config.gamma ** ctl.sg_steps.astype(jnp.float32))
        return SMDPTransition(obs=self.subgoal_input(ctl.sg_obs, ctl.task), action=ctx.g, reward=ctl.sg_return,
                              discount=discount, next_obs=self.subgoal_input(env_next.obs, ctl.task),
                              next_mask=self.subgoal_mask(ctl.plan_pos, ctx.next_flags, ctl.task))

    def _update_slots(self, g, o, init):
        """(subgoal, slot, weight) [K] of the learners that take a DDPG step this env step."""
        c, S, O = self.config, self.S, self.O
        if c.option_updates == "all":   # every trained option whose initiation set holds s, and the running one
            gs, os_ = np.divmod(np.arange(S * O), O)
            running = (gs == g) & (os_ == o)
            w = (init.reshape(-1) | running) & self.problem.tree_subgoals[gs]   # init implies trained
            return jnp.asarray(gs), jnp.asarray(os_), w.astype(jnp.float32)
        # DSC-ICLR: the running option, and its subgoal's global option while another one runs.
        return (jnp.stack([g, g]), jnp.stack([o, jnp.int32(0)]),
                jnp.stack([jnp.float32(1), (o != 0).astype(jnp.float32)]))

    @jax.named_scope("option_learners")
    def _update_learners(self, learners, data: opt.OptionData, table: opt.OptionTable, buf, g, o, init, key):
        """One DDPG step of each learner `_update_slots` picks, each on a batch of its own data."""
        cfg = self.ddpg_config
        gs, os_, weights = self._update_slots(g, o, init)
        keys = jax.random.split(key, gs.shape[0])
        if self.config.option_learner_update == "in_place":
            batch, valid = jax.vmap(lambda g, o, key: self._relabelled_batch(data, table, buf, g, o, key))(gs, os_, keys)
            actor_step = jax.vmap(lambda g, o: self._actor_may_step(table, g, o))(gs, os_)
            slots = jax.tree.map(lambda x: x.reshape((self.S * self.O,) + x.shape[2:]), learners)
            slots = ddpg.update_slots(slots, cfg, gs * self.O + os_, batch, valid * weights[:, None], actor_step)
            return jax.tree.map(lambda x: x.reshape((self.S, self.O) + x.shape[1:]), slots)

        def one(g, o, weight, key):
            tr, valid = self._relabelled_batch(data, table, buf, g, o, key)
            learner = jax.tree.map(lambda x: x[g, o], learners)
            return ddpg.update(learner, cfg, tr, valid * weight, self._actor_may_step(table, g, o))[0]

        updated = jax.vmap(one)(gs, os_, weights, keys)
        rows = jnp.where(weights > 0, gs, self.S)          # out of bounds: dropped, so slots never collide
        return jax.tree.map(lambda x, y: x.at[rows, os_].set(y, mode="drop"), learners, updated)

    def _actor_may_step(self, table: opt.OptionTable, g, o) -> jax.Array:
        """Whether learner (g, o)'s actor takes its step. With `global_actor_waits`, a global
        option's actor waits until its subgoal has been reached `global_actor_wait_hits` times
        (gestation hits of the goal option) or the goal option exists; with 0, until its subgoal
        is first chosen. Before its first reward every relabelled reward is -1, the critic's
        action gradient is noise, and following it drives tanh into a corner of the action box
        (a constant, circling action)."""
        if not (self.config.global_actor_waits and self.O > 1):
            return jnp.bool_(True)
        hits = self.config.global_actor_wait_hits
        if isinstance(hits, jax.Array):   # a joint program's data: both cases
            ready = jnp.where(hits == 0, table.starts_n[g] > 0, table.hits[g, 1] >= hits)
        else:
            ready = table.starts_n[g] > 0 if hits == 0 else table.hits[g, 1] >= hits
        return (o > 0) | ready | table.trained[g, 1] | (self.problem.option_slots == 1)

    def _relabelled_batch(self, data: opt.OptionData, table: opt.OptionTable, buf, g, o, key):
        """(Transition [B], weight [B]): a batch of learner (g, o)'s data with its own reward,
        -1 per step and 0 (terminal) on entering its termination set."""
        batch, valid = self._learner_batch(data, buf, g, o, key)
        ends = lambda obs: opt.termination_of(table, g, o, self.env.xy(obs), self.env.flags(obs)[:, g])
        done = ends(batch.next_obs)
        tr = Transition(obs=batch.obs, action=batch.action, reward=jnp.where(done, 0.0, -1.0),
                        discount=jnp.where(done, 0.0, self.config.gamma), next_obs=batch.next_obs)
        # Transitions that start where the option has already terminated say nothing about
        # reaching its goal (DSC skips them: "don't make updates while walking around the
        # termination set"); after a subgoal is achieved, its flag stays set in every state.
        return tr, valid * ~ends(batch.obs)

    def _learner_batch(self, data: opt.OptionData, buf, g, o, key):
        """(EnvTransition [B], weight [B]) for learner (g, o): uniform over the replay for a global
        option (a `global_success_share` of it from the rows that reached g, where that is set),
        over its ring of remembered transitions for a learned one; weight 0 until the source holds
        a batch, and for ring entries the replay has overwritten since."""
        B, cap, M = self.ddpg_config.batch_size, buf.capacity, self.memory
        k_ring, k_all = jax.random.split(key)
        count = data.count[g, o]
        n_ring = data.index[g, o, jax.random.randint(k_ring, (B,), 0, jnp.maximum(jnp.minimum(count, M), 1))]
        n_all = buf.added - 1 - jax.random.randint(k_all, (B,), 0, jnp.maximum(buf.size, 1))
        ring = jnp.broadcast_to(o > 0, (B,))
        if self.config.global_success_share > 0:     # a share of a global batch from the rows that reached g
            draws = jax.random.uniform(jax.random.fold_in(key, 2), (B,))
            from_ring = (draws < self.config.global_success_share) & (count > 0)
            ring = ring | ((o == 0) & from_ring & (buf.added - n_ring <= cap))
        n = jnp.where(ring, n_ring, n_all)
        valid = jnp.where(o > 0, (count >= B) & (buf.added - n <= cap), buf.size >= B)
        batch = jax.tree.map(lambda column: column[jnp.maximum(n, 0) % cap], buf.data)
        return batch, valid.astype(jnp.float32)

    @jax.named_scope("classifier_examples")
    def _collect_examples(self, table: opt.OptionTable, ctx: StepContext) -> opt.OptionTable:
        """Classifier examples: gestation hits of the frontier option, and the initiation period."""
        ctl = ctx.control
        covered = False
        if self.config.chain_rule == "start":   # the subgoal's pursuit began inside one of its learned options
            covered = jnp.any(opt.in_initiation(table, self.env.xy(ctl.sg_obs))[ctx.g, 1:])
        step = opt.ExecutionStep(subgoal=ctx.g, option=ctx.o, subgoal_hit=ctx.g_done & ~ctx.flags[ctx.g],
                                 init=ctx.init, next_init=ctx.next_init, reached=ctx.reached,
                                 timed_out=ctx.timed_out, ended=ctx.opt_end, window_xy=ctl.window_xy,
                                 window_n=ctl.window_n, start_obs=ctl.opt_obs, start_xy=self.env.xy(ctl.opt_obs),
                                 start_covered=covered)
        return opt.record_step(table, step, self.config)

    # ------------------------------------------------------ structural work
    def pending_structural(self, state: LDSCState) -> jax.Array:
        """Whether `structural_update` has work (some classifier asked for a fit)."""
        return jnp.any(state.options.needs_fit)

    def pending_fill(self, state: LDSCState) -> jax.Array:
        """Whether `fill_option_data` has work (a new option's data is still to be gathered)."""
        return jnp.any(state.options.needs_fill)

    def options_in_use(self, state: LDSCState) -> jax.Array:
        """Trained options besides the global ones (of one seed, or of each seed of a batch)."""
        return state.options.trained[..., 1:].sum((-2, -1))

    def structural_update(self, state: LDSCState) -> LDSCState:
        """Fit the classifiers that asked for it; turn finished gestations into options.

        A newly trained option copies the global learner of its subgoal (actor, critic, targets
        and exploration scale, as DSC; fresh optimiser and noise), gets its row of the option
        DQN (value `option_init_q`, or the best value of the options that triggered it), and
        the next slot of the chain starts gestating, unless the new initiation set already holds
        `chain_coverage` of the positions from which the subgoal was chosen, or the subgoal's
        option budget is spent. A state with nothing pending comes back unchanged (under vmap
        one seed's fits leave every other seed as it was).
        """
        return select(self.pending_structural(state), self._structural_update(state), state)

    def _structural_update(self, state: LDSCState) -> LDSCState:
        S, O = self.S, self.O
        table, newly = opt.grow_chains(state.options, self.config, self.problem.option_slots, state.env_steps)
        fresh = jax.vmap(jax.vmap(lambda k: ddpg.init(k, self.ddpg_config, self.obs_size, self.env.action_size)))(
            jax.random.split(jax.random.fold_in(state.key, 7), S * O).reshape(S, O, -1))
        glob = jax.tree.map(lambda x: jnp.broadcast_to(x[:, :1], x.shape), state.learners)
        copied = fresh.replace(actor_params=glob.actor_params, critic_params=glob.critic_params,
                               target_actor_params=glob.target_actor_params,
                               target_critic_params=glob.target_critic_params, epsilon=glob.epsilon)
        learners = select(newly, copied, state.learners)
        option_dqn = self._new_option_values(state.option_dqn, state.options, newly)
        return state.replace(options=table, learners=learners, option_dqn=option_dqn,
                             option_replay=self._reassess_option_replay(state.option_replay, table))

    def _reassess_option_replay(self, buf: replay.ReplayBuffer, table: opt.OptionTable) -> replay.ReplayBuffer:
        """The option replay with `next_avail` recomputed under the table's classifiers."""
        rows = buf.data
        block = 256 if buf.capacity % 256 == 0 else buf.capacity
        def avail(args):
            next_obs, g = args
            return opt.available_at(table, self.env.xy(next_obs), self.env.flags(next_obs), g)
        split = lambda x: x.reshape((-1, block) + x.shape[1:])
        next_avail = jax.lax.map(avail, (split(rows.next_obs), split(rows.subgoal))).reshape(rows.next_avail.shape)
        return buf.replace(data=rows.replace(next_avail=next_avail))

    def trigger_values(self, option_dqn: dqn.DQNState, table: opt.OptionTable) -> jax.Array:
        """[S, O] the best value, among each slot's gestation hits, of the option that caused the
        hit, at the state it started from (DSC's `get_init_q_value_for_new_option`)."""
        S, O, G = self.S, self.O, self.trigger_rows      # hits never exceed the gestation, at most the rows
        g = jnp.broadcast_to(jnp.arange(S)[:, None, None], (S, O, G))
        q = self.option_values(option_dqn.params, table.trigger_obs, g)                   # [S, O, G, O]
        q = jnp.take_along_axis(q, table.trigger_option[..., None], axis=-1)[..., 0]
        recorded = jnp.arange(G) < jnp.minimum(table.hits, G)[..., None]
        return jnp.where(recorded.any(-1), jnp.max(jnp.where(recorded, q, -jnp.inf), axis=-1), 0.0)

    def _new_option_values(self, option_dqn: dqn.DQNState, table: opt.OptionTable, newly: jax.Array) -> dqn.DQNState:
        """The option DQN with the output of every newly trained slot reset: zero weights and a
        bias of its initial value, in the online and target networks (a fresh output row, as
        DSC's `initialize_with_smaller_network`; its weights are zeroed so the value starts at
        exactly that number everywhere)."""
        value = (self.trigger_values(option_dqn, table) if self.config.option_init_q is None
                 else jnp.full(newly.shape, self.config.option_init_q)).reshape(-1)
        new = newly.reshape(-1)

        reset = lambda layer: {"kernel": jnp.where(new[None, :], 0.0, layer["kernel"]),
                               "bias": jnp.where(new, value, layer["bias"])}
        return option_dqn.replace(params=map_output_layer(option_dqn.params, reset),
                                  target_params=map_output_layer(option_dqn.target_params, reset))

    def fill_option_data(self, state: LDSCState) -> LDSCState:
        """Gather the data of one newly trained option (the first pending one): the replay rows
        that start inside its initiation set, oldest first, the most recent `option_memory`
        kept (DSC relabels the global option's buffer into a new option's own); then its
        learner's first steps on them (`_initial_updates`)."""
        table, buf = state.options, state.replay
        cap = buf.capacity
        g, o, flat, any_pending = opt.next_to_fill(table)
        clf = jax.tree.map(lambda leaf: leaf[g, o], table.classifier)
        age_order = (buf.insert_idx - buf.size + jnp.arange(cap)) % cap          # oldest row first
        filled = jnp.arange(cap) < buf.size
        inside = classifiers.predict_many(clf, self.env.xy(buf.data.obs[age_order])) & filled
        numbers = buf.added - buf.size + jnp.arange(cap)
        data = opt.fill_data(state.option_data, g, o, inside, numbers, any_pending)
        learners = self._initial_updates(state.learners, data, table, buf, g, o, any_pending,
                                         jax.random.fold_in(state.key, 11 + flat))
        return state.replace(option_data=data, options=opt.mark_filled(table, g, o), learners=learners)

    def _initial_updates(self, learners, data: opt.OptionData, table: opt.OptionTable, buf, g, o, active, key):
        """The new option (g, o) learns from the data just gathered before it first runs: one DDPG
        step per transition of its initiation set, at most `option_init_updates` (DSC's
        `initialize_with_global_ddpg` steps its solver once per such transition of the global buffer)."""
        n = self.config.option_init_updates
        if self.init_updates == 0:
            return learners
        steps = jnp.where(active, jnp.minimum(data.count[g, o], n), 0)
        # As many keys as the joint program's largest count: the first n are an element's own
        # (split(key, m)[:n] == split(key, n) with partitionable Threefry, tests/test_vary.py).
        keys = jax.random.split(key, self.init_updates)

        def body(i, learner):
            tr, valid = self._relabelled_batch(data, table, buf, g, o, keys[i])
            return ddpg.update(learner, self.ddpg_config, tr, valid)[0]

        # Exactly `steps` iterations (under vmap: as many as the seed that needs most).
        learner = jax.lax.fori_loop(0, steps, body, jax.tree.map(lambda x: x[g, o], learners))
        return jax.tree.map(lambda x, y: x.at[g, o].set(y), learners, learner)


def _with_value(obj, path: list[str], value):
    """A copy of the frozen config `obj` with the field at `path` set to `value` (a traced array),
    without `__post_init__`: the concrete values were checked when the element's config was made."""
    if not path:
        return value
    new = copy.copy(obj)
    object.__setattr__(new, path[0], _with_value(getattr(obj, path[0]), path[1:], value))
    return new
