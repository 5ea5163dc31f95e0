"""Checks of user input that must fail before anything compiles or is written."""

from __future__ import annotations

import dataclasses
import json
import math

import envs_mjx
from ldsc_jax.agents.config import ExperimentConfig
from ldsc_jax.tree import load_map_tree
from ldsc_jax.agents.methods import get_method
from ldsc_jax.runs.spec import BadInput


def validate_config(config: ExperimentConfig) -> None:
    """Check every setting against its declared range and read the map's layout (and the tree of
    a method that reads one) now, so bad input fails before any compile or write (BadInput, or
    LayoutError/TreeError: ValueErrors naming the file and field). The run builds the env."""
    get_method(config.method)
    check_ranges(config)
    spec = envs_mjx.load_spec(config.map)
    if get_method(config.method).uses_tree:
        load_map_tree(spec, config.tree)


def check_ranges(config, prefix: str = "") -> None:
    """BadInput naming the first setting of `config` (a config dataclass, and every section in
    it) that is outside the range its class declares in `RANGES`: a rule as text ("> 0",
    ">= 0", "int >= 1", "(0, 1]", "[0, 1]", "finite", "bool", "text", "widths": positive layer
    widths; "null or RULE"; "section": a nested config) or a tuple of the allowed values."""
    for field in dataclasses.fields(config):
        value, name = getattr(config, field.name), prefix + field.name
        rule = type(config).RANGES[field.name]
        if rule == "section":   # the agent's fields are named as --set takes them, unprefixed
            check_ranges(value, prefix if field.name == "agent" else name + ".")
            continue
        problem = range_problem(rule, value)
        if problem:
            shown = json.dumps(list(value) if isinstance(value, tuple) else value)
            raise BadInput(f"--set {name}={shown}: {problem}")


def range_problem(rule, value) -> str | None:
    """Why `value` breaks `rule` (see `check_ranges`), or None if it does not."""
    if isinstance(rule, tuple):
        return None if value in rule else f"must be one of {', '.join(map(str, rule))}"
    if rule.startswith("null or "):
        return None if value is None else range_problem(rule.removeprefix("null or "), value)
    if rule == "bool":
        return None if isinstance(value, bool) else "must be true or false"
    if rule == "text":
        return None if isinstance(value, str) and value else "must be a non-empty text"
    integer = lambda v: isinstance(v, int) and not isinstance(v, bool)
    if rule == "widths":
        ok = isinstance(value, (tuple, list)) and value and all(integer(w) and w >= 1 for w in value)
        return None if ok else "layer widths must be positive integers, e.g. [64,64]"
    whole = rule.startswith("int ")
    rule = rule.removeprefix("int ")
    if not (integer(value) if whole else integer(value) or isinstance(value, float)):
        return "must be an integer" if whole else "must be a number"
    if not math.isfinite(value):
        return "must be a finite number"
    if rule == "finite":
        return None
    if rule[0] in "([":
        low, high = (float(x) for x in rule[1:-1].split(","))
        inside = (low < value if rule[0] == "(" else low <= value) and (value < high if rule[-1] == ")" else value <= high)
        return None if inside else f"must be in {rule}"
    op, bound = rule.split()
    inside = value > float(bound) if op == ">" else value >= float(bound)
    return None if inside else f"must be {'an integer ' if whole else ''}{rule}"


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
