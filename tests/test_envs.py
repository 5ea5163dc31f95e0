"""The maze environments: MJX against MuJoCo C, contacts, subgoal logic, resets, layout errors."""

import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs_mjx
from envs_mjx.point_robot import actuator_controls


@functools.lru_cache(maxsize=None)
def get_env(name, **kw):
    return envs_mjx.make(name, **kw)


def test_names_and_api():
    assert envs_mjx.names() == ["e_maze", "e_maze_wide", "far_key", "four_rooms", "key_room", "point_maze", "tunnel", "u_maze"]
    env = get_env("point_maze")
    assert env.subgoal_names == ("key", "remote", "door")
    assert env.observation_size == 7 + 3 and env.action_size == 2
    assert isinstance(env.mj_model, mujoco.MjModel)
    state = env.reset(jax.random.PRNGKey(0))
    assert state.obs.shape == (env.observation_size,)
    assert env.achieved(state).shape == (3,) and not env.achieved(state).any()
    # The U is compiled into a handful of merged boxes, not one per cell.
    assert len(env.spec.walls) == 5


def test_map_geometry_matches_reference():
    u = envs_mjx.load_spec("u_maze")
    assert u.starts == ((0.0, 0.0),) and u.objects[0].pos == (0.0, 8.0)
    # DSC's U: free space x, y in [-2, 10] minus the inner wall x in [-6, 6], y in [2, 6].
    for x, y, free in [(0, 0, True), (8, 4, True), (0, 8, True), (0, 4, False), (-3, 0, False), (11, 0, False)]:
        assert u.is_free(x, y) == free, (x, y)
    pm = envs_mjx.load_spec("point_maze")
    assert {o.name: o.pos for o in pm.objects} == {"key": (8, 8), "remote": (8, 0), "door": (0, 8)}
    fr = envs_mjx.load_spec("four_rooms")
    assert {o.name: o.pos for o in fr.objects}["lock"] == (-5.0, 5.0)
    assert fr.is_free(5.0, 0.0) and not fr.is_free(2.0, 0.0) and not fr.is_free(7.5, 0.0)  # doorway, cross, stick-out
    assert fr.extent == (-8.5, 8.5, -8.5, 8.5)


def _c_rollout(env, qpos0, qvel0, actions):
    """The same model and controls stepped by MuJoCo C (float64)."""
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = qpos0, qvel0
    out = []
    for a in actions:
        for _ in range(env.physics.frame_skip):
            d.ctrl[:] = np.asarray(actuator_controls(jnp.asarray(d.qpos, jnp.float32), jnp.asarray(a), env.physics))
            mujoco.mj_step(m, d)
        out.append(d.qpos.copy())
    return np.array(out)


def test_mjx_matches_mujoco_c_with_wall_contacts():
    env = get_env("point_maze")
    state = env.reset(jax.random.PRNGKey(3))
    # Drive right into the end wall (contact), then turn and slide along the corridor.
    actions = np.array([[1.0, 0.0]] * 14 + [[0.6, 0.5]] * 6 + [[1.0, -0.2]] * 10, np.float32)
    step = jax.jit(env.step)
    mjx_q = []
    s = state
    for a in actions:
        s = step(s, jnp.asarray(a))
        mjx_q.append(np.asarray(s.data.qpos))
    c_q = _c_rollout(env, np.asarray(state.data.qpos), np.asarray(state.data.qvel), actions)
    assert np.max(c_q[:14, 0]) > 9.4  # the robot reached the wall at x = 10 (centre stops at 9.5)
    np.testing.assert_allclose(np.array(mjx_q), c_q, atol=2e-3)


def _contact_rollout(physics):
    """qpos after each env step of a drive into the end wall and along the corridor, stepped by MJX."""
    env = get_env("point_maze", physics=physics)
    actions = jnp.asarray([[1.0, 0.0]] * 14 + [[0.6, 0.5]] * 6 + [[1.0, -0.2]] * 10, jnp.float32)

    def body(s, a):
        s = env.step(s, a)
        return s, s.data.qpos
    return np.asarray(jax.jit(lambda s: jax.lax.scan(body, s, actions)[1])(env.reset(jax.random.PRNGKey(3))))


