"""The `--against` harness of benchmarks/train_throughput.py: it refuses unequal specs and says
which fields differ, and the documented `--set`s pin this tree to f81d6f4's spec."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks import throughput_side as side  # noqa: E402
from benchmarks import train_throughput as tt  # noqa: E402

# docs/throughput.md: the defaults that moved since f81d6f4, at f81d6f4's values.
PIN_F81D6F4 = ("acoustics.source_offset=0.0", "acoustics.source_directivity=omni",
               "pretrain.steps=3000", "pretrain.detach_binaural=false",
               "sounds.clips_per_class=300")  # fmt: skip


def test_spec_mismatch_names_each_differing_field():
    per = {"tree": [{"config": {"a.x": "1", "b.y": "2"}}],
           "against": [{"config": {"a.x": "1", "b.y": "3", "c.z": "4"}}]}  # fmt: skip
    msg = tt._spec_mismatch("cpu", per)
    assert "preset cpu" in msg and "--set KEY=VALUE" in msg
    assert "b.y: 2 here, 3 there" in msg
    assert "c.z: <absent> here, 4 there" in msg
    assert "a.x" not in msg


def test_the_documented_sets_pin_this_tree_to_f81d6f4s_run_name():
    from m2h_jax.rl.learners import MOVE2HEAR
    from m2h_jax.runs import policy_run_dir

    cfg = side._config("cpu", PIN_F81D6F4)
    # near-cpu-66b9ec84: the name f81d6f4's own code gives its cpu preset (read off a worktree
    # of f81d6f4 on 2026-12-22); the spec hash compares exactly this name and the world shapes.
    assert policy_run_dir(cfg, "cpu", "near", MOVE2HEAR).name == "near-cpu-66b9ec84"
    assert policy_run_dir(side._config("cpu"), "cpu", "near", MOVE2HEAR).name != "near-cpu-66b9ec84"
    flat = side.flat_config("cpu", PIN_F81D6F4)
    assert flat["acoustics.source_directivity"] == "'omni'"
    assert flat["pretrain.detach_binaural"] == "False"
