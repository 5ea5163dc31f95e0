"""`experiments.progress`: per-seed training success by window, from a plain or gzipped episode log."""

import gzip
import json

import pytest

from experiments import progress as progress_cli
from ldsc_jax.runs import EXIT_BAD_INPUT, BadInput
from ldsc_jax.runs.progress import episode_log, training_windows

# Seed 0: 5 episodes, successes 1 0 1 1 0; seed 1: 3 episodes, none.
EPISODES = ([dict(seed=0, success=s, subgoals_reached=k, options_in_use=n)
             for s, k, n in [(1, 2, 0), (0, 1, 1), (1, 2, 1), (1, 2, 2), (0, 0, 3)]]
            + [dict(seed=1, success=0, subgoals_reached=0, options_in_use=0) for _ in range(3)])


def _write(path, rows, gz=False):
    text = "".join(json.dumps(r) + "\n" for r in rows)
    if gz:
        (path / "episodes.jsonl.gz").write_bytes(gzip.compress(text.encode()))
    else:
        (path / "episodes.jsonl").write_text(text)


def test_windows_are_each_seeds_success_share_per_consecutive_block_with_a_shorter_last():
    w = training_windows(EPISODES, window=2)
    assert w[0]["success"] == [50.0, 100.0, 0.0]           # (1,0) (1,1) (0)
    assert w[0]["episodes"] == 5 and w[0]["options_in_use"] == 3
    assert w[0]["subgoals_last"] == pytest.approx(1.0)       # the last 2: 2 and 0
    assert w[1]["success"] == [0.0, 0.0] and w[1]["episodes"] == 3


@pytest.mark.parametrize("gz", [False, True])
def test_the_cli_reads_a_plain_or_gzipped_log_and_writes_json(tmp_path, capsys, gz):
    _write(tmp_path, EPISODES, gz)
    out = tmp_path / "w.json"
    assert progress_cli.main([str(tmp_path), "--window", "3", "--json", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("seed 0: 5 episodes | success % per 3: 67 50 |")
    assert json.loads(out.read_text())["1"]["success"] == [0.0]


def test_a_folder_without_a_log_and_a_bad_window_are_refused_with_exit_2(tmp_path, capsys):
    assert progress_cli.main([str(tmp_path)]) == EXIT_BAD_INPUT
    assert "no episodes.jsonl" in capsys.readouterr().err
    _write(tmp_path, EPISODES)
    assert progress_cli.main([str(tmp_path), "--window", "0"]) == EXIT_BAD_INPUT
    assert "--window 0" in capsys.readouterr().err
    with pytest.raises(BadInput):
        episode_log(tmp_path / "missing")