def test_solver_loop_as_a_scan_and_the_sparse_factorisation_change_no_physics():
    from envs_mjx.point_robot import PhysicsConfig
    today = _contact_rollout(PhysicsConfig())
    assert today[:14, 0].max() > 9.4                                     # the wall was hit
    # MJX's own while loop (the 12-17 settings): bitwise the same iterations.
    np.testing.assert_array_equal(_contact_rollout(PhysicsConfig(solver_loop="while")), today)
    np.testing.assert_array_equal(_contact_rollout(PhysicsConfig(unroll=True)), today)
    np.testing.assert_array_equal(_contact_rollout(PhysicsConfig(unroll_line_search=True)), today)
    # The sparse factorisation: the same up to float rounding.
    np.testing.assert_allclose(_contact_rollout(PhysicsConfig(jacobian="sparse")), today, atol=1e-5)


def test_bounded_while_stops_where_the_while_loop_stops():
    from envs_mjx.solver_loop import bounded_while
    cond = lambda v: (v[0] < 5) & (v[1] < 100.0)
    body = lambda v: (v[0] + 1, v[1] * 3.0)
    for start in (1.0, 20.0, 200.0):             # stops on the count, on the value, or never starts
        expected = jax.lax.while_loop(cond, body, (jnp.int32(0), jnp.float32(start)))
        got = jax.jit(lambda x: bounded_while(cond, body, (jnp.int32(0), x), 5))(jnp.float32(start))
        assert [int(got[0]), float(got[1])] == [int(expected[0]), float(expected[1])]
    assert [int(x) for x in bounded_while(cond, body, (jnp.int32(0), jnp.float32(1.0)), 5)] == [5, 243]


def test_the_fixed_solver_loop_leaves_other_while_loops_alone():
    from envs_mjx.solver_loop import mjx_solver_loops
    with mjx_solver_loops(1, unroll=True):
        n = jax.lax.while_loop(lambda i: i < 7, lambda i: i + 1, 0)
    assert int(n) == 7
    assert jax.lax.while_loop.__module__.startswith("jax")           # restored


def test_an_env_bound_to_host_arrays_steps_as_the_env_itself():
    # bind() takes MazeParams of numpy arrays too (a changed start, as exploration_odds --start makes).
    env = get_env("four_rooms")
    moved = env.bind(env.params.replace(starts=np.array([[5.0, 5.0]], np.float32), n_starts=np.int32(1)))
    same = env.bind(env.params)

    def rollout(e, key):
        s = e.reset(key)
        return jax.lax.scan(lambda s, a: (e.step(s, a), s.data.qpos[:2]), s, jnp.tile(jnp.array([1.0, 0.3]), (20, 1)))[1]

    key = jax.random.PRNGKey(3)
    np.testing.assert_array_equal(jax.jit(lambda k: rollout(same, k))(key), jax.jit(lambda k: rollout(env, k))(key))
    start = np.asarray(jax.jit(moved.reset)(key).data.qpos[:2])
    assert np.linalg.norm(start - [5.0, 5.0]) <= float(env.params.start_noise) * np.sqrt(2) + 1e-6


def _box_distance(xy, walls):
    c, h = walls[:, :2], walls[:, 2:]
    d = np.maximum(np.abs(xy[..., None, :] - c) - h, 0.0)
    return np.linalg.norm(d, axis=-1).min(axis=-1)


