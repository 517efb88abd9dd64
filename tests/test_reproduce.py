"""The reproduction script (m2h_jax.eval.reproduce): every command parses with the real command
lines, every run folder it names is the one the flags give, steps come after what they read,
and done steps are skipped."""

from __future__ import annotations

import shlex
import sys

import numpy as np
import pytest

from m2h_jax.config import load_config
from m2h_jax.eval import cli as eval_cli
from m2h_jax.eval import report
from m2h_jax.eval import reproduce as R
from m2h_jax.train import PRESETS, build_parser, policy_run_dir, task_config_path


def _parse(step: R.Step):
    parser = build_parser() if step.module == "m2h_jax.train" else eval_cli.build_parser()
    return parser.parse_args(step.argv[3:])


def _config(args):
    config = args.config if args.config is not None else task_config_path(args.env)
    return load_config(config, args.overrides, base_overrides=PRESETS[args.preset])


def _run_dir(step: R.Step) -> str:
    """The run folder the step's flags name, as train / eval compute it."""
    args = _parse(step)
    learner = getattr(args, "learner", "move2hear")
    return str(policy_run_dir(_config(args), args.preset, args.env, learner))


def test_every_step_parses_and_names_its_own_folder():
    names = [s.name for s in R.STEPS]
    assert len(set(names)) == len(names)
    for step in R.STEPS:
        args = _parse(step)
        assert args.env in ("near", "far")
        # The done marker lies in the run folder the flags hash to (train: the run itself;
        # eval: the default Move2Hear run it evaluates).
        assert step.done.startswith(_run_dir(step) + "/"), step.name
        if step.module == "m2h_jax.train":
            assert step.argv[-1] == "--resume" and step.done.endswith("/final_eval.json")
        else:
            eval_cli._check(args)  # the eval's own flag checks


def test_steps_come_after_the_runs_they_read():
    made: set[str] = set()
    for step in R.STEPS:
        args = _parse(step)
        cfg = _config(args)
        if cfg.ppo.nav_init_from is not None:
            assert cfg.ppo.nav_init_from in made, f"{step.name} warm-starts from a later run"
        if step.module == "m2h_jax.eval":
            assert _run_dir(step) in made, f"{step.name} evaluates a run not trained before it"
            bargs = args.overrides if args.baseline_overrides is None else args.baseline_overrides
            for kind in {"novelty", "avnav"} & set(args.methods):
                bcfg = load_config(task_config_path(args.env), bargs,
                                   base_overrides=PRESETS[args.preset])  # fmt: skip
                assert str(policy_run_dir(bcfg, args.preset, args.env, kind)) in made, kind
        else:
            made.add(_run_dir(step))
    # The far Table 2's Move2Hear is the third budget, warm-started twice.
    t2 = next(s for s in R.STEPS if s.name == "eval-far-table2")
    assert _run_dir(t2) == "runs/far-cpu-697730f9"


def _write_table(folder, methods: list[str], name: str):
    rng = np.random.default_rng(0)
    res = {m: {"si_sdr": rng.normal(size=(3, 8)), "stft_distance": rng.normal(size=(3, 8))}
           for m in methods}  # fmt: skip
    tables = {"Heard": report.results_table(res, "Move2Hear")}
    report.write_tables(folder, name, tables, title="x (w/o vision: not trained)")


def test_done_markers_read_real_tables(tmp_path):
    step = next(s for s in R.STEPS if s.name == "eval-far-table2")
    folder = tmp_path / step.done.rsplit("/", 1)[0]
    assert not step.is_done(tmp_path)
    _write_table(folder, ["Stand In-Place", "Random", "Move2Hear"], "table_far")
    assert not step.is_done(tmp_path)  # the table lacks the learned baselines' rows
    _write_table(folder, ["Stand In-Place", "Novelty", "AV Navigator", "Move2Hear"], "table_far")
    assert step.is_done(tmp_path)
    # An ablation table whose title says w/o vision was not trained is not done.
    abl = next(s for s in R.STEPS if s.name == "eval-far-table3")
    folder = tmp_path / abl.done.rsplit("/", 1)[0]
    _write_table(folder, ["w/o f_R", "Move2Hear"], "ablations_far")
    assert not abl.is_done(tmp_path)
    _write_table(folder, ["w/o f_R", "w/o vision", "Move2Hear"], "ablations_far")
    assert abl.is_done(tmp_path)


def test_main_skips_done_steps_and_runs_the_rest(tmp_path, monkeypatch, capsys):
    calls = []
    monkeypatch.setattr(R.subprocess, "call", lambda argv, cwd: calls.append(argv) or 0)
    first = R.STEPS[0]
    (tmp_path / first.done).parent.mkdir(parents=True)
    (tmp_path / first.done).write_text("{}")
    assert R.main(["--root", str(tmp_path), "--only", first.name, R.STEPS[1].name]) == 0
    assert calls == [R.STEPS[1].argv]
    assert calls[0][:3] == [sys.executable, "-m", "m2h_jax.train"]
    out = capsys.readouterr().out
    assert "[1/1] near-novelty" in out and shlex.join(R.STEPS[1].args) in out
    # A failing step stops the run with its exit code.
    monkeypatch.setattr(R.subprocess, "call", lambda argv, cwd: 3)
    assert R.main(["--root", str(tmp_path), "--only", R.STEPS[1].name, R.STEPS[2].name]) == 3
    assert "failed with exit code 3" in capsys.readouterr().err
    # --list and --dry-run run nothing; an unknown name is refused by name.
    calls.clear()
    monkeypatch.setattr(R.subprocess, "call", lambda argv, cwd: calls.append(argv) or 0)
    assert R.main(["--root", str(tmp_path), "--list"]) == 0
    assert R.main(["--root", str(tmp_path), "--dry-run"]) == 0
    assert calls == []
    listing = capsys.readouterr().out
    assert f"{first.name:16s} done" in listing and "near-novelty     to do" in listing
    with pytest.raises(SystemExit, match="unknown step.*far-m2h-9"):
        R.main(["--only", "far-m2h-9"])
