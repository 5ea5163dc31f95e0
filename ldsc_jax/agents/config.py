"""Configuration (frozen dataclasses): what a run trains (`ExperimentConfig`: method, map, tree,
episode length) and the agents' own settings (`LDSCConfig` for ldsc, dsc and ddpg;
`OptionCriticConfig`, `SoftOptionCriticConfig`); their JSON form (`config_to_dict`; saved
configs are read back by `ldsc_jax.formats.config_from_dict`) and command-line overrides
(`apply_overrides`)."""

from __future__ import annotations

import dataclasses
import json
from typing import Any, Sequence

from config_fields import check, kind, setting, settings
from envs_mjx.point_robot import PhysicsConfig
from ldsc_jax import json_text
from ldsc_jax.agents.methods import METHODS, get_method
from ldsc_jax.agents.option_critic import OptionCriticConfig
from ldsc_jax.agents.soft_option_critic import SoftOptionCriticConfig
from ldsc_jax.classifiers import ClassifierConfig
from ldsc_jax.learners.ddpg import DDPGConfig
from ldsc_jax.learners.dqn import DQNConfig


TASK_SCHEDULES = ("uniform", "round_robin", "curriculum")
OPTION_UPDATES = ("executing", "all")
LEARNER_UPDATES = ("gather", "in_place")
CHAIN_RULES = ("coverage", "start")
# DSC-ICLR's default run (SkillChainingAgentClass.py: 200 episodes of up to 1,000 steps): the
# length its exploration schedules were set for.
DSC_RUN_STEPS = 200_000