def test_no_wall_overlap_under_long_random_rollouts_on_every_map():
    # Every map in one program: padded alike and bound to its own walls (as a sweep's grid is).
    names = envs_mjx.names()
    padding = envs_mjx.Padding.covering([envs_mjx.load_spec(n) for n in names])
    envs = [envs_mjx.make(n, padding=padding) for n in names]
    params = jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *[e.params for e in envs])
    batch, steps = 64, 300

    def rollout(p, key):
        env = envs[0].bind(p)

        def body(carry, k):
            s, a = carry
            a = jnp.clip(0.7 * a + 0.6 * jax.random.normal(k, (2,)), -1, 1).at[0].set(1.0)
            s = env.step(s, a)
            return (s, a), s.data.qpos[:2]
        k0, k1 = jax.random.split(key)
        _, xy = jax.lax.scan(body, (env.reset(k0), jnp.zeros(2)), jax.random.split(k1, steps))
        return xy

    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    xy = np.asarray(jax.jit(jax.vmap(jax.vmap(rollout, (None, 0)), (0, None)))(params, keys))
    for name, env, path in zip(names, envs, xy):
        dist = _box_distance(path.reshape(-1, 2), np.array(env.spec.walls))
        # The centre never enters a wall; the soft contact lets the sphere (radius 0.5) overlap
        # a wall by at most 0.25 at full speed (DSC's own env ignored the radius: 0.5).
        assert dist.min() > 0.5 - 0.25, (name, dist.min())
        assert all(env.spec.is_free(x, y) for x, y in path.reshape(-1, 2)[::97]), name
        # The robot really moves about 1 unit per step at full speed (it travels far).
        travel = np.linalg.norm(np.diff(path, axis=1), axis=-1).mean()
        assert 0.5 < travel <= 1.05, (name, travel)


def waypoint_run(env, waypoints, key=0, steps=None, start=None):
    """Drive the robot through `waypoints` with a proportional heading controller (jitted)."""
    wps = jnp.asarray(waypoints, jnp.float32)
    steps = steps or env.time_limit

    def body(carry, _):
        s, i = carry
        target = wps[jnp.minimum(i, len(waypoints) - 1)]
        delta = target - s.data.qpos[:2]
        heading = s.data.qpos[2]
        err = jnp.arctan2(delta[1], delta[0]) - heading
        err = jnp.arctan2(jnp.sin(err), jnp.cos(err))
        dist = jnp.linalg.norm(delta)
        fwd = jnp.where(jnp.abs(err) < 0.6, jnp.minimum(1.0, dist / 1.5 + 0.15), 0.0)
        s2 = env.step(s, jnp.stack([fwd, jnp.clip(err, -1.0, 1.0)]))
        s2 = jax.tree_util.tree_map(lambda new, old: jnp.where(s.done, old, new), s2, s)
        i = i + (jnp.linalg.norm(target - s2.data.qpos[:2]) < 0.3)
        return (s2, i), (s2.reward, s2.achieved, s2.done, s2.terminated, s2.data.qpos[:2], s.done)

    @jax.jit
    def run(k):
        s = env.reset(k)
        if start is not None:
            s = s.replace(data=s.data.replace(qpos=s.data.qpos.at[:2].set(jnp.asarray(start))))
        _, out = jax.lax.scan(body, (s, jnp.int32(0)), None, length=steps)
        return out

    rewards, achieved, done, term, xy, was_done = map(np.asarray, run(jax.random.PRNGKey(key)))
    live = ~was_done
    return dict(rewards=rewards[live], achieved=achieved[live], done=done[live], terminated=term[live],
                xy=xy[live])


def first_true(a):
    return int(np.argmax(a)) if a.any() else None


def check_finished(out):
    assert out["terminated"][-1] and out["done"][-1]
    assert out["rewards"][-1] == 0.0 and np.all(out["rewards"][:-1] == -1.0)
    assert not out["done"][:-1].any()


def test_point_maze_checkpoints_in_order():
    env = get_env("point_maze")
    # Visit the remote first (it must not count without the key), then key, remote, door.
    out = waypoint_run(env, [(8, 0), (8, 8), (8, 0), (8, 8), (0, 8)])
    key, remote, door = (out["achieved"][:, i] for i in range(3))
    near_remote = np.linalg.norm(out["xy"] - [8, 0], axis=1) < 0.6
    first_visit = first_true(near_remote)
    assert first_visit is not None and not remote[first_visit]
    assert first_true(key) < first_true(remote) < first_true(door)
    check_finished(out)


def test_four_rooms_lock_needs_key():
    env = get_env("four_rooms")
    # Bottom-left -> top-left room (lock, no key yet) -> top-right (key) -> back to the lock.
    out = waypoint_run(env, [(-5, -2), (-5, 0), (-5, 2), (-5, 5), (-2, 5), (0, 5), (2, 5), (5, 5),
                             (2, 5), (0, 5), (-2, 5), (-5, 5)])
    near_lock = np.linalg.norm(out["xy"] - [-5, 5], axis=1) < 0.6
    first = first_true(near_lock)
    assert first is not None and not out["achieved"][first, 1]
    assert first_true(out["achieved"][:, 0]) < first_true(out["achieved"][:, 1])
    check_finished(out)


