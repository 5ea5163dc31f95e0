"""The grid program: maps and methods as data, one compiled batch of (map, method, seed) elements."""

import dataclasses
import json

import jax
import numpy as np
import pytest

import envs_mjx
from envs_mjx.point_robot import PARKED
from ldsc_jax.agents.config import ExperimentConfig, apply_overrides
from ldsc_jax.train import JointTrainer
from tests.test_envs import waypoint_run

TINY = ("ddpg.hidden=[16,16]", "replay_capacity=2000", "smdp_capacity=500", "ddpg.batch_size=16", "gestation=1",
        "option_init_updates=20")
CELLS = (("key_room", "ldsc"), ("far_key", "dsc"), ("key_room", "ddpg"))
CHUNK, CHUNKS, SEEDS = 50, 4, 2


def cell(map_name: str, method: str, time_limit: int = 60, *overrides: str) -> ExperimentConfig:
    return apply_overrides(ExperimentConfig(method=method, map=map_name, time_limit=time_limit), (*TINY, *overrides))


def leaves(tree, rows):
    return [(jax.tree_util.keystr(path), np.asarray(x)[rows]) for path, x in jax.tree_util.tree_flatten_with_path(tree)[0]]


@pytest.fixture(scope="module")
def grids():
    """The whole grid, and a grid of the same shape holding only key_room/ldsc (every cell that
    cell), each trained CHUNKS chunks (options get created: gestation 1)."""
    out = {}
    full = JointTrainer([cell(*c) for c in CELLS], SEEDS, chunk_steps=CHUNK)
    alone = JointTrainer([cell(*CELLS[0])] * len(CELLS), SEEDS, chunk_steps=CHUNK, padding=full.padding)
    for name, trainer in (("full", full), ("alone", alone)):
        state, logs = trainer.init(jax.random.PRNGKey(0)), []
        for _ in range(CHUNKS):
            state, log = trainer.train_chunk(state)
            logs += log.rows()
        out[name] = (trainer, state, logs, trainer.evaluate_many(state, jax.random.PRNGKey(5), 2))
    return out


def test_padded_map_steps_like_its_own():
    """far_key padded (parked walls, never-achievable subgoals, repeated starts) and bound to its
    own params moves, achieves and ends as the plain map on the scripted key-then-door route;
    padding subgoals stay unset."""
    plain = envs_mjx.make("far_key")
    padding = envs_mjx.Padding(walls=len(plain.spec.walls) + 5, subgoals=plain.n_subgoals + 2, starts=3)
    padded = envs_mjx.make("far_key", padding=padding)
    assert padded.n_subgoals == plain.n_subgoals + 2 and padded.observation_size == plain.observation_size + 2
    bound = padded.bind(padded.params)
    key, door = plain.subgoal_positions
    a, b = (waypoint_run(env, [door, key, door]) for env in (plain, bound))
    n = plain.n_subgoals
    np.testing.assert_allclose(b["xy"], a["xy"], atol=1e-4)
    np.testing.assert_array_equal(b["achieved"][:, :n], a["achieved"])
    np.testing.assert_array_equal(b["done"], a["done"])
    assert a["terminated"].any() and not b["achieved"][:, n:].any()
    # A padding subgoal is not achievable even standing on it.
    at = padded.update_achieved(jax.numpy.asarray([PARKED, PARKED]), jax.numpy.zeros(padded.n_subgoals, bool))
    assert not np.asarray(at).any()


def test_grid_element_does_not_depend_on_the_rest_of_the_batch(grids):
    """key_room/ldsc's seeds give bitwise the same states, episodes and evaluations (options
    created, filled and trained included) whether the batch holds the whole grid (far_key dsc and
    key_room ddpg beside them) or only that cell."""
    full_trainer, full, full_logs, full_eval = grids["full"]
    _, alone, alone_logs, alone_eval = grids["alone"]
    rows = np.flatnonzero(full_trainer.element_cell == 0)
    assert rows.tolist() == [0, 1] and full_trainer.seed_numbers.tolist() == [0, 1, 0, 1, 0, 1]
    for (path, a), (_, b) in zip(leaves(full, rows), leaves(alone, rows)):
        np.testing.assert_array_equal(a, b, err_msg=path)
    assert int(np.asarray(full.options.trained)[rows].sum()) > 2 * full_trainer.agent.S   # options were created
    pick = lambda logs: [r for r in logs if r["seed"] in rows]
    assert pick(full_logs) == pick(alone_logs) and pick(full_logs)
    for key in full_eval:
        np.testing.assert_array_equal(full_eval[key][rows], alone_eval[key][rows], err_msg=key)