@dataclasses.dataclass(frozen=True)
class LDSCConfig:
    """LDSC: a subgoal DQN over the LLM's tree, an option DQN per subgoal, DDPG option policies.

    Defaults follow the paper (Table II) and, where it is silent, Deep Skill Chaining's public
    code (shared/reference/DSC_NOTES.md); docs/ALGORITHM.md lists every choice.

    How a sweep varies each setting: schedule_steps is data (the agent reads only the schedules
    it stretches, which each element's agent computes on the host, from its schedule_steps, else
    its run's step budget). Counts that set a shape are data padded to the joint program's
    largest (JointPadding): gestation (hits recorded), option_timeout and global_option_steps
    (steps recorded per execution), option_init_updates (keys drawn, of which an element uses its
    own first ones). option_init_q is a program: null (the best value of the triggering options)
    is other code than a number, and a setting has one kind.
    """

    # Learned options per subgoal (goal option + chain), besides the global one: the fixed
    # capacity of DSC's uncapped chain (E-Maze's chains use at most 6; docs/ALGORITHM.md).
    max_options: int = setting(8, "int >= 1")
    # T0: steps before a learned option times out (DSC-ICLR).
    option_timeout: int = setting(100, "int >= 1", varies="data")
    # The global option acts for one step (Algorithm 1: T = 1).
    global_option_steps: int = setting(1, "int >= 1", varies="data")
    # Subgoal hits before an option gets its classifier (3 in DSC; 5 per the LDSC figures).
    gestation: int = setting(5, "int >= 1", varies="data")
    positive_window: int = setting(20, "int >= 1")  # positions before each hit that become positive examples
    # Executions after creation that refine the classifier (DSC-ICLR).
    initiation_period: int = setting(2, "int >= 1", varies="data")
    example_capacity: int = setting(256, "int >= 1")  # classifier examples kept per option (ring buffer)
    start_memory: int = setting(8, "int >= 1")  # recent subgoal-selection positions per subgoal (chain stop rule)
    # Chaining stops once an option's initiation set holds this fraction of them.
    chain_coverage: float = setting(0.5, "(0, 1]", varies="data")
    # "start" (Algorithm 1: a chain grows while s_0 lies in no option's I; DSC's start-state stop):
    # a gestation hit counts only in a pursuit that began outside every learned option of its
    # subgoal, and a chain grows until no pursuit does or its slots are spent; "coverage": the stop
    # above (chain_coverage of the last start_memory selection positions).
    chain_rule: str = setting("start", CHAIN_RULES)
    # Env transitions per seed, shared by all option learners (relabelled).
    replay_capacity: int = setting(100_000, "int >= 1")
    smdp_capacity: int = setting(10_000, "int >= 1")  # SMDP transitions per seed for each DQN
    gamma: float = setting(0.99, "(0, 1]", varies="data")
    # Exploration schedules (option/subgoal DQN epsilon, DDPG noise decay) are given at DSC's
    # scale and stretched by schedule_steps / DSC_RUN_STEPS; None: by the run's step budget
    # (episodes x time limit, at most max_steps), which a run passes to its agent; an agent
    # built without one keeps them as given.
    schedule_steps: int | None = setting(None, "null or int >= 1", varies="data")
    # Option DQN: a transition from every step of an execution in the initiation set (DSC).
    intra_option: bool = setting(True, "bool")
    # A new option's value; None: the max value of the options that triggered it (DSC).
    option_init_q: float | None = setting(0.0, "null or finite")
    # DDPG steps per env step: "executing" (the running option and its subgoal's global one,
    # DSC-ICLR) or "all" (every trained option whose initiation set holds s).
    option_updates: str = setting("executing", OPTION_UPDATES)
    # How a step's DDPG learners are updated in their slots: "gather" (each gathered out of the
    # stacked slots, updated and scattered back) or "in_place" (Adam and the targets updated where
    # they lie by a Pallas kernel; the same to rounding, for a GPU: off one it runs in Pallas's
    # interpret mode, for tests; not with a BatchNorm actor; docs/PERFORMANCE.md).
    option_learner_update: str = setting("gather", LEARNER_UPDATES)
    # Transitions remembered per option learner (None: replay_capacity).
    option_memory: int | None = setting(None, "null or int >= 1")
    # A global learner's batch share drawn from the transitions that reached its subgoal (a
    # diagnostic; DSC samples its global replay uniformly: 0).
    global_success_share: float = setting(0.0, "[0, 1]")
    # A new option's DDPG steps on its initiation set's data before it first runs (DSC: one per
    # such transition; capped here; 0: none).
    option_init_updates: int = setting(1000, "int >= 0", varies="data")
    # The subgoal's global noise scale decays on every step of any of its options (DSC's
    # execute_option_in_mdp); False: only while it acts.
    global_noise_every_step: bool = setting(True, "bool")
    # A global option's actor takes no step before its subgoal is first chosen (its critic learns
    # from the start; DSC: both do; docs/RESULTS.md, "Point Maze").
    global_actor_waits: bool = setting(True, "bool")
    # With global_actor_waits: goal-option hits before the actor steps (gestation: all; 0: until
    # its subgoal is first chosen).
    global_actor_wait_hits: int = setting(0, "int >= 0", varies="data")
    # Several tasks (instructions) in one tree file: which task each episode trains on.
    # "uniform" draw, "round_robin" by episode, "curriculum" (file order, see below).
    task_schedule: str = setting("uniform", TASK_SCHEDULES)
    # Curriculum: a task is mastered once its success EMA (rate 0.1) reaches this.
    curriculum_threshold: float = setting(0.9, "(0, 1]", varies="data")
    # Success needs one of the task's plans followed; None: only with several tasks.
    follow_plan: bool | None = setting(None, "null or bool")
    ddpg: DDPGConfig = DDPGConfig()
    option_dqn: DQNConfig = DQNConfig()
    subgoal_dqn: DQNConfig = DQNConfig(eps_linear_steps=150)  # at DSC's scale: a quarter of 200 episodes x ~3 decisions
    classifier: ClassifierConfig = ClassifierConfig()

    def __post_init__(self):
        check(self)
        if self.example_capacity < self.positive_window + 1:
            raise ValueError(f"LDSCConfig.example_capacity ({self.example_capacity}) must exceed "
                             f"positive_window ({self.positive_window})")
        if self.replay_capacity < self.ddpg.batch_size:
            raise ValueError("LDSCConfig.replay_capacity must be at least the DDPG batch size")
        if self.option_learner_update == "in_place" and self.ddpg.actor_norm == "batch":
            raise ValueError("LDSCConfig.option_learner_update=in_place does not update a BatchNorm actor's "
                             "running averages: set ddpg.actor_norm to layer or none, or option_learner_update=gather")
        if self.smdp_capacity < max(self.option_timeout, self.global_option_steps):
            raise ValueError(f"LDSCConfig.smdp_capacity ({self.smdp_capacity}) must hold one whole option "
                             f"execution (option_timeout = {self.option_timeout})")

    def schedule_length(self, run_steps: int | None = None) -> int | None:
        """The env steps the exploration schedules stretch over: `schedule_steps` if given, else
        `run_steps` (the run's step budget); None: neither, the schedules stay at DSC's scale."""
        return self.schedule_steps if self.schedule_steps is not None else run_steps

    def schedule_scale(self, run_steps: int | None = None) -> float:
        """The factor that stretches DSC's exploration schedules to `schedule_length`."""
        steps = self.schedule_length(run_steps)
        return 1.0 if steps is None else steps / DSC_RUN_STEPS

    def scaled_learners(self, run_steps: int | None = None) -> tuple[DDPGConfig, DQNConfig, DQNConfig]:
        """(ddpg, option_dqn, subgoal_dqn) with their exploration schedules stretched by `schedule_scale`."""
        f = self.schedule_scale(run_steps)
        stretch = lambda dqn: dataclasses.replace(dqn, eps_linear_steps=max(1, round(dqn.eps_linear_steps * f)))
        ddpg = dataclasses.replace(self.ddpg, eps_decay=self.ddpg.eps_decay / f,
                                   eps_decay_option=self.ddpg.eps_decay_option / f)
        return ddpg, stretch(self.option_dqn), stretch(self.subgoal_dqn)


