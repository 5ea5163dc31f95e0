"""A run's JSONL logs (episodes.jsonl, evals.jsonl): rows appended per chunk and synced to disk,
cut back to a checkpoint on resume; a half-written last line (a crash mid-write) is dropped, and
any other line that is not a row is kept aside in FILE.damaged."""

from __future__ import annotations

import gzip
import json
import os
from pathlib import Path

from ldsc_jax import json_text


def append_rows(path: Path, rows: list[dict]) -> None:
    """Append `rows` as one write, flushed and fsynced."""
    if not rows:
        return
    with path.open("a") as f:
        f.write("".join(json.dumps(r) + "\n" for r in rows))
        f.flush()
        os.fsync(f.fileno())


def episode_log_path(run_dir: Path) -> Path:
    """A run's episodes.jsonl, or, where it has none, the gzipped copy an exported run holds
    (episodes.jsonl.gz; it may not exist either)."""
    log = run_dir / "episodes.jsonl"
    return log if log.exists() else log.with_name(log.name + ".gz")


def read_rows(path: Path) -> list[dict]:
    """The complete rows of a log, plain or gzipped (FILE.gz; a partial or unreadable line is
    skipped)."""
    if not path.exists():
        return []
    data = gzip.decompress(path.read_bytes()) if path.suffix == ".gz" else path.read_bytes()
    return [row for row in map(_row, data.splitlines()) if row is not None]


def cut_back(path: Path, chunk: int) -> list[int]:
    """Keep only the rows of chunks up to `chunk` (atomically): resuming from that checkpoint
    writes the later ones again, identically. A last line cut off mid-write (it has no newline)
    is dropped; any other line that is not a row (damaged) is kept aside, appended to
    FILE.damaged first. Returns the numbers of the lines kept aside."""
    if not path.exists():
        return []
    lines = path.read_bytes().split(b"\n")[:-1]        # the last piece: empty, or cut off mid-write
    keep, damaged = [], []
    for number, line in enumerate(lines, 1):
        row = _row(line)
        if row is not None and isinstance(row.get("chunk"), int):
            if row["chunk"] <= chunk:
                keep.append(row)
        elif line.strip():
            damaged.append(number)
    if damaged:
        with path.with_name(path.name + ".damaged").open("ab") as f:
            f.write(b"".join(lines[n - 1] + b"\n" for n in damaged))
            f.flush()
            os.fsync(f.fileno())
    write_atomic(path, "".join(json.dumps(r) + "\n" for r in keep))
    return damaged


def _row(line: bytes) -> dict | None:
    """The row a log's line holds, or None if it holds none."""
    try:
        row = json_text.loads(line)
    except ValueError:                  # not JSON, or not UTF-8
        return None
    return row if isinstance(row, dict) else None


def write_atomic(path: Path, text: str) -> None:
    """`path` holds `text` or its old content, never a mix (a temporary file, fsynced, renamed)."""
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(path)
