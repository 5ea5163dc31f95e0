"""Issue 14's first step, checked: one compiled MJX program steps several maps at once.

Every map is built with the same number of walls (the missing ones parked far outside every
map) and the same model name, so the MJX models share their static structure; only the
geometry leaves differ (geom_pos, geom_size, geom_aabb, geom_rbound), and those are vmapped
over one template model. Prints, per map, the batched rollout against the map's own model
(60 env steps of random full-speed actions from the first start, walls hit).

    python scripts/grid_physics_check.py [MAP ...]
"""

from __future__ import annotations

import dataclasses
import re
import sys
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import envs_mjx
from envs_mjx.point_robot import PhysicsConfig, actuator_controls, build_mjcf
from envs_mjx.quiet_mjx import mjx

GEOMETRY = ("geom_pos", "geom_size", "geom_aabb", "geom_rbound")   # the only leaves that differ
STEPS = 60


def padded_model(spec: envs_mjx.MapSpec, walls: int, physics: PhysicsConfig) -> mujoco.MjModel:
    parked = tuple((1000.0 + 10 * i, 1000.0, 0.5, 0.5) for i in range(walls - len(spec.walls)))
    spec = dataclasses.replace(spec, walls=tuple(spec.walls) + parked, objects=())
    return mujoco.MjModel.from_xml_string(re.sub(r'<mujoco model="[^"]*">', '<mujoco model="maze">',
                                                 build_mjcf(spec, physics)))


def rollout(model, data0, physics: PhysicsConfig, qpos, actions):
    def env_step(d, action):
        def substep(d, _):
            return mjx.step(model, d.replace(ctrl=actuator_controls(d.qpos, action, physics))), None
        d, _ = jax.lax.scan(substep, d, None, length=physics.frame_skip)
        return d, d.qpos
    return jax.lax.scan(env_step, data0.replace(qpos=qpos, qvel=jnp.zeros(3)), actions)[1]


def main(names: list[str]) -> None:
    physics = PhysicsConfig()
    specs = [envs_mjx.load_spec(n) for n in names]
    walls = max(len(s.walls) for s in specs)
    models = [padded_model(s, walls, physics) for s in specs]
    mjx_models = [mjx.put_model(m) for m in models]
    template, data0 = mjx_models[0], mjx.make_data(models[0])
    geometry = {f: jnp.stack([jnp.asarray(getattr(m, f)) for m in mjx_models]) for f in GEOMETRY}
    starts = jnp.array([np.r_[s.starts[0], 0.0] for s in specs], jnp.float32)
    rng = np.random.default_rng(0)
    actions = jnp.asarray(np.clip(rng.uniform(-1, 1, (len(specs), STEPS, 2)) + [0.6, 0.0], -1, 1), jnp.float32)
    print(f"walls {[len(s.walls) for s in specs]}, padded to {walls}")
    t0 = time.perf_counter()
    batched = jax.jit(jax.vmap(lambda geo, q, a: rollout(template.replace(**geo), data0, physics, q, a)))(
        geometry, starts, actions)
    print(f"batched: compile and run {time.perf_counter() - t0:.1f} s")
    single = jax.jit(lambda m, q, a: rollout(m, data0, physics, q, a))
    for name, path, model, q, a in zip(names, np.asarray(batched), mjx_models, starts, actions):
        own = np.asarray(single(model, q, a))
        print(f"{name}: final {path[-1, :2]}, path length {np.abs(np.diff(path[:, :2], axis=0)).sum():.1f}, "
              f"max |batched - own model| {np.abs(path - own).max():.2e}")


if __name__ == "__main__":
    main(sys.argv[1:] or ["four_rooms", "point_maze", "far_key"])