def test_far_key_door_needs_the_key_that_lies_the_other_way():
    env = get_env("far_key")
    start, key, door = env.starts[0], env.subgoal_positions[0], env.subgoal_positions[1]
    # The key and the door lie on opposite sides of the start.
    assert (key[0] - start[0]) * (door[0] - start[0]) < 0
    # Straight to the door first: it does not count without the key; then key, then door.
    out = waypoint_run(env, [door, key, door])
    near_door = np.linalg.norm(out["xy"] - door, axis=1) < 0.6
    first = first_true(near_door)
    assert first is not None and not out["achieved"][first, 1]
    assert first_true(out["achieved"][:, 0]) < first_true(out["achieved"][:, 1])
    check_finished(out)


def test_e_maze_is_the_u_maze_with_a_third_rung():
    env, u_maze = get_env("e_maze"), get_env("u_maze")
    assert sorted(env.spec.starts) == [(0.0, 0.0), (0.0, 16.0)]
    xy = {obj.name: tuple(obj.pos) for obj in env.spec.objects}
    assert xy == {"key1": (8.0, 16.0), "key2": (8.0, 0.0), "goal": (0.0, 8.0)}
    assert u_maze.spec.starts == ((0.0, 0.0),) and tuple(u_maze.spec.objects[0].pos) == xy["goal"]
    # The U-maze is the E-Maze's lower part: the same free space below y = 10, walls above it.
    points = [(x, y) for x in range(-3, 12) for y in range(-3, 20)]
    assert [p for p in points if env.spec.is_free(*p) and p[1] < 10] == [p for p in points if u_maze.spec.is_free(*p)]
    # From the bottom start: key2's corner, the goal with one key (it does not count), key1, the goal.
    bottom = waypoint_run(env, [(8, 0), (8, 8), (0, 8), (8, 8), (8, 16), (8, 8), (0, 8)], start=(0.0, 0.0))
    near_goal = np.linalg.norm(bottom["xy"] - [0, 8], axis=1) < 0.6
    assert not bottom["achieved"][first_true(near_goal), 2]
    assert first_true(bottom["achieved"][:, 1]) < first_true(near_goal) < first_true(bottom["achieved"][:, 0])
    check_finished(bottom)
    # From the top start, key1 first, then key2.
    top = waypoint_run(env, [(8, 16), (8, 0), (8, 8), (0, 8)], start=(0.0, 16.0))
    assert first_true(top["achieved"][:, 0]) < first_true(top["achieved"][:, 1])
    check_finished(top)


def test_e_maze_wide_both_keys_either_order_from_both_starts():
    env = get_env("e_maze_wide")
    assert len(env.spec.starts) == 2
    bottom = waypoint_run(env, [(0, 8), (12, 8), (0, 8), (0, 0), (12, 0), (0, 0), (0, 16), (12, 16),
                                (0, 16), (0, 8), (12, 8)], start=(0.0, 0.0))
    # The goal was passed before any key: it did not count until both keys were held.
    assert first_true(bottom["achieved"][:, 1]) < first_true(bottom["achieved"][:, 0])
    check_finished(bottom)
    top = waypoint_run(env, [(12, 16), (0, 16), (0, 0), (12, 0), (0, 0), (0, 8), (12, 8)], start=(0.0, 16.0))
    assert first_true(top["achieved"][:, 0]) < first_true(top["achieved"][:, 1])
    check_finished(top)


