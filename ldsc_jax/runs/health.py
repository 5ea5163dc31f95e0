"""Seeds whose parameters became NaN or Inf: frozen, reported, and left out of the means.

Seeds never interact (each is its own vmapped lane), so one diverging seed cannot harm the
others; this keeps it from being trained on or reported as if it were alive. After every
chunk the run checks each seed's learned parameters (one reduction, one host sync); a seed
with a non-finite one is frozen: its state is kept as it was at that chunk's end (written back
after every later chunk), its episodes are no longer logged, and its evaluation entries are
null, which the summaries and tables skip (counting the frozen seeds beside them).
"""

from __future__ import annotations

import sys
from typing import Any

import jax
import numpy as np

from ldsc_jax.train import Trainer


class FrozenSeeds:
    """The frozen seeds of a run ({seed: chunk at which it was frozen}) and their kept states;
    the check and the write-back are the trainer's programs (`nonfinite_seeds`, `put_seed`)."""

    def __init__(self, trainer: Trainer, frozen: dict[int, int] | None = None, state: Any = None):
        self.trainer = trainer
        self.at: dict[int, int] = dict(frozen or {})
        self._kept = {s: jax.tree.map(lambda x: x[s], state) for s in self.at} if state is not None else {}

    def after_chunk(self, state: Any, chunk: int, desc: str | None = None) -> Any:
        """Freeze the seeds whose parameters are no longer finite; put every frozen seed back
        to its kept state."""
        bad = self.trainer.nonfinite_seeds(state)
        for s in np.nonzero(bad)[0]:
            s = int(s)
            if s not in self.at:
                self.at[s] = chunk
                self._kept[s] = jax.tree.map(lambda x: x[s], state)
                print(f"{desc + ': ' if desc else ''}seed {s}: parameters became NaN or Inf in chunk {chunk}; "
                      "frozen, left out of the means", file=sys.stderr)
        for s, one in self._kept.items():
            state = self.trainer.put_seed(state, s, one)
        return state

    def keep_rows(self, rows: list[dict]) -> list[dict]:
        """The episode rows of seeds that are not frozen."""
        return [r for r in rows if r["seed"] not in self.at] if self.at else rows

    def blank(self, evaluation: dict[str, Any]) -> dict[str, Any]:
        """`evaluation` with null per-seed entries for the frozen seeds (also per task)."""
        if not self.at:
            return evaluation
        out = dict(evaluation)
        for key, value in evaluation.items():
            if isinstance(value, list) and len(value) == self.trainer.n_seeds:
                out[key] = [None if s in self.at else v for s, v in enumerate(value)]
        if "by_task" in out:
            out["by_task"] = [self.blank(t) for t in out["by_task"]]
        return out

    def as_json(self) -> dict[str, int]:
        return {str(s): c for s, c in sorted(self.at.items())}