def test_methods_are_data_in_one_program(grids):
    """In one batch: DDPG keeps only its global options; DSC chains only toward the final goal;
    LDSC gestates an option for every subgoal of its tree."""
    trainer, state, _, _ = grids["full"]
    created = np.asarray(state.options.created)           # [elements, S, O]
    frontier0 = trainer.cell_agents[2].problem.option_slots
    final = trainer.cell_agents[0].env.final_index
    ldsc, dsc, ddpg = (np.flatnonzero(trainer.element_cell == c) for c in range(3))
    assert int(frontier0) == 1 and not created[ddpg][:, :, 1:].any()
    assert created[dsc][:, final, 1].all() and not np.delete(created[dsc][:, :, 1:], final, axis=1).any()
    assert created[ldsc][:, :, 1].all()
    assert trainer.agent.O == 1 + trainer.config.agent.max_options


def test_grid_refuses_cells_it_cannot_batch():
    with pytest.raises(ValueError, match="own agent"):
        JointTrainer([cell("key_room", "ldsc"), cell("key_room", "option_critic")], 1)
    other = apply_overrides(cell("key_room", "dsc"), ("positive_window=10",))
    with pytest.raises(ValueError, match="different agent or physics settings"):
        JointTrainer([cell("key_room", "ldsc"), other], 1)
    with pytest.raises(ValueError, match="different agent or physics settings"):
        JointTrainer([cell("key_room", "ldsc"), apply_overrides(cell("key_room", "dsc"), ("physics.frame_skip=10",))], 1)


def grid_cells(out):
    """key_room/ldsc and far_key/dsc, the latter with half the episode length (it finishes first)."""
    from ldsc_jax.sweeps.joint import Cell
    # schedule_steps given: the cells' exploration schedules would otherwise follow their own budgets
    return [Cell(cell(*c, t, "schedule_steps=2000"), out / c[0] / c[1], f"{c[0]}/{c[1]}")
            for c, t in zip(CELLS[:2], (60, 30))]


GRID_SPEC = dict(seeds=2, episodes=3, chunk_steps=50, eval_every=2, eval_episodes=1, checkpoint_every=2)


def test_an_interrupted_grid_resumes_to_the_same_cell_runs(tmp_path):
    """The grid trains into one folder and writes each cell's run folder; interrupted after two
    chunks and resumed, every cell's logs, summary and checkpointed state are the same; a cell
    folder reads back as a run (its padding in its settings) and a lost one is rewritten."""
    from ldsc_jax import runs
    from ldsc_jax.sweeps.joint import run_joint
    spec = runs.RunSpec(**GRID_SPEC, loggers=("tensorboard",))
    straight = run_joint(grid_cells(tmp_path / "a"), spec, tmp_path / "a" / "grid", progress=False)
    assert run_joint(grid_cells(tmp_path / "b"), spec, tmp_path / "b" / "grid", progress=False,
                    stop_after_chunks=2) is None
    assert not (tmp_path / "b" / "key_room" / "ldsc" / "summary.json").exists()
    # A resumed sweep rebuilds the grid's cells from the settings the grid started with.
    from ldsc_jax.sweeps.joint import started_joint_configs
    started = started_joint_configs(tmp_path / "b" / "grid")
    assert list(started) == [f"{m}/{k}" for m, k in CELLS[:2]]
    assert list(started.values()) == [c.config for c in grid_cells(tmp_path / "b")]
    resumed = run_joint(grid_cells(tmp_path / "b"), spec, tmp_path / "b" / "grid", resume=True, progress=False)
    strip = lambda s: {k: v for k, v in s.items() if k not in ("train_wall_s", "compile_s", "joint")}
    assert [strip(s) for s in resumed] == [strip(s) for s in straight]
    assert [s["method"] for s in straight] == ["ldsc", "dsc"] and straight[0]["seeds"] == 2
    # Each cell stops where its own budget is reached, as a run of its own would.
    (ldsc, dsc), chunk = straight, GRID_SPEC["chunk_steps"]
    assert dsc["chunks"] < ldsc["chunks"] and dsc["env_steps_per_seed"] == dsc["chunks"] * chunk
    assert min(dsc["episodes_per_seed"]) >= 3 and dsc["env_steps_per_seed"] < ldsc["env_steps_per_seed"]
    for map_name, method in CELLS[:2]:
        a, b = tmp_path / "a" / map_name / method, tmp_path / "b" / map_name / method
        for name in ("episodes.jsonl", "evals.jsonl"):
            assert (a / name).read_text() == (b / name).read_text() and (a / name).read_text()
        assert {r["seed"] for r in map(json.loads, (a / "episodes.jsonl").read_text().splitlines())} == {0, 1}
        assert any((a / "tensorboard").iterdir())                       # each cell logs in its own folder
        trainer_a, state_a, _ = runs.load(a)
        _, state_b, _ = runs.load(b)
        assert trainer_a.n_seeds == 2 and trainer_a.padding is not None and trainer_a.config.method == method
        summary = json.loads((a / "summary.json").read_text())
        assert np.asarray(state_a.env_steps).tolist() == [summary["env_steps_per_seed"]] * 2
        assert max(r["chunk"] for r in map(json.loads, (a / "evals.jsonl").read_text().splitlines())) <= summary["chunks"]
        assert max(r["chunk"] for r in map(json.loads, (a / "episodes.jsonl").read_text().splitlines())) <= summary["chunks"]
        for (path, x), (_, y) in zip(leaves(state_a, slice(None)), leaves(state_b, slice(None))):
            np.testing.assert_array_equal(x, y, err_msg=path)
    # A cell folder lost after the grid finished is written again, the same, without training.
    lost = tmp_path / "a" / "far_key" / "dsc"
    before = (lost / "episodes.jsonl").read_text()
    (lost / "summary.json").unlink(), (lost / "episodes.jsonl").unlink()
    again = run_joint(grid_cells(tmp_path / "a"), spec, tmp_path / "a" / "grid", resume=True, progress=False)
    assert strip(again[1]) == strip(straight[1]) and (lost / "episodes.jsonl").read_text() == before
    # So is one whose grid's final checkpoint was damaged meanwhile: the grid moves that checkpoint
    # aside and trains again from the newest intact one, to the same cell runs.
    from ldsc_jax.checkpoint import Checkpoints
    from tests.test_runs import cut_in_half
    grid_dir = tmp_path / "a" / "grid"
    final = max(Checkpoints(grid_dir / "checkpoints").all_steps())
    cut_in_half(grid_dir / "checkpoints" / str(final))
    (lost / "summary.json").unlink()
    again = run_joint(grid_cells(tmp_path / "a"), spec, grid_dir, resume=True, progress=False)
    assert [strip(s) for s in again] == [strip(s) for s in straight] and (lost / "episodes.jsonl").read_text() == before
    assert (grid_dir / "checkpoints-damaged" / str(final)).is_dir()
    assert Checkpoints(grid_dir / "checkpoints").restore_meta(final)["chunk"] == final   # saved again
    assert (grid_dir / "summary.json").exists()