def test_tunnel_key1_required_key2_optional():
    env = get_env("tunnel")
    cp, key1, key2, goal = (12, 0), (18, 10), (30, -6), (32, 6)
    to_goal = [(18, 0), (18, 6), (32, 6)]
    # Checkpoint, then the goal branch without stopping at key1: the goal must not count yet.
    skip = waypoint_run(env, [cp] + to_goal, steps=120)
    assert not skip["achieved"][:, 3].any() and not skip["done"].any()
    # Paper sequence 1: checkpoint, key1, goal (key2 never taken).
    out = waypoint_run(env, [cp, (18, 0), key1, (18, 6), goal])
    assert not out["achieved"][:, 2].any()
    assert first_true(out["achieved"][:, 0]) < first_true(out["achieved"][:, 1]) < first_true(out["achieved"][:, 3])
    check_finished(out)
    # Paper sequence 3: checkpoint, key2, key1, goal.
    out = waypoint_run(env, [cp, (18, 0), (18, -6), key2, (18, -6), (18, 0), key1, (18, 6), goal])
    order = [first_true(out["achieved"][:, i]) for i in (0, 2, 1, 3)]
    assert order == sorted(order) and None not in order
    check_finished(out)


def test_u_maze_goal_and_time_limit():
    env = get_env("u_maze")
    check_finished(waypoint_run(env, [(8, 0), (8, 8), (0, 8)]))
    short = envs_mjx.make("u_maze", time_limit=5)
    out = waypoint_run(short, [(8, 0)], steps=10)
    assert len(out["done"]) == 5 and out["done"][-1] and not out["terminated"].any()


def test_resets_vary_with_key_and_repeat_with_same_key():
    env = get_env("e_maze")
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 64))
    xy = np.asarray(states.obs[:, :2])
    assert len(np.unique(xy.round(5), axis=0)) == 64
    starts = np.array(env.spec.starts)
    nearest = np.linalg.norm(xy[:, None] - starts[None], axis=-1)
    assert nearest.min(axis=1).max() <= 0.1 * np.sqrt(2) + 1e-6  # U(-0.1, 0.1) noise around a start
    assert set(nearest.argmin(axis=1)) == {0, 1}                  # both start rungs are drawn
    a = waypoint_run(env, [(12, 0)], key=5, steps=20)
    b = waypoint_run(env, [(12, 0)], key=5, steps=20)
    np.testing.assert_array_equal(a["xy"], b["xy"])


def test_auto_reset_step_keeps_the_terminal_observation():
    env = envs_mjx.make("u_maze", time_limit=3)
    state, key = env.reset(jax.random.PRNGKey(0)), jax.random.PRNGKey(1)
    step = jax.jit(env.auto_reset_step)
    action = jnp.array([0.5, 0.1])
    same = functools.partial(jax.tree.map, functools.partial(np.testing.assert_allclose, rtol=1e-6, atol=1e-6))
    for t in range(3):
        outcome, start = step(state, action, key)
        expected = env.step(state, action)
        same(outcome, expected)
        assert bool(outcome.done) == (t == 2)
        same(start, env.reset(key) if t == 2 else expected)
        state = start
    assert int(state.steps) == 0


def test_observation_accessors():
    env = get_env("point_maze")
    state = env.reset(jax.random.PRNGKey(0))
    np.testing.assert_array_equal(env.xy(state.obs), state.data.qpos[:2])
    np.testing.assert_array_equal(env.flags(state.obs), state.achieved)
    # At rest with heading 0, the observation is the one `observation_at` builds.
    flags = jnp.array([True, False, True])
    data = state.data.replace(qpos=state.data.qpos.at[2].set(0.0), qvel=jnp.zeros(3))
    obs = env.observe(data, flags)
    np.testing.assert_array_equal(env.observation_at(data.qpos[:2], flags), obs)
    grid = env.observation_at(jnp.zeros((4, 5, 2)), flags)
    assert grid.shape == (4, 5, env.observation_size)
    np.testing.assert_array_equal(env.flags(grid), np.broadcast_to(flags, (4, 5, 3)))
    np.testing.assert_array_equal(env.xy(grid), 0.0)