@dataclasses.dataclass(frozen=True)
class ExperimentConfig:
    """What one run trains: a method on a map (with a subgoal tree for LDSC), and the agents'
    settings. Each method's agent reads one section (`Method.config_section`): ldsc, dsc and ddpg
    `agent`, option_critic `option_critic` and soft_option_critic `soft_option_critic`."""

    method: str = setting("ldsc", tuple(METHODS), varies="run")  # a name of ldsc_jax.agents.methods.METHODS
    map: str = setting("point_maze", "text", varies="run")       # shipped map name or layout-file path
    tree: str | None = setting(None, "null or text", varies="run")  # subgoal-tree JSON; None: the map's shipped one
    # Episode length override (None: the map's own); a joint program already holds each map's.
    time_limit: int | None = setting(None, "null or int >= 1", varies="data")
    physics: PhysicsConfig = PhysicsConfig()   # MJX settings of the point robot (envs_mjx.point_robot)
    agent: LDSCConfig = LDSCConfig()
    option_critic: OptionCriticConfig = OptionCriticConfig()
    soft_option_critic: SoftOptionCriticConfig = SoftOptionCriticConfig()

    def __post_init__(self):
        check(self)

    @classmethod
    def of(cls, **fields) -> "ExperimentConfig":
        """An experiment from flat fields: its own (method, map, tree, time_limit, physics and the
        Option-Critics' sections) and any of `LDSCConfig`'s, e.g. `ExperimentConfig.of(map="key_room",
        gestation=3)`, on the method's own settings (`method_config`)."""
        agent = {k: v for k, v in fields.items() if k not in EXPERIMENT_FIELDS}
        unknown = set(agent) - {f.name for f in dataclasses.fields(LDSCConfig)}
        if unknown:
            raise TypeError(f"ExperimentConfig.of: unknown fields {', '.join(sorted(unknown))}")
        base = method_config(cls(**{k: v for k, v in fields.items() if k in EXPERIMENT_FIELDS}))
        return dataclasses.replace(base, agent=dataclasses.replace(base.agent, **agent))


# The experiment's own fields, beside its `agent`.
EXPERIMENT_FIELDS = tuple(f.name for f in dataclasses.fields(ExperimentConfig) if f.name != "agent")


# ---------------------------------------------------------------- how settings vary

def setting_kinds(cls=None) -> dict[str, str]:
    """{key: kind} of every setting, keyed as --set takes it ("gestation", "ddpg.actor_lr",
    "physics.timestep", "time_limit"), its kind as its field declares it (`config_fields.KINDS`):
    "data" (a number the computation reads: its values are per-element data of one program),
    "program" (each value is a program of its own) or "run" (chosen by the sweep's own options)."""
    return {setting_key(path): kind(field) for path, field, _ in settings(cls or ExperimentConfig)}


def setting_key(path: tuple[str, ...]) -> str:
    """The --set key of the setting at `path` (field names from ExperimentConfig): the agent's unprefixed."""
    return ".".join(path[1:] if path[0] == "agent" else path)


def agent_values(agent: LDSCConfig) -> dict[str, Any]:
    """{key: value} of every setting of an agent config, keyed as --set takes it."""
    out = {}
    for field in dataclasses.fields(agent):
        value = getattr(agent, field.name)
        if dataclasses.is_dataclass(value):
            out.update({f"{field.name}.{f.name}": getattr(value, f.name) for f in dataclasses.fields(value)})
        else:
            out[field.name] = value
    return out


