"""One writer per run folder: a lock file with the writer's PID and host, taken before anything
is written; a lock whose process is gone (same host) is stale and taken over."""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

from ldsc_jax.runs.spec import BadInput

LOCK_NAME = ".lock"


class RunLock:
    """`with RunLock(folder):` holds the folder for this process, or raises BadInput naming the
    process that holds it."""

    def __init__(self, folder: Path):
        self.path = Path(folder) / LOCK_NAME
        self.held = False

    def __enter__(self) -> "RunLock":
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def acquire(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        mine = json.dumps({"pid": os.getpid(), "host": socket.gethostname()})
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                holder = self._holder()
                if holder is not None and not self._stale(holder):
                    raise BadInput(f"{self.path.parent}: another run is writing here (pid {holder['pid']} on "
                                   f"{holder['host']}); wait for it to finish, choose another --out, or delete {self.path} "
                                   "if that process is not a run") from None
                self.path.unlink(missing_ok=True)      # stale or unreadable: the writer is gone
                continue
            with os.fdopen(fd, "w") as f:
                f.write(mine)
            self.held = True
            return
        raise BadInput(f"{self.path}: cannot take the run folder's lock; remove this file if no run is writing here")

    def release(self) -> None:
        if self.held:
            self.path.unlink(missing_ok=True)
            self.held = False

    def _holder(self) -> dict | None:
        try:
            holder = json.loads(self.path.read_text())
            return holder if isinstance(holder, dict) and {"pid", "host"} <= set(holder) else None
        except (OSError, ValueError):
            return None

    @staticmethod
    def _stale(holder: dict) -> bool:
        """Whether the holder is a process of this host that no longer runs (one of another host
        cannot be checked, so it is never stale)."""
        if holder["host"] != socket.gethostname():
            return False
        try:
            os.kill(int(holder["pid"]), 0)
        except ProcessLookupError:
            return True
        except (PermissionError, ValueError, TypeError):
            return False
        return False