BAD_LAYOUTS = {
    "not toml": ('cell_size = = 4', "not valid TOML"),
    "ragged": ('layout = """\n#####\n#S.#\n#####\n"""\n[[start]]\ncell="S"\n[objects.g]\npos=[1,1]\nfinal=true\n',
               "has 4 cells but the first row has 5"),
    "open border": ('layout = """\n#####\n#S...\n#####\n"""\n[[start]]\ncell="S"\n[objects.g]\npos=[2,0]\nfinal=true\n',
                    "free cell on the border"),
    "no start": ('layout = """\n#####\n#..G#\n#####\n"""\n[objects.g]\ncell="G"\nfinal=true\n', "no start position"),
    "missing marker": ('layout = """\n#####\n#S..#\n#####\n"""\n[[start]]\ncell="S"\n[objects.g]\ncell="G"\nfinal=true\n',
                       "no cell of the layout is marked 'G'"),
    "object in wall": ('layout = """\n#####\n#S..#\n#####\n"""\n[[start]]\ncell="S"\n[objects.g]\npos=[0,1]\nfinal=true\n',
                       "inside a wall"),
    "no final": ('layout = """\n#####\n#S.G#\n#####\n"""\n[[start]]\ncell="S"\n[objects.g]\ncell="G"\n',
                 "exactly one object must have final = true"),
    "unknown requires": ('layout = """\n#####\n#S.G#\n#####\n"""\n[[start]]\ncell="S"\n[objects.g]\ncell="G"\n'
                         'requires=["key"]\nfinal=true\n', "requires unknown subgoal 'key'"),
    "cycle": ('layout = """\n######\n#SAB.#\n######\n"""\n[[start]]\ncell="S"\n[objects.a]\ncell="A"\nrequires=["b"]\n'
              '[objects.b]\ncell="B"\nrequires=["a"]\nfinal=true\n', "form a cycle"),
    "bad color": ('layout = """\n#####\n#S.G#\n#####\n"""\n[[start]]\ncell="S"\n[objects.g]\ncell="G"\ncolor="teal"\n'
                  'final=true\n', "unknown color 'teal'"),
    "bad cell size": ('cell_size = -1\nlayout = """\n###\n#S#\n###\n"""\n', "'cell_size' must be a positive number"),
    "unknown key": ('cellsize = 1\nlayout = """\n###\n#S#\n###\n"""\n', "unknown key 'cellsize'"),
}


@pytest.mark.parametrize("case", sorted(BAD_LAYOUTS))
def test_bad_layout_files_are_rejected_with_file_line_and_problem(tmp_path, case):
    text, phrase = BAD_LAYOUTS[case]
    path = tmp_path / "bad_map.toml"
    path.write_text(text)
    with pytest.raises(envs_mjx.LayoutError) as err:
        envs_mjx.make(str(path))
    message = str(err.value)
    assert message.startswith(str(path)) and phrase in message, message


def test_layout_error_points_at_the_line():
    text = 'cell_size = 1.0\nlayout = """\n#####\n#S..#\n#...\n#####\n"""\n'
    with pytest.raises(envs_mjx.LayoutError, match=r"m\.toml:5: layout row 3 has 4 cells"):
        envs_mjx.parse_layout(text, "m.toml")


def test_unknown_map_name():
    with pytest.raises(envs_mjx.LayoutError, match="unknown map 'nope'.*point_maze"):
        envs_mjx.make("nope")


def test_user_map_without_touching_package(tmp_path):
    path = tmp_path / "corridor.toml"
    path.write_text('cell_size = 2.0\norigin = [-2, -2]\ntime_limit = 50\nlayout = """\n#######\n#S.A.B#\n#######\n"""\n'
                    '[[start]]\ncell = "S"\n[objects.a]\ncell = "A"\ncolor = "green"\n'
                    '[objects.b]\ncell = "B"\nrequires = ["a"]\nfinal = true\n')
    env = envs_mjx.make(path)
    assert env.name == "corridor" and env.subgoal_names == ("a", "b") and env.time_limit == 50
    out = waypoint_run(env, [(6, 0), (8, 0)], steps=50)
    assert first_true(out["achieved"][:, 0]) < first_true(out["achieved"][:, 1])
    check_finished(out)


def test_importing_the_environments_prints_nothing():
    import subprocess
    import sys
    done = subprocess.run([sys.executable, "-c", "import envs_mjx, experiments.bench"], capture_output=True, text=True,
                          cwd=Path(__file__).parent.parent)
    assert done.returncode == 0 and done.stdout == "" and "warp" not in done.stderr, (done.stdout, done.stderr)
