"""Map layout files: an ASCII grid plus named objects, parsed into a `MapSpec`.

A layout file is TOML::

    description = "DSC's U-maze"
    cell_size = 4.0           # side of one grid cell, world units
    origin = [-4.0, -4.0]     # world (x, y) of the centre of the bottom-left cell
    time_limit = 1000         # env steps per episode
    layout = \"\"\"
    #####
    #G..#
    ###.#
    #S..#
    #####
    \"\"\"

    [[start]]                 # one or more; a cell letter (every cell with it) or a position
    cell = "S"

    [objects.goal]            # each object is a subgoal: reach it (within success_radius)
    cell = "G"                # or pos = [x, y]
    color = "red"
    aliases = ["red ball"]    # words an LLM may use for it
    requires = []             # subgoals that must be achieved first for this one to count
    final = true              # exactly one object is the final goal

'#' is a wall cell, every other character is free floor; letters mark cells that `start`
and `objects` refer to. The top line of the grid is the largest y. The border must be wall.
Optional keys: `success_radius` (0.6), `start_noise` (0.1).
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
from pathlib import Path

import numpy as np

WALL = "#"
KNOWN_KEYS = {"description", "cell_size", "origin", "time_limit", "layout", "start", "objects",
              "success_radius", "start_noise", "name"}
OBJECT_KEYS = {"cell", "pos", "color", "aliases", "requires", "final"}
COLORS = {
    "red": (0.9, 0.1, 0.1), "green": (0.1, 0.75, 0.2), "blue": (0.15, 0.35, 0.95),
    "cyan": (0.1, 0.8, 0.85), "yellow": (0.95, 0.8, 0.1), "purple": (0.6, 0.2, 0.8),
    "orange": (1.0, 0.55, 0.1), "magenta": (0.9, 0.2, 0.7), "white": (0.95, 0.95, 0.95),
    "black": (0.1, 0.1, 0.1), "gray": (0.5, 0.5, 0.5),
}


class LayoutError(ValueError):
    """A malformed layout file; the message names the file, the line and the problem."""


@dataclasses.dataclass(frozen=True)
class MapObject:
    """A named marker the robot can reach; each object is one subgoal predicate."""

    name: str
    pos: tuple[float, float]
    color: str
    aliases: tuple[str, ...]
    requires: tuple[str, ...]
    final: bool


@dataclasses.dataclass(frozen=True)
class MapSpec:
    """Everything the physics and the agent need to know about one map."""

    name: str
    description: str
    source: str
    cell_size: float
    origin: tuple[float, float]
    grid: tuple[str, ...]          # top line first
    walls: tuple[tuple[float, float, float, float], ...]  # merged boxes (cx, cy, hx, hy)
    starts: tuple[tuple[float, float], ...]
    objects: tuple[MapObject, ...]
    time_limit: int = 1000
    success_radius: float = 0.6
    start_noise: float = 0.1

    @property
    def subgoal_names(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.objects)

    @property
    def final_index(self) -> int:
        return next(i for i, o in enumerate(self.objects) if o.final)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(xmin, xmax, ymin, ymax) of the whole grid, walls included."""
        rows, cols = len(self.grid), len(self.grid[0])
        x0 = self.origin[0] - self.cell_size / 2
        y0 = self.origin[1] - self.cell_size / 2
        return x0, x0 + cols * self.cell_size, y0, y0 + rows * self.cell_size

    def cell_center(self, row: int, col: int) -> tuple[float, float]:
        """World centre of grid cell (row counted from the top line, col from the left)."""
        rows = len(self.grid)
        return (self.origin[0] + col * self.cell_size,
                self.origin[1] + (rows - 1 - row) * self.cell_size)

    def is_free(self, x: float, y: float) -> bool:
        """Whether world point (x, y) lies in a free (non-wall) cell."""
        xmin, _, ymin, _ = self.extent
        col = int(np.floor((x - xmin) / self.cell_size))
        row = len(self.grid) - 1 - int(np.floor((y - ymin) / self.cell_size))
        if not (0 <= row < len(self.grid) and 0 <= col < len(self.grid[0])):
            return False
        return self.grid[row][col] != WALL


def merge_walls(grid: tuple[str, ...]) -> list[tuple[int, int, int, int]]:
    """Cover the wall cells with few axis-aligned rectangles (row, col, n_rows, n_cols).

    Greedy: take the first uncovered wall cell in reading order, extend it right as far as
    walls go, then down while the whole run is uncovered wall. MJX computes every robot-wall
    pair each step, so fewer boxes means faster physics.
    """
    rows, cols = len(grid), len(grid[0])
    covered = np.zeros((rows, cols), bool)
    wall = np.array([[c == WALL for c in line] for line in grid])
    boxes = []
    for r in range(rows):
        for c in range(cols):
            if not wall[r, c] or covered[r, c]:
                continue
            w = 1
            while c + w < cols and wall[r, c + w] and not covered[r, c + w]:
                w += 1
            h = 1
            while r + h < rows and wall[r + h, c:c + w].all() and not covered[r + h, c:c + w].any():
                h += 1
            covered[r:r + h, c:c + w] = True
            boxes.append((r, c, h, w))
    return boxes


