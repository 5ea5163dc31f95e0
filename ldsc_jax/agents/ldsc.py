"""The LDSC agent as pure functions over one seed's state (vmapped over seeds by the trainer).

Three levels (paper Sec. IV): a subgoal DQN chooses among the next steps of the LLM's plans
that the episode still follows, i.e. the children of its node of the subgoal tree (eq. 5-6);
an option DQN chooses among the options of that subgoal available here (eq. 7-10); the chosen option's DDPG policy acts. Skill chaining
per subgoal grows the option table (see `options.py`); the rare structural work (fitting
classifiers, creating options) runs in `structural_update`, between training chunks.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs_mjx.point_robot import EnvState, PointMazeEnv
from ldsc_jax import replay
from ldsc_jax.agents import options as opt
from ldsc_jax.agents.config import LDSCConfig
from ldsc_jax.agents.types import StepInfo
from ldsc_jax.learners import ddpg, dqn
from ldsc_jax.learners.types import SMDPTransition, Transition
from ldsc_jax.tree import MapSubgoals, SubgoalTree, TreeArrays, load_tree, resolve_tree_path


@struct.dataclass
class EnvTransition:
    """What the shared replay keeps; each option relabels the reward from next_obs."""

    obs: jax.Array
    action: jax.Array
    next_obs: jax.Array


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
    window_xy: jax.Array     # [W, 2] last W positions of this episode (ring)
    window_n: jax.Array      # positions written this episode
    ep_return: jax.Array
    ep_option_execs: jax.Array
    task: jax.Array          # int32: the instruction this episode follows
    plan_pos: jax.Array      # [P] int32: next step of each of the task's plans; -1: broken (out of order) or absent


@struct.dataclass
class LDSCState:
    """The whole training state of one seed (everything a checkpoint needs)."""

    env: EnvState
    control: Control
    learners: ddpg.DDPGState        # leaves [S, O, ...]
    option_dqn: dqn.DQNState
    subgoal_dqn: dqn.DQNState
    replay: replay.ReplayBuffer     # EnvTransition
    option_replay: replay.ReplayBuffer
    subgoal_replay: replay.ReplayBuffer
    options: opt.OptionTable
    key: jax.Array
    env_steps: jax.Array            # int32
    episodes: jax.Array             # int32
    task_success_ema: jax.Array     # [T] success rate of each task, exponential average (rate 0.1)
    task_stage: jax.Array           # int32: curriculum schedule, tasks 0..stage are being trained


def map_subgoals(env: PointMazeEnv) -> MapSubgoals:
    """The map's subgoal vocabulary in the form the tree loader checks plans against."""
    return MapSubgoals.from_spec(env.spec)


def load_env_tree(env: PointMazeEnv, path: str | None) -> SubgoalTree:
    """The subgoal tree for `env`: a file, a shipped tree's name, or (None) the map's shipped tree."""
    return load_tree(resolve_tree_path(path, env.name), map_subgoals(env), expected_map=env.name)