def test_sweeps_group_the_ldsc_family_into_joint_programs(tmp_path):
    from ldsc_jax.formats import joint_dir
    from ldsc_jax.sweeps.config import PRESETS, sweep_from_dict, sweep_to_dict
    from ldsc_jax.sweeps.plan import joint_groups, plan_sweep, resolve_joint
    quick = PRESETS["quick"]
    assert quick.joint is None and joint_groups(plan_sweep(quick)) == ()          # undecided
    decided = lambda sweep, jobs: resolve_joint(plan_sweep(sweep), jobs=jobs).sweep.joint
    assert decided(quick, 1) is True and decided(quick, 2) is False
    assert decided(dataclasses.replace(quick, joint=False), 1) is False
    assert joint_groups(plan_sweep(dataclasses.replace(quick, joint=True))) == ((0, 1),)
    paper = plan_sweep(dataclasses.replace(PRESETS["paper"], joint=True))
    groups = joint_groups(paper)
    # Tunnel's 700 episodes stretch its schedules differently, and DDPG's noise process restarts
    # each episode (a program setting): a program each. DSC's own gestation is data: DSC trains
    # with LDSC. Option-Critic none.
    three = ["e_maze", "four_rooms", "point_maze"]
    assert [(sorted({paper.runs[i].map for i in g}), sorted({paper.runs[i].method for i in g})) for g in groups] == [
        (three, ["dsc", "ldsc"]), (three, ["ddpg"]), (["tunnel"], ["dsc", "ldsc"]), (["tunnel"], ["ddpg"])]
    assert all(paper.runs[i].method != "option_critic" for g in groups for i in g) and sum(map(len, groups)) == 12
    saved = {k: v for k, v in sweep_to_dict(quick).items() if k != "joint"}  # a sweep.json of an older version
    assert sweep_from_dict(saved).joint is False
    assert sweep_from_dict({**saved, "grid": True}).joint is True          # its earlier name
    assert joint_dir(tmp_path, 0) == tmp_path / "joint" and joint_dir(tmp_path, 2).name == "joint2"
    (tmp_path / "grid1").mkdir()                                   # a sweep started by an earlier version
    assert joint_dir(tmp_path, 1) == tmp_path / "grid1"


def test_grid_commands_refuse_bad_input(capsys):
    from experiments import bench, sweep as sweep_mod
    assert bench.main(["joint", "--methods", "ldsc,option_critic"]) == 2
    assert "option_critic has its own agent" in capsys.readouterr().err
    assert bench.main(["joint", "--maps", "nowhere"]) == 2
    assert "unknown map 'nowhere'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as both:
        sweep_mod.parse_args(["--joint", "--no-joint"])
    assert both.value.code == 2 and "not allowed with argument" in capsys.readouterr().err
    assert sweep_mod.parse_args(["--no-joint", "--out", "/nonexistent/x"])[0].joint is False