def _line_of(text: str, pattern: str, default: int = 1) -> int:
    """1-based line of the first match of `pattern` in `text`."""
    m = re.search(pattern, text, re.MULTILINE)
    return text.count("\n", 0, m.start()) + 1 if m else default


class _Parser:
    def __init__(self, source: str, text: str):
        self.source, self.text = source, text

    def fail(self, problem: str, line: int | None = None, fix: str = "") -> LayoutError:
        where = f"{self.source}:{line}" if line else self.source
        return LayoutError(f"{where}: {problem}" + (f" ({fix})" if fix else ""))

    def key_line(self, key: str) -> int:
        return _line_of(self.text, rf"^\s*{re.escape(key)}\s*=")

    def table_line(self, name: str) -> int:
        return _line_of(self.text, rf"^\s*\[objects\.{re.escape(name)}\]")

    def number(self, data: dict, key: str, default=None, positive=True, integer=False):
        if key not in data:
            if default is None:
                raise self.fail(f"missing required key '{key}'", fix=f"add '{key} = ...'")
            return default
        value = data[key]
        ok = isinstance(value, int) if integer else isinstance(value, (int, float))
        if isinstance(value, bool) or not ok or (positive and value <= 0):
            kind = "a positive integer" if integer else "a positive number"
            raise self.fail(f"'{key}' must be {kind}, got {value!r}", self.key_line(key))
        return value

    def point(self, value, what: str, line: int) -> tuple[float, float]:
        if (not isinstance(value, list) or len(value) != 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
            raise self.fail(f"{what} must be a list of two numbers [x, y], got {value!r}", line)
        return float(value[0]), float(value[1])

    def grid(self, data: dict) -> tuple[str, ...]:
        if "layout" not in data or not isinstance(data["layout"], str):
            raise self.fail("missing the 'layout' grid", fix='add layout = """...""" with "#" for walls')
        first = self.key_line("layout")
        # A multi-line string starting right after the opening quotes begins on the next line.
        lines = data["layout"].split("\n")
        while lines and not lines[-1].strip():
            lines.pop()
        offset = 0
        while lines and not lines[0].strip():
            lines.pop(0)
            offset += 1
        if not lines:
            raise self.fail("the layout grid is empty", first)
        start = first + 1 + offset if self.text.splitlines()[first - 1].rstrip().endswith('"""') else first + offset
        lines = [ln.rstrip() for ln in lines]
        width = len(lines[0])
        for i, ln in enumerate(lines):
            if len(ln) != width:
                raise self.fail(f"layout row {i + 1} has {len(ln)} cells but the first row has {width}",
                                start + i, "every row of the grid must have the same length")
        if len(lines) < 3 or width < 3:
            raise self.fail("the layout grid must be at least 3 x 3", start)
        for i, ln in enumerate(lines):
            edge = ln if i in (0, len(lines) - 1) else ln[0] + ln[-1]
            if any(c != WALL for c in edge):
                raise self.fail(f"layout row {i + 1} has a free cell on the border of the map",
                                start + i, "surround the map with '#' walls")
        if not any(c != WALL for ln in lines for c in ln):
            raise self.fail("the layout has no free cell", start)
        self.grid_start = start
        return tuple(lines)

    def cells(self, grid, letter, what: str, line: int) -> list[tuple[int, int]]:
        if not isinstance(letter, str) or len(letter) != 1 or letter in (WALL, ".", " "):
            raise self.fail(f"{what}: 'cell' must be a single marker letter of the grid, got {letter!r}", line)
        found = [(r, c) for r, ln in enumerate(grid) for c, ch in enumerate(ln) if ch == letter]
        if not found:
            raise self.fail(f"{what}: no cell of the layout is marked {letter!r}", line,
                            f"put {letter!r} in the grid or give pos = [x, y]")
        return found


def parse_layout(text: str, source: str = "<string>", name: str | None = None) -> MapSpec:
    """Parse the TOML text of a layout file into a `MapSpec` (raises `LayoutError`)."""
    p = _Parser(source, text)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        m = re.search(r"line (\d+)", str(err))
        raise p.fail(f"not valid TOML: {err}", int(m.group(1)) if m else None) from None
    unknown = sorted(set(data) - KNOWN_KEYS)
    if unknown:
        raise p.fail(f"unknown key '{unknown[0]}'", p.key_line(unknown[0]),
                     f"known keys: {', '.join(sorted(KNOWN_KEYS))}")
    name = name or data.get("name") or Path(source).stem
    cell = float(p.number(data, "cell_size", 1.0))
    origin = p.point(data.get("origin", [0.0, 0.0]), "'origin'", p.key_line("origin"))
    time_limit = int(p.number(data, "time_limit", 1000, integer=True))
    radius = float(p.number(data, "success_radius", 0.6))
    noise = float(p.number(data, "start_noise", 0.1, positive=False))
    grid = p.grid(data)
    spec = MapSpec(name=name, description=str(data.get("description", "")), source=source,
                   cell_size=cell, origin=origin, grid=grid, walls=(), starts=(), objects=())

    def located(entry: dict, what: str, line: int) -> list[tuple[float, float]]:
        if ("cell" in entry) == ("pos" in entry):
            raise p.fail(f"{what} needs exactly one of 'cell' or 'pos'", line)
        if "cell" in entry:
            return [spec.cell_center(r, c) for r, c in p.cells(grid, entry["cell"], what, line)]
        xy = p.point(entry["pos"], f"{what}: 'pos'", line)
        if not spec.is_free(*xy):
            raise p.fail(f"{what}: position {list(xy)} is inside a wall or outside the map", line)
        return [xy]

    start_entries = data.get("start")
    if not isinstance(start_entries, list) or not start_entries:
        raise p.fail("no start position", fix='add [[start]] with cell = "S" or pos = [x, y]')
    starts = []
    for i, entry in enumerate(start_entries):
        line = _line_of(text, r"^\s*\[\[start\]\]") + 0
        if not isinstance(entry, dict):
            raise p.fail(f"start {i + 1} must be a table", line)
        starts += located(entry, f"start {i + 1}", line)

    raw_objects = data.get("objects")
    if not isinstance(raw_objects, dict) or not raw_objects:
        raise p.fail("no objects", fix="add at least the final goal as [objects.goal] with final = true")
    objects = []
    for oname, entry in raw_objects.items():
        line = p.table_line(oname)
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", oname):
            raise p.fail(f"object name {oname!r} must be an identifier (letters, digits, _)", line)
        if not isinstance(entry, dict):
            raise p.fail(f"object '{oname}' must be a table", line)
        bad = sorted(set(entry) - OBJECT_KEYS)
        if bad:
            raise p.fail(f"object '{oname}': unknown key '{bad[0]}'", line,
                         f"known keys: {', '.join(sorted(OBJECT_KEYS))}")
        where = located(entry, f"object '{oname}'", line)
        if len(where) != 1:
            raise p.fail(f"object '{oname}': marker {entry['cell']!r} appears in {len(where)} cells", line,
                         "mark exactly one cell per object")
        color = entry.get("color", "gray")
        if color not in COLORS:
            raise p.fail(f"object '{oname}': unknown color {color!r}", line, f"use one of {', '.join(COLORS)}")
        aliases, requires = entry.get("aliases", []), entry.get("requires", [])
        for key, val in (("aliases", aliases), ("requires", requires)):
            if not isinstance(val, list) or not all(isinstance(v, str) for v in val):
                raise p.fail(f"object '{oname}': '{key}' must be a list of strings", line)
        final = entry.get("final", False)
        if not isinstance(final, bool):
            raise p.fail(f"object '{oname}': 'final' must be true or false", line)
        objects.append(MapObject(oname, where[0], color, tuple(aliases), tuple(requires), final))

    names = [o.name for o in objects]
    for o in objects:
        for req in o.requires:
            if req not in names or req == o.name:
                others = [n for n in names if n != o.name]
                raise p.fail(f"object '{o.name}' requires unknown subgoal '{req}'", p.table_line(o.name),
                             f"known objects: {', '.join(others)}" if others else
                             "the map has no other object; remove this requires or add the object it names")
    finals = [o.name for o in objects if o.final]
    if len(finals) != 1:
        raise p.fail(f"exactly one object must have final = true, found {len(finals)}"
                     + (f" ({', '.join(finals)})" if finals else ""))
    _check_acyclic(objects, p)

    boxes = []
    for r, c, h, w in merge_walls(grid):
        x0, y0 = spec.cell_center(r + h - 1, c)
        hx, hy = w * cell / 2, h * cell / 2
        boxes.append((x0 - cell / 2 + hx, y0 - cell / 2 + hy, hx, hy))
    return dataclasses.replace(spec, walls=tuple(boxes), starts=tuple(starts), objects=tuple(objects),
                               time_limit=time_limit, success_radius=radius, start_noise=noise)


def _check_acyclic(objects: list[MapObject], p: _Parser) -> None:
    requires = {o.name: set(o.requires) for o in objects}
    done: set[str] = set()
    while len(done) < len(requires):
        ready = [n for n, r in requires.items() if n not in done and r <= done]
        if not ready:
            cycle = _a_cycle(requires, done)
            raise p.fail(f"the 'requires' of objects {' -> '.join(cycle + cycle[:1])} form a cycle, so they can "
                         "never be reached", p.table_line(cycle[0]))
        done.update(ready)


def _a_cycle(requires: dict[str, set[str]], done: set[str]) -> list[str]:
    """The members of one cycle among the objects not `done`, in requires order: follow one
    unmet requirement from object to object until an object repeats."""
    path, node = [], sorted(set(requires) - done)[0]
    while node not in path:
        path.append(node)
        node = sorted(requires[node] - done)[0]
    return path[path.index(node):]


def load_layout(path: str | Path) -> MapSpec:
    """Read and parse a layout file (raises `LayoutError` naming the file)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise LayoutError(f"{path}: cannot read the layout file: {err.strerror}") from None
    return parse_layout(text, str(path), name=path.stem)
