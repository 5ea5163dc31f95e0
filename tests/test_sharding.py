"""The seed axis sharded over devices: 4 CPU devices against 1, checkpoints across device
counts, the --devices flag.

The multi-device runs happen in one subprocess (tests/sharding_run.py) because
`--xla_force_host_platform_device_count=4` must be set before jax is imported, and the
other test modules import it in this process; it writes a report that the tests below read.

Why float leaves are compared with a tolerance (RTOL 1e-4, ATOL 1e-5 in sharding_run.py)
and not bitwise: every integer and boolean leaf (counters, option tables, replay indices,
episode outcomes) and the initial state are bitwise equal on 1, 2 and 4 devices, and the
programs do not communicate (each device runs `shard_map` of the vmapped per-seed step on
its own seeds; the compiled 4-device chunk has no collective), so no seed sees another.
The float leaves differ in the last bits (1e-6 after 80 steps) because XLA:CPU compiles
the per-device program differently: (a) a module with several partitions goes through
another simplification order, e.g. Adam's bias correction `m / (1 - b1^t)` became
`m * (1 / (1 - b1^t))` in the 1-device build and `m / ((1 - b1^t) * (sqrt(v_hat) + eps))`
in the 4-device one (checked on the HLO of ddpg.update alone); (b) reductions over a
batch of 8 seeds go to a library (YNN) fusion and over 2 seeds to a loop with a tree
reduction, which sum in different orders; (c) a batch of one seed drops the size-1 axis.
The same happens without any sharding when a seed runs alone rather than in a batch
(see test_agent.test_seed_in_a_batch_equals_the_seed_alone). The differences stay
at rounding level over these chunks and every finished episode (steps, return, success) is
the same. The contact solver's internals (qacc, its warm start, the constraint forces and efc_* rows) are solved
afresh from qpos and qvel at every substep and amplify the last bits near a wall, so they
get a looser tolerance (SOLVER_RTOL/ATOL in sharding_run.py) than the state they act on.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import pytest

from experiments import bench
from experiments import sweep as sweep_mod
from experiments import train as train_mod
from ldsc_jax import sharding

ROOT = Path(__file__).parent.parent
SHARDED_4 = {"devices": [4], "specs": ["P('seeds',)"], "rows_per_shard": [1], "shards_on_distinct_devices": True}


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("sharding")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    proc = subprocess.run([sys.executable, str(ROOT / "tests" / "sharding_run.py"), str(out)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-5000:]
    return json.loads((out / "report.json").read_text())


def same_up_to_rounding(cmp):
    return cmp["nonfloat_differing"] == [] and cmp["close"] and cmp["max_abs"] < 1e-4


def bitwise(cmp):
    return cmp["nonfloat_differing"] == [] and cmp["differing"] == []


def test_four_devices_train_like_one(report):
    assert report["device_count"] == 4
    assert bitwise(report["init_1_vs_4"])
    assert same_up_to_rounding(report["one_vs_four"]), report["one_vs_four"]
    assert report["one_vs_four"]["leaves"] > 200
    # Same device count, same program: resuming from the chunk-1 checkpoint is bitwise.
    assert bitwise(report["resume_4_vs_cli"])


def test_state_leaves_are_sharded_over_the_four_devices(report):
    placement = report["trained_4_placement"]
    assert {k: placement[k] for k in SHARDED_4} == SHARDED_4 and placement["leaves"] > 200
    assert {k: report["structural_4_placement"][k] for k in SHARDED_4} == SHARDED_4


def test_structural_update_on_four_devices(report):
    assert report["structural_trained"] == [[True] * 4, [True] * 4]    # every seed's goal option fitted
    assert same_up_to_rounding(report["structural_1_vs_4"])


@pytest.mark.parametrize("n", [2, 1])
def test_four_device_checkpoint_restores_on_fewer_devices_and_continues(report, n):
    assert report["checkpoint_steps"] == [1, 2] and report[f"restored_{n}_chunk"] == 2
    assert bitwise(report[f"restored_{n}_vs_saved"])                   # the same numbers ...
    expect = {"devices": [n], "specs": ["P('seeds',)"], "rows_per_shard": [4 // n], "shards_on_distinct_devices": True}
    for key in (f"restored_{n}_placement", f"continue_{n}_placement"):
        assert {k: report[key][k] for k in expect} == expect              # ... laid out for n devices
    assert same_up_to_rounding(report[f"continue_{n}_vs_4"])
    assert report[f"continue_{n}_same_episodes"] and report["episodes_in_chunk_3"] > 0


def test_uneven_seed_counts_use_the_largest_dividing_device_count(report):
    assert report["devices_for"] == [2, 2, 3, 4, 1, 4]
    note = report["devices_for_stderr"]
    assert note.count("8 seeds do not divide over 3 devices; using 2 (4 seeds each)") == 1   # said once
    assert "6 seeds do not divide over 4 devices; using 3" in note and note.count("\n") == 3


def test_cli_devices_flag(report):
    assert report["cli_rc"] == 0
    summary = report["cli_summary"]
    assert summary["devices"] == 4 and summary["seeds"] == 4 and summary["chunks"] == 2
    assert len(summary["final_eval"]["success_rate"]) == 4


@pytest.mark.parametrize("value", ["0", "-1", "many", "1.5", str(jax.device_count() + 1)])
@pytest.mark.parametrize("program", ["train", "sweep", "bench"])
def test_bad_devices_value_exits_2_naming_the_flag(tmp_path, capsys, program, value):
    out = tmp_path / "never"
    if program == "train":
        rc = train_mod.main(["--devices", value, "--out", str(out)])
    elif program == "sweep":
        rc = sweep_mod.main(["--devices", value, "--out", str(out)])
    else:
        rc = bench.main(["train", "--devices", value])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: --devices") and err.count("\n") == 1, err
    expected = "positive integer" if value in ("many", "1.5") else f"between 1 and the {jax.device_count()}"
    assert expected in err
    assert not out.exists()


def test_devices_for_refuses_counts_the_machine_lacks():
    with pytest.raises(ValueError, match="devices must be between 1 and"):
        sharding.devices_for(4, jax.device_count() + 1)
    with pytest.raises(ValueError, match="devices must be between 1 and"):
        sharding.devices_for(4, 0)
