"""Point-robot mazes as batched MJX physics: `make(name_or_path)`, `names()`."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from envs_mjx.layout import LayoutError, MapObject, MapSpec, load_layout, parse_layout
from envs_mjx.point_robot import EnvState, MazeParams, Padding, PhysicsConfig, PointMazeEnv, build_mjcf

MAPS_DIR = Path(__file__).parent / "maps"

__all__ = ["make", "names", "map_path", "load_spec", "PointMazeEnv", "EnvState", "PhysicsConfig",
           "Padding", "MazeParams",
           "MapSpec", "MapObject", "LayoutError", "load_layout", "parse_layout", "build_mjcf"]


def names() -> list[str]:
    """Names of the shipped maps."""
    return sorted(p.stem for p in MAPS_DIR.glob("*.toml"))


def map_path(name_or_path: str | Path) -> Path:
    """The layout file of a shipped map name, or the given path to a user's layout file."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        return path
    if str(name_or_path) in names():
        return MAPS_DIR / f"{name_or_path}.toml"
    raise LayoutError(f"unknown map {str(name_or_path)!r}: known maps are {', '.join(names())}, "
                      "or give the path of a .toml layout file")


def load_spec(name_or_path: str | Path) -> MapSpec:
    """Parse a shipped map or a layout file into a `MapSpec`."""
    return load_layout(map_path(name_or_path))


def make(name_or_path: str | Path, *, time_limit: int | None = None,
         physics: PhysicsConfig | None = None, padding: Padding | None = None, **physics_overrides) -> PointMazeEnv:
    """Build a maze environment from a shipped map name or a layout-file path.

    `time_limit` overrides the map's episode length; `padding` builds it to a grid's common
    counts (see `Padding`); other keyword arguments override `PhysicsConfig` fields (e.g.
    `frame_skip=5`).
    """
    physics = physics or PhysicsConfig()
    unknown = set(physics_overrides) - {f.name for f in dataclasses.fields(PhysicsConfig)}
    if unknown:
        raise TypeError(f"make(): unknown override(s) {sorted(unknown)}; "
                        f"PhysicsConfig fields are {[f.name for f in dataclasses.fields(PhysicsConfig)]}")
    physics = dataclasses.replace(physics, **physics_overrides)
    return PointMazeEnv(load_spec(name_or_path), physics, time_limit, padding)
