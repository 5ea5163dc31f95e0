"""Checks of user input that must fail before anything compiles or is written."""

from __future__ import annotations

import dataclasses
import math

import envs_mjx
from ldsc_jax.agents.config import ExperimentConfig
from ldsc_jax.tree import load_env_tree
from ldsc_jax.agents.methods import get_method
from ldsc_jax.runs.spec import BadInput


# Fields that must be strictly positive wherever they appear (learning rates, batch sizes, target rates).
POSITIVE = ("lr", "actor_lr", "critic_lr", "batch_size", "tau", "actor_adam_eps")


def validate_config(config: ExperimentConfig) -> None:
    """Check every numeric setting and load the map (and the tree of a method that reads one)
    now, so bad input fails before any compile or write (BadInput, or LayoutError/TreeError:
    ValueErrors naming the file and field)."""
    get_method(config.method)
    check_numbers(config)
    env = envs_mjx.make(config.map, time_limit=config.time_limit, physics=config.physics)
    if get_method(config.method).uses_tree:
        load_env_tree(env, config.tree)


def check_numbers(config, prefix: str = "") -> None:
    """BadInput for a setting no run can use: a layer width below 1, a negative integer, a NaN
    or infinite number, a non-positive learning rate, batch size or target rate."""
    for field in dataclasses.fields(config):
        value, name = getattr(config, field.name), prefix + field.name
        if dataclasses.is_dataclass(value):   # the agent's fields are named as --set takes them, unprefixed
            check_numbers(value, prefix if field.name == "agent" else name + ".")
        elif isinstance(value, (tuple, list)) and all(isinstance(v, int) for v in value):
            if not value or min(value) < 1:
                raise BadInput(f"--set {name}={list(value)}: layer widths must be positive integers, "
                               f"e.g. {name}=[64,64]")
        elif isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        elif not math.isfinite(value):
            raise BadInput(f"--set {name}={value}: must be a finite number")
        elif isinstance(value, int) and value < 0:
            raise BadInput(f"--set {name}={value}: must be a non-negative integer")
        elif field.name in POSITIVE and value <= 0:
            raise BadInput(f"--set {name}={value}: must be positive")


def resolve_devices(devices: str | int | None, distributed: bool = False) -> int | None:
    """Start jax.distributed if asked (before anything touches a device), then check a device
    count (None: all). BadInput for a count that is not a positive integer or exceeds the devices."""
    import jax
    from ldsc_jax.sharding import available_devices
    if distributed:
        jax.distributed.initialize()
    if devices is None:
        return None
    try:
        n = int(devices)
    except ValueError:
        raise BadInput(f"--devices {devices!r}: expected a positive integer (a device count)") from None
    available = available_devices()
    if not 1 <= n <= available:
        raise BadInput(f"--devices {n}: must be between 1 and the {available} visible "
                       f"{jax.devices()[0].platform} device{'s' if available > 1 else ''}")
    return n