def data_differences(agents: Sequence[LDSCConfig]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(data keys, program keys): the settings whose values differ between `agents`, by their kind."""
    kinds = setting_kinds()
    values = [agent_values(a) for a in agents]
    differ = [k for k in values[0] if any(v[k] != values[0][k] for v in values[1:])]
    return (tuple(k for k in differ if kinds[k] == "data"), tuple(k for k in differ if kinds[k] != "data"))


# ---------------------------------------------------------------- JSON form and overrides

class OverrideError(ValueError):
    """A `--set KEY=VALUE` that names no field or gives a value of the wrong type."""


def config_to_dict(config: ExperimentConfig) -> dict[str, Any]:
    """The config as JSON-ready nested dicts (what config.json and checkpoints keep)."""
    return dataclasses.asdict(config)


def apply_overrides(config: ExperimentConfig, overrides: Sequence[str]) -> ExperimentConfig:
    """`key=value` or `section.key=value` (e.g. `ddpg.actor_lr=3e-4`) applied to a frozen config;
    OverrideError (naming the item) for an unknown field or a value of the wrong type. The
    agent's fields need no `agent.` prefix: `gestation=3` is `agent.gestation=3`."""
    for item in overrides:
        if "=" not in item:
            raise OverrideError(f"--set {item!r}: expected KEY=VALUE, e.g. --set gestation=3")
        key, raw = item.split("=", 1)
        value = _json_or_text(raw)
        parts = key.split(".")
        if parts[0] not in (*EXPERIMENT_FIELDS, "agent"):
            parts = ["agent", *parts]
        try:
            config = _replace_path(config, parts, tuple(value) if isinstance(value, list) else value, item)
        except OverrideError:
            raise
        except (TypeError, ValueError) as err:
            raise OverrideError(f"--set {item!r}: {err}") from None
    return config


def method_config(config: ExperimentConfig, overrides: Sequence[str] = ()) -> ExperimentConfig:
    """`config` with its method's own settings (`Method.settings`, e.g. DDPG's constant noise) and then
    `overrides` applied: how a new run's settings are made from the shared defaults."""
    return apply_overrides(config, (*get_method(config.method).settings, *overrides))


def _replace_path(obj, parts: list[str], value, item: str):
    names = {f.name for f in dataclasses.fields(obj)}
    if parts[0] not in names:
        if isinstance(obj, LDSCConfig):       # reached through the implicit `agent.`: list both levels
            names |= set(EXPERIMENT_FIELDS)
        raise OverrideError(f"--set {item!r}: unknown field {parts[0]!r}; fields are {', '.join(sorted(names))}")
    if len(parts) > 1:
        child = getattr(obj, parts[0])
        if not dataclasses.is_dataclass(child):
            raise OverrideError(f"--set {item!r}: {parts[0]!r} is not a config section")
        value = _replace_path(child, parts[1:], value, item)
    else:
        field = next(f for f in dataclasses.fields(obj) if f.name == parts[0])
        if value is None and "None" in str(field.type):
            return dataclasses.replace(obj, **{parts[0]: None})
        value = _coerce(getattr(obj, parts[0]), value, item)
    return dataclasses.replace(obj, **{parts[0]: value})


def _coerce(current, value, item: str):
    """`value` in the type of the field's default (`current`), or OverrideError saying what is expected."""
    if current is None or dataclasses.is_dataclass(current):
        return value
    if isinstance(current, tuple):
        if isinstance(value, str):
            value = tuple(_json_or_text(v.strip()) for v in value.strip("()[]").split(",") if v.strip())
        if not isinstance(value, tuple) or not all(_same_kind(current[0] if current else v, v) for v in value):
            kind = type(current[0]).__name__ if current else "value"
            raise OverrideError(f"--set {item!r}: expected a list of {kind}s, e.g. [{', '.join(map(str, current))}]")
        return value
    if not _same_kind(current, value):
        name = type(current).__name__
        raise OverrideError(f"--set {item!r}: expected {'an' if name[0] in 'aeiou' else 'a'} {name}, e.g. {current!r}")
    return float(value) if isinstance(current, float) else value


def _json_or_text(text: str):
    """`text` decoded as JSON (a number, list, true, null...), or the text itself."""
    try:
        return json_text.loads(text)
    except json.JSONDecodeError:
        return text


def _same_kind(current, value) -> bool:
    if isinstance(current, bool) or isinstance(value, bool):
        return isinstance(current, bool) and isinstance(value, bool)
    if isinstance(current, float):
        return isinstance(value, (int, float))
    return isinstance(value, type(current))
