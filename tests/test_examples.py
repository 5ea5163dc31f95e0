"""The examples run as a user runs them."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).parent.parent


def test_quickstart_trains_evaluates_and_lists_the_options(tmp_path):
    out = tmp_path / "qs"
    proc = subprocess.run([sys.executable, "examples/quickstart.py", "--out", str(out)], cwd=ROOT,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert any(l.startswith("trained 2 seeds for ") for l in lines)
    for seed in (0, 1):
        assert any(l.startswith(f"seed {seed}: greedy success ") for l in lines), proc.stdout
    # Every seed lists its global option of each subgoal, from the checkpoint it loaded.
    assert sum("key slot 0 global trained" in l for l in lines) == 2
    assert sum("door slot 0 global trained" in l for l in lines) == 2
    assert (out / "checkpoints").is_dir() and (tmp_path / "qs-inputs" / "key_and_door.toml").exists()
    assert "Traceback" not in proc.stderr and "WARNING" not in proc.stderr
