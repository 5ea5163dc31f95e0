"""Training hashes: digests of a short training run of one method on the test room (the whole
final state, the episode log and the evaluations). A change that must leave training bitwise
the same gives the same line before and after it. `scripts/training_hashes.py` prints these
lines; `tests/test_claims.py` recomputes those recorded with the main job's committed results
(docs/results/quick_sweep/training_hashes.txt).

The bits depend on the host as well as the code: XLA compiles the CPU program for the processor it
runs on, so another processor family or instruction set rounds some operations differently, and so
may another jax. `host_key` names what they depend on; lines are compared only between
hosts of one key.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path
from typing import Iterable, Sequence

import jax
import numpy as np

from ldsc_jax.agents.config import ExperimentConfig, method_config
from ldsc_jax.host import cpu_fields
from ldsc_jax.runs.loop import run
from ldsc_jax.runs.restore import load
from ldsc_jax.runs.spec import RunSpec

# The test room and its tree, in a checkout's tests/data.
DATA = Path(__file__).resolve().parents[2] / "tests" / "data"
SMALL = ("ddpg.hidden=[32,32]", "replay_capacity=5000", "smdp_capacity=500", "example_capacity=64", "gestation=2")
EPISODES = 12
# The processor's vector and fused instructions that change how XLA's CPU code rounds.
FLOAT_ISA = ("fma", "avx2", "avx512f", "avx512_vnni", "avx512_bf16", "avx512_fp16", "amx_tile")
# XLA flags that change the CPU program's arithmetic (the tests' --xla_llvm_disable_expensive_passes does not).
NUMERIC_XLA_FLAGS = ("max_isa", "fast_math", "fast_min_max", "precision")


def host_key() -> str:
    """What training's bits depend on besides the code: the processor's vendor and `FLOAT_ISA`
    flags, the `NUMERIC_XLA_FLAGS` among `XLA_FLAGS`, and the jax version, e.g. `GenuineIntel fma avx2 avx512f
    avx512_vnni; jax 0.10.2`. (MJX 4.1.0 and 4.2.0 train the same bits.)"""
    cpu = cpu_fields()
    vendor, flags = cpu.get("vendor_id", os.uname().machine), set(cpu.get("flags", "").split())
    numeric = [f for f in os.environ.get("XLA_FLAGS", "").split() if any(k in f for k in NUMERIC_XLA_FLAGS)]
    return "; ".join([" ".join([vendor, *(f for f in FLOAT_ISA if f in flags)]),
                      *([f"XLA_FLAGS={' '.join(numeric)}"] if numeric else []), f"jax {jax.__version__}"])


def digest(chunks: Iterable[bytes]) -> str:
    """The first 16 hex digits of the SHA-256 of the concatenated `chunks`."""
    h = hashlib.sha256()
    for c in chunks:
        h.update(c)
    return h.hexdigest()[:16]


def hash_config(method: str, data: Path = DATA, overrides: Sequence[str] = ()) -> ExperimentConfig:
    """The settings `method` trains with on the test room (its tree for LDSC), small networks and
    buffers, then `overrides` (KEY=VALUE)."""
    return method_config(ExperimentConfig(method=method, map=str(data / "tiny_room.toml"),
                                          tree=str(data / "tiny_room_tree.json") if method == "ldsc" else None),
                         (*SMALL, *overrides))


def hash_spec(episodes: int = EPISODES) -> RunSpec:
    """The run settings of a hash run: 2 seeds, evaluations every 3 chunks, checkpoints every 2."""
    return RunSpec(seeds=2, episodes=episodes, chunk_steps=100, eval_every=3, eval_episodes=2,
                   checkpoint_every=2, base_seed=3)


def training_hash_line(method: str, episodes: int = EPISODES, data: Path = DATA,
                       overrides: Sequence[str] = ()) -> str:
    """Train `method` for `episodes` episodes on the test room (with `overrides`) in a temporary
    folder and return its line: `METHOD state H episodes H evals H chunks N` (the method padded to
    14 characters)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / method
        run(hash_config(method, data, overrides), hash_spec(episodes), out, progress=False)
        _, state, meta = load(out)
        leaves = [np.asarray(x).tobytes() for x in jax.tree.leaves(state)]
        return (f"{method:14s} state {digest(leaves)} episodes {digest([(out / 'episodes.jsonl').read_bytes()])} "
                f"evals {digest([(out / 'evals.jsonl').read_bytes()])} chunks {meta['chunk']}")