class LDSC:
    """Builds the pure functions of one configuration: `init`, `step`, `structural_update`.

    The baselines reuse the same machinery: `method="dsc"` has a single subgoal, the task's
    final goal (no LLM tree; the subgoal flags stay in the observation), so one skill chain
    grows backwards from it; `method="ddpg"` has only the final goal's global option, i.e.
    one DDPG learner acting every step on the task reward.

    A tree with several tasks trains them all at once: each episode draws its task
    (`config.task_schedule`), the subgoal DQN sees the task (one-hot) and only that task's
    tree edges, and options, being per subgoal, are shared by every task.
    """

    def __init__(self, config: LDSCConfig, env: PointMazeEnv, tree: SubgoalTree | None):
        self.config, self.env, self.tree = config, env, tree
        self.S = env.n_subgoals
        self.O = 1 if config.method == "ddpg" else 1 + config.max_options
        if config.method == "ldsc":
            arrays: TreeArrays = tree.to_arrays()
            plans = arrays.task_plans
            self.tree_subgoals = np.asarray(arrays.children).any(axis=0)
            self.tracked = jnp.ones(self.S, bool)
        else:  # one subgoal, the final goal: a single one-step plan
            final = np.eye(self.S, dtype=bool)[env.final_index]
            plans = np.full((1, 1, self.S), -1, np.int32)
            plans[0, 0, 0] = env.final_index
            self.tree_subgoals = final
            self.tracked = jnp.asarray(final)
        self.T = plans.shape[0]
        self.plans = jnp.asarray(plans)                                   # [T, P, L]
        self.plan_len = jnp.asarray((plans >= 0).sum(-1), jnp.int32)     # [T, P]
        self.plan_members = jnp.asarray((np.arange(self.S) == plans[..., None]).any(-2))   # [T, P, S]
        self.follow_plan = config.method == "ldsc" and (self.T > 1 if config.follow_plan is None else config.follow_plan)
        self.task_input = self.T if self.T > 1 else 0   # the subgoal DQN's task one-hot (none for one task)
        # Ending the episode off the task's plans is worth as much as never ending it.
        self.off_plan_reward = -1.0 / (1.0 - config.gamma) if config.gamma < 1 else -float(env.time_limit)
        self.requires = jnp.asarray(env.requires)
        self.obs_size = env.observation_size

    # ----------------------------------------------------------------- init
    def init(self, key: jax.Array) -> LDSCState:
        c, S, O = self.config, self.S, self.O
        k_env, k_learn, k_opt, k_sg, k_task, key = jax.random.split(key, 6)
        learners = jax.vmap(lambda k: ddpg.init(k, c.ddpg, self.obs_size, self.env.action_size))(
            jax.random.split(k_learn, S * O))
        learners = jax.tree.map(lambda x: x.reshape((S, O) + x.shape[1:]), learners)
        obs0 = jnp.zeros(self.obs_size)
        smdp_opt = SMDPTransition(obs=jnp.zeros(self.obs_size + S), action=jnp.int32(0), reward=jnp.float32(0),
                                  discount=jnp.float32(0), next_obs=jnp.zeros(self.obs_size + S),
                                  next_mask=jnp.zeros(O, bool))
        sg0 = jnp.zeros(self.obs_size + self.task_input)
        smdp_sg = SMDPTransition(obs=sg0, action=jnp.int32(0), reward=jnp.float32(0), discount=jnp.float32(0),
                                 next_obs=sg0, next_mask=jnp.zeros(S, bool))
        env_state = self.env.reset(k_env)
        stage = jnp.int32(0)
        return LDSCState(
            env=env_state, control=self._fresh_control(env_state.obs, self.draw_task(k_task, jnp.int32(0), stage)),
            learners=learners,
            option_dqn=dqn.init(k_opt, c.option_dqn, self.obs_size + S, O),
            subgoal_dqn=dqn.init(k_sg, c.subgoal_dqn, self.obs_size + self.task_input, S),
            replay=replay.init(c.replay_capacity, EnvTransition(obs0, jnp.zeros(2), obs0)),
            option_replay=replay.init(c.smdp_capacity, smdp_opt),
            subgoal_replay=replay.init(c.smdp_capacity, smdp_sg),
            options=opt.init_table(S, O, c.example_capacity, c.start_memory, self.tree_subgoals),
            key=key, env_steps=jnp.int32(0), episodes=jnp.int32(0),
            task_success_ema=jnp.zeros(self.T), task_stage=stage)

    def _fresh_control(self, obs: jax.Array, task: jax.Array) -> Control:
        W = self.config.positive_window
        f0, i0 = jnp.float32(0), jnp.int32(0)
        return Control(subgoal=jnp.int32(-1), option=jnp.int32(-1), sg_obs=obs, sg_return=f0, sg_steps=i0,
                       opt_obs=obs, opt_return=f0, opt_steps=i0, window_xy=jnp.zeros((W, 2)), window_n=i0,
                       ep_return=f0, ep_option_execs=i0, task=jnp.asarray(task, jnp.int32),
                       plan_pos=jnp.where(self.plan_len[task] > 0, 0, -1).astype(jnp.int32))

    def draw_task(self, key: jax.Array, episode: jax.Array, stage: jax.Array) -> jax.Array:
        """The task of episode number `episode` under the configured schedule."""
        if self.T == 1:
            return jnp.int32(0)
        schedule = self.config.task_schedule
        if schedule == "round_robin":
            return (episode % self.T).astype(jnp.int32)
        high = stage + 1 if schedule == "curriculum" else self.T
        return jax.random.randint(key, (), 0, high, dtype=jnp.int32)

    def curriculum_stage(self, success_ema: jax.Array, stage: jax.Array) -> jax.Array:
        """The next stage: one task further once the newest task's success average reaches the threshold."""
        mastered = success_ema[stage] >= self.config.curriculum_threshold
        return jnp.minimum(stage + mastered, self.T - 1).astype(jnp.int32)

    def begin_episode(self, state: LDSCState, key: jax.Array, task: jax.Array | None = None) -> LDSCState:
        """The state with a fresh episode (env reset, no active subgoal or option) of `task`
        (default: drawn by the schedule)."""
        env_state = self.env.reset(key)
        if task is None:
            task = self.draw_task(jax.random.fold_in(key, 1), state.episodes, state.task_stage)
        return state.replace(env=env_state, control=self._fresh_control(env_state.obs, task), key=key)

    def pending_structural(self, state: LDSCState) -> jax.Array:
        """Whether `structural_update` has work (some classifier asked for a fit)."""
        return jnp.any(state.options.needs_fit)

    # -------------------------------------------------------------- helpers
    def next_steps(self, plan_pos: jax.Array, task: jax.Array) -> jax.Array:
        """[P] the next subgoal of each plan still followed (-1 if broken or complete)."""
        pos = jnp.clip(plan_pos, 0, self.S - 1)
        step = jnp.take_along_axis(self.plans[task], pos[:, None], axis=1)[:, 0]
        return jnp.where((plan_pos >= 0) & (plan_pos < self.plan_len[task]), step, -1)

    def subgoal_mask(self, plan_pos: jax.Array, achieved: jax.Array, task: jax.Array) -> jax.Array:
        """The next steps of the task's plans still followed; once every plan is broken, the
        map's reachable subgoals (the paper's tree has no node there)."""
        steps = self.next_steps(plan_pos, task)
        mask = jnp.any(steps[:, None] == jnp.arange(self.S), axis=0) & ~achieved
        ready = ~jnp.any(self.requires & ~achieved[None, :], axis=-1) & ~achieved
        return jnp.where(jnp.any(plan_pos >= 0), mask, ready)

    def advance_plans(self, plan_pos: jax.Array, newly: jax.Array, task: jax.Array) -> jax.Array:
        """Plan positions after the subgoals `newly` were achieved: a plan whose next step was
        reached advances; one that saw another of its own steps first is broken; subgoals
        outside a plan leave it as it is (optional detours are allowed)."""
        steps = self.next_steps(plan_pos, task)
        hit_next = (steps >= 0) & newly[jnp.maximum(steps, 0)]
        others = newly[None, :] & self.plan_members[task] & (jnp.arange(self.S) != steps[:, None])
        broken = (plan_pos >= 0) & jnp.any(others, axis=1)
        return jnp.where(broken, -1, plan_pos + hit_next).astype(jnp.int32)

    def subgoal_input(self, obs: jax.Array, task: jax.Array) -> jax.Array:
        return jnp.concatenate([obs, jax.nn.one_hot(task, self.T)]) if self.task_input else obs

    def option_input(self, obs: jax.Array, g: jax.Array) -> jax.Array:
        return jnp.concatenate([obs, jax.nn.one_hot(g, self.S)])

    @staticmethod
    def _choose(q: jax.Array, mask: jax.Array, eps: jax.Array, key: jax.Array, explore: bool) -> jax.Array:
        greedy = dqn.masked_argmax(q, mask)
        if not explore:
            return greedy
        k_e, k_c = jax.random.split(key)
        rand = jax.random.categorical(k_c, jnp.where(mask, 0.0, -jnp.inf)).astype(jnp.int32)
        return jnp.where(jax.random.uniform(k_e) < eps, jnp.where(mask.any(), rand, 0), greedy)

    # ----------------------------------------------------------------- step
    def step(self, state: LDSCState, learn: bool = True, explore: bool = True) -> tuple[LDSCState, StepInfo]:
        """One env step of one seed: decide (if needed), act, learn, and bookkeep."""
        c, env, S = self.config, self.env, self.S
        ctl, table = state.control, state.options
        key, k_sg, k_opt, k_act, k_b1, k_b2, k_b3, k_b4, k_reset, k_task = jax.random.split(state.key, 10)
        obs, xy, flags = state.env.obs, state.env.obs[:2], state.env.achieved
        task = ctl.task

        # Subgoal level: choose among the tree node's children when no subgoal is active.
        need_sg = ctl.subgoal < 0
        sg_mask = self.subgoal_mask(ctl.plan_pos, flags, task)
        g_new = self._choose(dqn.q_values(state.subgoal_dqn.params, self.subgoal_input(obs, task)), sg_mask,
                             dqn.epsilon(state.subgoal_dqn, c.subgoal_dqn), k_sg, explore)
        g = jnp.where(need_sg, g_new, ctl.subgoal)
        subgoal_dqn = state.subgoal_dqn.replace(n_decisions=state.subgoal_dqn.n_decisions + need_sg)
        if learn:
            table = opt.record_subgoal_start(table, g, xy, need_sg)
        sg_obs = jnp.where(need_sg, obs, ctl.sg_obs)
        sg_return = jnp.where(need_sg, 0.0, ctl.sg_return)
        sg_steps = jnp.where(need_sg, 0, ctl.sg_steps)

        # Option level: choose among the subgoal's available options (eq. 7-8).
        init = opt.in_initiation(table, xy)
        term = opt.termination(init, flags)
        need_opt = need_sg | (ctl.option < 0)
        avail = opt.available(table, init, term, g)
        o_new = self._choose(dqn.q_values(state.option_dqn.params, self.option_input(obs, g)), avail,
                             dqn.epsilon(state.option_dqn, c.option_dqn), k_opt, explore)
        o = jnp.where(need_opt, o_new, ctl.option)
        option_dqn = state.option_dqn.replace(n_decisions=state.option_dqn.n_decisions + need_opt)
        opt_obs = jnp.where(need_opt, obs, ctl.opt_obs)
        opt_return = jnp.where(need_opt, 0.0, ctl.opt_return)
        opt_steps = jnp.where(need_opt, 0, ctl.opt_steps)

        # Action level: the option's DDPG policy (OU noise while training).
        learner = jax.tree.map(lambda x: x[g, o], state.learners)
        action, acted = ddpg.act(learner, c.ddpg, obs, k_act, explore)
        learners = state.learners.replace(ou_noise=state.learners.ou_noise.at[g, o].set(acted.ou_noise),
                                          epsilon=state.learners.epsilon.at[g, o].set(acted.epsilon))

        env_next = env.step(state.env, action)
        next_obs, next_xy, next_flags = env_next.obs, env_next.obs[:2], env_next.achieved
        window_xy = ctl.window_xy.at[ctl.window_n % c.positive_window].set(next_xy)
        window_n = ctl.window_n + 1

        g_done = next_flags[g]
        progressed = jnp.any((next_flags != flags) & self.tracked)
        next_init = opt.in_initiation(table, next_xy)
        next_term = opt.termination(next_init, next_flags)
        reached = next_term[g, o]
        opt_steps = opt_steps + 1
        limit = jnp.where(o == 0, c.global_option_steps, c.option_timeout)
        timed_out = (opt_steps >= limit) & ~reached
        opt_end = reached | timed_out | progressed | env_next.done
        sg_end = progressed | env_next.done

        plan_pos = self.advance_plans(ctl.plan_pos, next_flags & ~flags, task)
        completed = jnp.any((plan_pos >= 0) & (plan_pos == self.plan_len[task]))
        success = env_next.terminated & completed if self.follow_plan else env_next.terminated
        task_reward = env_next.reward
        if self.follow_plan:
            task_reward = jnp.where(env_next.terminated & ~completed, self.off_plan_reward, task_reward)

        gamma = c.gamma
        option_reward = jnp.where(g_done, 0.0, -1.0)
        opt_return = opt_return + gamma ** (opt_steps - 1).astype(jnp.float32) * option_reward
        sg_steps = sg_steps + 1
        sg_return = sg_return + gamma ** (sg_steps - 1).astype(jnp.float32) * task_reward

        if learn:
            # Shared replay of env transitions; every option relabels it with its own reward.
            buf = replay.add(state.replay, EnvTransition(obs, action, next_obs))
            ready = replay.can_sample(buf, c.ddpg.batch_size).astype(jnp.float32)
            learners = self._update_learner(learners, table, buf, g, o, k_b1, ready)
            learners = self._update_learner(learners, table, buf, g, jnp.int32(0), k_b2, ready * (o != 0))

            # Option DQN: SMDP transition at the end of each option execution (eq. 10).
            next_avail = opt.available(table, next_init, next_term, g)
            opt_terminal = g_done | env_next.terminated
            opt_tr = SMDPTransition(obs=self.option_input(opt_obs, g), action=o, reward=opt_return,
                                    discount=jnp.where(opt_terminal, 0.0, gamma ** opt_steps.astype(jnp.float32)),
                                    next_obs=self.option_input(next_obs, g), next_mask=next_avail)
            option_replay = replay.add(state.option_replay, opt_tr, opt_end)
            batch, w = replay.sample(option_replay, k_b3, c.option_dqn.batch_size)
            option_dqn, _ = dqn.update(option_dqn, c.option_dqn, batch,
                                       w * opt_end * replay.can_sample(option_replay, c.option_dqn.batch_size))

            # Subgoal DQN: SMDP transition whenever the node of the tree changes or the episode ends (eq. 6).
            sg_tr = SMDPTransition(obs=self.subgoal_input(sg_obs, task), action=g, reward=sg_return,
                                   discount=jnp.where(env_next.terminated, 0.0, gamma ** sg_steps.astype(jnp.float32)),
                                   next_obs=self.subgoal_input(next_obs, task),
                                   next_mask=self.subgoal_mask(plan_pos, next_flags, task))
            subgoal_replay = replay.add(state.subgoal_replay, sg_tr, sg_end)
            batch, w = replay.sample(subgoal_replay, k_b4, c.subgoal_dqn.batch_size)
            subgoal_dqn, _ = dqn.update(subgoal_dqn, c.subgoal_dqn, batch,
                                        w * sg_end * replay.can_sample(subgoal_replay, c.subgoal_dqn.batch_size))

            table = self._collect_examples(table, ctl, g, o, xy, next_xy, window_xy, window_n, init, next_init,
                                           g_done & ~flags[g], reached, timed_out, opt_end, opt_obs)
        else:
            buf, option_replay, subgoal_replay = state.replay, state.option_replay, state.subgoal_replay

        ep_return = ctl.ep_return + env_next.reward
        ep_execs = ctl.ep_option_execs + opt_end
        done = env_next.done
        info = StepInfo(episode_done=done, episode_return=ep_return, success=success,
                        episode_steps=env_next.steps, subgoals_reached=jnp.sum(next_flags),
                        options_in_use=jnp.sum(table.trained[:, 1:]), option_executions=ep_execs,
                        subgoal=g, option=o, xy=next_xy, task=task)

        # Task schedule: per-task success averages, the curriculum stage, the next episode's task.
        ema = state.task_success_ema
        ema = ema.at[task].add(jnp.where(done, 0.1 * (success - ema[task]), 0.0))
        stage = self.curriculum_stage(ema, state.task_stage)
        next_task = self.draw_task(k_task, state.episodes + 1, stage)

        # Episode end: reset the env and the control state; clear the per-episode hit latches.
        fresh_env = env.reset(k_reset)
        env_after = jax.tree.map(lambda a, b: jnp.where(done, a, b), fresh_env, env_next)
        cont = Control(subgoal=jnp.where(sg_end, -1, g), option=jnp.where(opt_end, -1, o), sg_obs=sg_obs,
                       sg_return=sg_return, sg_steps=sg_steps, opt_obs=opt_obs, opt_return=opt_return,
                       opt_steps=opt_steps, window_xy=window_xy, window_n=window_n, ep_return=ep_return,
                       ep_option_execs=ep_execs, task=task, plan_pos=plan_pos)
        control = jax.tree.map(lambda a, b: jnp.where(done, a, b), self._fresh_control(env_after.obs, next_task), cont)
        table = table.replace(hit_latch=table.hit_latch & ~done)
        new_state = state.replace(env=env_after, control=control, learners=learners, option_dqn=option_dqn,
                                  subgoal_dqn=subgoal_dqn, replay=buf, option_replay=option_replay,
                                  subgoal_replay=subgoal_replay, options=table, key=key,
                                  env_steps=state.env_steps + 1, episodes=state.episodes + done,
                                  task_success_ema=ema, task_stage=stage)
        return new_state, info

    def _update_learner(self, learners, table, buf, g, o, key, weight):
        """One DDPG step of option (g, o) on a relabelled batch from the shared replay."""
        c = self.config
        batch, w = replay.sample(buf, key, c.ddpg.batch_size)
        achieved_g = batch.next_obs[:, 7 + g] > 0.5
        done = opt.termination_of(table, g, o, batch.next_obs[:, :2], achieved_g)
        tr = Transition(obs=batch.obs, action=batch.action, reward=jnp.where(done, 0.0, -1.0),
                        discount=jnp.where(done, 0.0, c.gamma), next_obs=batch.next_obs)
        learner = jax.tree.map(lambda x: x[g, o], learners)
        learner, _ = ddpg.update(learner, c.ddpg, tr, w * weight)
        return jax.tree.map(lambda x, y: x.at[g, o].set(y), learners, learner)

    def _collect_examples(self, table, ctl, g, o, xy, next_xy, window_xy, window_n, init, next_init,
                          g_hit, reached, timed_out, opt_end, opt_obs):
        """Classifier examples: gestation hits of the frontier option, and the initiation period."""
        c, W = self.config, self.config.positive_window
        # Gestation (DSC): while the global option runs, the frontier option's termination
        # region is entered -> the last W positions before the hit are positives.
        u = table.frontier[g]
        uu = jnp.maximum(u, 0)
        parent = jnp.maximum(uu - 1, 0)
        entered = jnp.where(uu == 1, g_hit, ~init[g, parent] & next_init[g, parent])
        hit = (o == 0) & (u >= 1) & entered & ~table.hit_latch[g, uu] & (table.hits[g, uu] < c.gestation)
        recent = jnp.arange(W) < jnp.minimum(window_n, W)
        # Initiation period: a success adds its start and visited positions as positives,
        # a timeout adds its start as a negative.
        in_period = (o >= 1) & table.trained[g, o] & (table.init_execs[g, o] < c.initiation_period) & opt_end
        success = in_period & reached
        failure = in_period & timed_out
        slot = jnp.where(hit, uu, o)
        pts = jnp.concatenate([window_xy, opt_obs[None, :2]])
        positive = jnp.concatenate([jnp.ones(W, bool), ~failure[None]])
        valid = jnp.concatenate([recent & (hit | success), (success | failure)[None]])
        table = opt.add_examples(table, g, slot, pts, positive, valid)
        hits = table.hits.at[g, uu].add(hit)
        period_done = table.init_execs[g, o] + in_period
        return table.replace(
            hits=hits, hit_latch=table.hit_latch.at[g, uu].set(table.hit_latch[g, uu] | hit),
            needs_fit=table.needs_fit.at[g, uu].set(table.needs_fit[g, uu] | (hit & (hits[g, uu] >= c.gestation)))
            .at[g, o].set(table.needs_fit[g, o] | success | failure),
            init_execs=table.init_execs.at[g, o].set(period_done),
            executions=table.executions.at[g, o].add(opt_end),
            successes=table.successes.at[g, o].add(opt_end & reached))

    # ------------------------------------------------------ structural work
    def structural_update(self, state: LDSCState) -> LDSCState:
        """Fit the classifiers that asked for it; turn finished gestations into options.

        A newly trained option copies the global learner of its subgoal (actor, critic and
        targets; fresh optimiser and noise) and the next slot of the chain starts gestating,
        unless the new initiation set already holds `chain_coverage` of the positions from
        which the subgoal was chosen, or the subgoal's option budget is spent.
        """
        c, S, O = self.config, self.S, self.O
        table = state.options
        fitted = opt.fit_all(table, c.classifier)
        refit = table.needs_fit & fitted.fitted
        clf = jax.tree.map(lambda new, old: jnp.where(refit.reshape(refit.shape + (1,) * (new.ndim - 2)), new, old),
                           fitted, table.classifier)
        newly = refit & ~table.trained
        trained = table.trained | newly
        frontier_slot = jnp.maximum(table.frontier, 0)
        finished = newly[jnp.arange(S), frontier_slot] & (table.frontier >= 1)
        cover = opt.coverage(table, clf)[jnp.arange(S), frontier_slot]
        nxt = frontier_slot + 1
        stop = (cover >= c.chain_coverage) | (nxt >= O)
        frontier = jnp.where(finished, jnp.where(stop, -1, nxt), table.frontier).astype(jnp.int32)
        created = table.created | (jax.nn.one_hot(nxt, O, dtype=bool) & (finished & ~stop)[:, None])

        fresh = jax.vmap(jax.vmap(lambda k: ddpg.init(k, c.ddpg, self.obs_size, self.env.action_size)))(
            jax.random.split(jax.random.fold_in(state.key, 7), S * O).reshape(S, O, -1))
        glob = jax.tree.map(lambda x: jnp.broadcast_to(x[:, :1], x.shape), state.learners)
        copied = fresh.replace(actor_params=glob.actor_params, critic_params=glob.critic_params,
                               target_actor_params=glob.target_actor_params,
                               target_critic_params=glob.target_critic_params)
        sel = lambda new, old: jnp.where(newly.reshape(newly.shape + (1,) * (new.ndim - 2)), new, old)
        learners = jax.tree.map(sel, copied, state.learners)
        table = table.replace(classifier=clf, trained=trained, frontier=frontier, created=created,
                              needs_fit=jnp.zeros_like(table.needs_fit),
                              created_at=jnp.where(newly, state.env_steps, table.created_at))
        return state.replace(options=table, learners=learners)
