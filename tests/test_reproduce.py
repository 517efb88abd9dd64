"""The reproduction script (m2h_jax.experiments.reproduce): every command parses with the real
command lines, every run folder it names is the one the flags give, steps come after what they
read, and done steps are skipped."""

from __future__ import annotations

import os
import shlex
import sys
from pathlib import Path

import numpy as np
import pytest

from m2h_jax.config import load_config
from m2h_jax.eval import cli as eval_cli
from m2h_jax.experiments import reproduce as R
from m2h_jax.report import tables as report
from m2h_jax.report.names import name
from m2h_jax.rl.learners import LEARNERS as L
from m2h_jax.rl.learners import baselines
from m2h_jax.runs import PRESETS, policy_run_dir, task_config_path
from m2h_jax.runs import separator_run_dir as default_run_dir
from m2h_jax.train import build_parser


def _parse(step: R.Step):
    parser = build_parser() if step.module == "m2h_jax.train" else eval_cli.build_parser()
    return parser.parse_args(step.argv[3:])


def _config(args):
    config = args.config if args.config is not None else task_config_path(args.env)
    return load_config(config, args.overrides, base_overrides=PRESETS[args.preset])


def _run_dir(step: R.Step) -> str:
    """The run folder the step's flags name, as train / eval compute it."""
    args = _parse(step)
    if getattr(args, "stage", None) == "pretrain":
        return str(default_run_dir(_config(args), args.preset))
    learner = getattr(args, "learner", "move2hear")
    return str(policy_run_dir(_config(args), args.preset, args.env, L[learner]))


@pytest.mark.parametrize("plan", sorted(R.PLANS))
def test_every_step_parses_and_names_its_own_folder(plan, tmp_path):
    names = [s.name for s in R.steps(plan)]
    assert len(set(names)) == len(names)
    for step in R.steps(plan):
        args = _parse(step)
        assert args.env in ("near", "far") or step.name == "separators"
        # The done marker lies in the run folder the flags hash to (train: the run itself;
        # eval: the default Move2Hear run it evaluates).
        assert step.done.startswith(_run_dir(step) + "/"), step.name
        if step.module == "m2h_jax.train":
            marker = "/pretrain_metrics.json" if step.name == "separators" else "/final_eval.json"
            assert step.done.endswith(marker) and step.argv_at(tmp_path) == step.argv
            (tmp_path / Path(step.done).parent / "ckpt" / "2").mkdir(parents=True)
            assert step.argv_at(tmp_path) == [*step.argv, "--resume"]  # a begun run resumes
        else:
            eval_cli.check(eval_cli.EvalOptions.from_args(args))  # the eval's own flag checks


def _reads(step: R.Step) -> set[str]:
    """The run folders a step reads, from its flags alone: the separators (every step after
    them), a training run's warm start, and for an evaluation the Move2Hear run (with pi_Q's
    near run when far), the learned baselines it compares and the w/o-vision run whose row it
    must hold."""
    if step.name == "separators":
        return set()
    args = _parse(step)
    cfg = _config(args)
    reads = {str(default_run_dir(cfg, args.preset))}
    near = str(policy_run_dir(cfg, args.preset, "near", L["move2hear"]))
    if step.module == "m2h_jax.train":
        if cfg.nav.init_from is not None:
            reads.add(cfg.nav.init_from)
        if args.env == "far" and args.learner == "move2hear" and not args.no_final_table:
            reads.add(near)  # the composite's final table
        return reads
    reads.add(_run_dir(step))
    if args.env == "far":
        reads.add(near)
    bargs = args.overrides if args.baseline_overrides is None else args.baseline_overrides
    bcfg = load_config(task_config_path(args.env), bargs, base_overrides=PRESETS[args.preset])
    learned = {"novelty", "avnav"} if args.env == "far" else {"novelty"}
    kinds = learned & set(args.methods) if args.methods else learned  # none given: all
    if "| w/o vision" in step.holds:  # elsewhere the ablations say "not trained" and go on
        kinds.add("novision")
    for kind in kinds:
        c = cfg if kind == "novision" else bcfg
        reads.add(str(policy_run_dir(c, args.preset, args.env, L[kind])))
    return reads


def _heuristic_reads(step: R.Step) -> set[str]:
    """The heuristic baselines' own f_R runs an evaluation reads where they exist (it adapts
    Move2Hear's f_R where they do not: round 11's plan has none)."""
    if step.module != "m2h_jax.eval":
        return set()
    args = _parse(step)
    cfg = _config(args)
    kinds = [r.name for r in baselines(args.env, learned=False)]
    kinds = [k for k in kinds if not args.methods or k in args.methods
             or name(k) in args.methods]  # fmt: skip
    return {str(policy_run_dir(cfg, args.preset, args.env, L[k])) for k in kinds}


@pytest.mark.parametrize("plan", sorted(R.PLANS))
def test_steps_need_the_runs_they_read_and_come_after_them(plan):
    steps = R.steps(plan)
    folder = {_run_dir(s): s.name for s in steps if s.module == "m2h_jax.train"}
    assert len(folder) == sum(s.module == "m2h_jax.train" for s in steps)  # one folder each
    seen: set[str] = set()
    for step in steps:
        need = {folder[r] for r in _reads(step)}
        need |= {folder[r] for r in _heuristic_reads(step) if r in folder}
        assert need == set(step.needs), step.name
        assert need <= seen, f"{step.name} is listed before a step it needs"
        seen.add(step.name)
    if plan != "round11":
        return
    # The far Table 2's Move2Hear is the third budget, warm-started twice; the first two
    # budgets skip their final tables (so they need no pi_Q).
    t2 = next(s for s in R.steps("round11") if s.name == "eval-far-table2")
    assert _run_dir(t2) == "runs/far-cpu-e1211a38"
    skip = {s.name for s in R.steps("round11") if "--no-final-table" in s.args}
    assert skip == {"far-m2h-1", "far-m2h-2"}


def test_plans_are_plain_data_resolved_on_demand():
    """Importing reproduce resolves nothing (no config read); the plans' heuristic rows are the
    registry's baselines, in table order."""
    from m2h_jax.experiments import plans

    assert all(isinstance(p, plans.Planned) for plan in plans.PLANS.values() for p in plan)
    for task in ("near", "far"):
        assert list(plans._HEURISTIC[task]) == [r.name for r in baselines(task, learned=False)]
    R.steps.cache_clear()
    assert R.steps.cache_info().currsize == 0
    assert R.steps("round11") is R.steps("round11")  # resolved once


def test_tables_plan_budgets_and_seeds():
    """Issue 27: every policy and every heuristic baseline's f_R at >= 1 M env steps (the
    same number of refiner updates as Move2Hear's), two Move2Hear seeds per task, each far
    seed composed with the same seed's pi_Q."""
    from m2h_jax.rl import learners
    from m2h_jax.training import baseline_refiner as br

    steps = [s for s in R.steps("tables") if s.name != "separators" and s.module == "m2h_jax.train"]
    m2h_updates = {s.updates() for s in steps if "-m2h-" in s.name}
    assert len(m2h_updates) == 1
    heuristic = set()
    for step in steps:
        args = _parse(step)
        cfg = _config(args)
        spec = learners.spec_from_config(cfg, args.env, cfg.nets)
        assert step.updates() * spec.rollout * spec.num_envs >= 1_000_000, step.name
        assert step.updates() in m2h_updates, step.name  # the same budget for every policy
        if args.learner in {r.name for r in baselines(args.env, learned=False)}:
            assert br.refiner_env_steps(spec, step.updates()) >= 1_000_000, step.name
            heuristic.add((args.env, args.learner))
    seeds = {s.name: _config(_parse(s)).ppo.seed for s in steps if "-m2h-" in s.name}
    assert seeds == {"near-m2h-s0": 0, "near-m2h-s1": 1, "far-m2h-s0": 0, "far-m2h-s1": 1}
    # The paper's heuristic rows (Tables 1-2; DoA near-target only), stated here by hand.
    assert heuristic == ({("near", k) for k in ("stand", "rotate", "doa", "random", "proximity")}
                         | {("far", k) for k in ("stand", "rotate", "random", "proximity")})


def test_tables_mini_plan_budgets_seeds_and_episodes():
    """Issue 44: at the mini preset every policy trains >= 1 M env steps (the heuristic
    baselines' f_R too), Move2Hear with three seeds per task (each far seed with its own
    pi_Q), Novelty and AV Navigator with two, in the issue's priority order; every cell is
    evaluated on the test split at 1000 episodes x 3 seeds."""
    from m2h_jax.rl import learners
    from m2h_jax.training import baseline_refiner as br

    steps = [s for s in R.steps("tables-mini") if s.name != "separators"]
    train = [s for s in steps if s.module == "m2h_jax.train"]
    for step in train:
        args = _parse(step)
        assert args.preset == "mini", step.name
        cfg = _config(args)
        spec = learners.spec_from_config(cfg, args.env, cfg.nets)
        assert step.updates() * spec.rollout * spec.num_envs >= 1_000_000, step.name
        if args.learner in {r.name for r in baselines(args.env, learned=False)}:
            assert br.refiner_env_steps(spec, step.updates()) >= 1_000_000, step.name
    seeds = {}
    for step in train:
        args = _parse(step)
        seeds.setdefault((args.env, args.learner), set()).add(_config(args).ppo.seed)
    assert seeds[("near", "move2hear")] == seeds[("far", "move2hear")] == {0, 1, 2}
    assert seeds[("near", "novelty")] == seeds[("far", "novelty")] == {0, 1}
    assert seeds[("far", "avnav")] == {0, 1}
    for s in (0, 1, 2):  # seed s's far composite reads seed s's pi_Q
        assert f"near-m2h-s{s}" in next(t for t in train if t.name == f"far-m2h-s{s}").needs
    # Priority: Move2Hear near, Move2Hear far, the heuristics' f_R, learned baselines, ablations.
    kind = [("m2h-" in t.name and t.name.startswith("near")) * 1 or ("m2h-" in t.name) * 2
            or t.name.endswith("-fr") * 3 or ("novision" in t.name) * 5 or 4 for t in train]
    assert kind == sorted(kind)
    for step in (s for s in steps if s.module == "m2h_jax.eval"):
        args = _parse(step)
        assert (args.split, args.episodes, args.seeds) == ("test", 1000, 3), step.name


def test_tables_plan_runs_every_suite_on_the_test_split():
    """Issue 27's evaluation: every part of the paper's (main tables, ablations, noise, k = 3,
    the far navigation, T_N on val) and the viewer's media, each after the runs it reads."""
    from m2h_jax.eval.options import SUITES

    evals = [_parse(s) for s in R.steps("tables") if s.module == "m2h_jax.eval"]
    assert {x for a in evals for x in a.suites} == set(SUITES)
    assert {a.split for a in evals} == {"test"}
    assert {a.env for a in evals if {"nav", "switch"} & set(a.suites)} == {"far"}


def _write_table(folder, methods: list[str], name: str):
    rng = np.random.default_rng(0)
    res = {m: {"si_sdr": rng.normal(size=(3, 8)), "stft_distance": rng.normal(size=(3, 8))}
           for m in methods}  # fmt: skip
    tables = {"Heard": report.results_table(res, "Move2Hear")}
    report.write_tables(folder, name, tables, title="x (w/o vision: not trained)")


def test_done_markers_read_real_tables(tmp_path):
    step = next(s for s in R.steps("round11") if s.name == "eval-far-table2")
    folder = tmp_path / step.done.rsplit("/", 1)[0]
    assert not step.is_done(tmp_path)
    _write_table(folder, ["Stand In-Place", "Random", "Move2Hear"], "table_far")
    assert not step.is_done(tmp_path)  # the table lacks the learned baselines' rows
    _write_table(folder, ["Stand In-Place", "Novelty", "AV Navigator", "Move2Hear"], "table_far")
    assert step.is_done(tmp_path)
    # An ablation table whose title says w/o vision was not trained is not done.
    abl = next(s for s in R.steps("round11") if s.name == "eval-far-table3")
    folder = tmp_path / abl.done.rsplit("/", 1)[0]
    _write_table(folder, ["w/o f_R", "Move2Hear"], "ablations_far")
    assert not abl.is_done(tmp_path)
    _write_table(folder, ["w/o f_R", "w/o vision", "Move2Hear"], "ablations_far")
    assert abl.is_done(tmp_path)


class _FakeRuns:
    """Stands in for subprocess.Popen: each step "runs" for two polls, then writes its done
    marker (with the rows it must hold; not with `write=False`) and exits with `rc[name]`
    (default 0)."""

    def __init__(self, root, rc=None, write=True):
        self.root, self.rc, self.write = root, rc or {}, write
        self.started: list[str] = []
        self.running: set[str] = set()
        self.peak = 0
        self.done_before: dict[str, set[str]] = {}  # what had finished when each started
        self.finished: set[str] = set()

    def __call__(self, argv, cwd, **kw):
        logged = "stdout" in kw  # into a log: without progress bars
        assert (argv[-1] == "--no-progress") == logged
        step = next(s for s in R.steps("round11") if s.argv == argv[: len(argv) - logged])
        assert cwd == self.root
        self.started.append(step.name)
        self.done_before[step.name] = set(self.finished)
        self.running.add(step.name)
        self.peak = max(self.peak, len(self.running))
        runs, polls = self, iter([None, None])

        class Proc:
            def poll(self):
                p = next(polls, "exit")
                if p is None:
                    return None
                runs.running.discard(step.name)
                rc = runs.rc.get(step.name, 0)
                if rc == 0 and runs.write:
                    path = runs.root / step.done
                    path.parent.mkdir(parents=True, exist_ok=True)
                    path.write_text(" ".join(step.holds) or "{}")
                    runs.finished.add(step.name)
                return rc

            def terminate(self):
                pass

            def wait(self):
                return 0

        return Proc()


def test_main_skips_done_steps_and_runs_the_rest(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(R, "POLL_S", 0.0)
    fake = _FakeRuns(tmp_path)
    monkeypatch.setattr(R.subprocess, "Popen", fake)
    first, second = R.steps("round11")[0], R.steps("round11")[1]
    (tmp_path / first.done).parent.mkdir(parents=True)
    (tmp_path / first.done).write_text("{}")
    assert R.main(["--root", str(tmp_path), "--only", first.name, second.name]) == 0
    assert fake.started == [second.name]
    assert second.argv[:3] == [sys.executable, "-m", "m2h_jax.train"]
    out = capsys.readouterr().out
    assert f"start {second.name}: {second.command}" in out and f"done {second.name}" in out
    assert shlex.join(second.args) in out
    # A need that is neither done nor selected is refused before anything runs.
    with pytest.raises(SystemExit, match="far-m2h-3 needs far-m2h-2, near-m2h"):
        R.main(["--root", str(tmp_path), "--only", "far-m2h-3"])
    assert fake.started == [second.name]
    # A failing step stops the run with its exit code; what needs it is not started.
    fake = _FakeRuns(tmp_path, rc={"far-m2h-2": 3})
    monkeypatch.setattr(R.subprocess, "Popen", fake)
    assert R.main(["--root", str(tmp_path), "--only", "far-m2h-2", "far-m2h-3",
                   "near-m2h"]) == 3  # fmt: skip
    err = capsys.readouterr().err
    assert "step far-m2h-2 failed with exit code 3" in err and "not started: far-m2h-3" in err
    assert fake.started == ["near-m2h", "far-m2h-2"]
    # A step that exits 0 without its marker counts as failed.
    fake = _FakeRuns(tmp_path, write=False)
    monkeypatch.setattr(R.subprocess, "Popen", fake)
    assert R.main(["--root", str(tmp_path), "--only", "near-novelty"]) == 1
    assert "exited 0 but runs/novelty-near" in capsys.readouterr().err
    # --list and --dry-run run nothing; an unknown name is refused by name.
    started = list(fake.started)
    assert R.main(["--root", str(tmp_path), "--list"]) == 0
    assert R.main(["--root", str(tmp_path), "--dry-run"]) == 0
    assert fake.started == started
    listing = capsys.readouterr().out
    assert f"{first.name:16s} done" in listing and "near-novelty     to do" in listing
    assert "(after separators, far-m2h-2, near-m2h)" in listing
    # A training step under way shows its latest checkpoint.
    for n in ("12", "24", "24.orbax-checkpoint-tmp-1"):
        (tmp_path / "runs/far-cpu-e1211a38/ckpt" / n).mkdir(parents=True)
    assert R.main(["--root", str(tmp_path), "--list", "--only", "far-m2h-3"]) == 0
    listing = capsys.readouterr().out
    assert "(after separators, far-m2h-2, near-m2h); checkpoint 24 of 360\n" in listing
    with pytest.raises(SystemExit, match="unknown step.*far-m2h-9"):
        R.main(["--only", "far-m2h-9"])
    with pytest.raises(SystemExit):
        R.main(["--jobs", "0"])
    assert "--jobs: must be >= 1" in capsys.readouterr().err


def test_jobs_run_side_by_side_in_dependency_order(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(R, "POLL_S", 0.0)
    fake = _FakeRuns(tmp_path)
    monkeypatch.setattr(R.subprocess, "Popen", fake)
    assert R.main(["--root", str(tmp_path), "--jobs", "2"]) == 0
    assert sorted(fake.started) == sorted(s.name for s in R.steps("round11"))
    assert fake.peak == 2
    for s in R.steps("round11"):
        assert set(s.needs) <= fake.done_before[s.name], s.name
    # The separators run alone first; then the far chain and the near run side by side.
    assert fake.started[:3] == ["separators", "far-m2h-1", "near-m2h"]
    assert fake.done_before["near-m2h"] == {"separators"}
    # Each step's output goes to its own log.
    out = capsys.readouterr().out
    assert f"(log: {tmp_path / 'runs/logs/reproduce/far-m2h-1.log'})" in out
    assert R.main(["--root", str(tmp_path), "--jobs", "2"]) == 0
    assert "every step is done" in capsys.readouterr().out


def test_progress_gives_the_time_left_from_this_runs_checkpoints(tmp_path, monkeypatch, capsys):
    step = next(s for s in R.steps("round11") if s.name == "far-m2h-3")
    # the cpu preset's budget
    assert step.updates() == 360 and R.steps("round11")[0].updates() is None
    ckpt = tmp_path / "runs/far-cpu-e1211a38/ckpt"
    t0 = 1.0e9
    # 12 was written by an earlier process (then a 3 h stop); 24 and 36 by this one, 240 s apart.
    for update, t in ((12, t0), (24, t0 + 3 * 3600), (36, t0 + 3 * 3600 + 240)):
        (ckpt / str(update)).mkdir(parents=True)
        os.utime(ckpt / str(update), (t, t))
    assert step.checkpoints(tmp_path)[0] == (12, t0)
    assert step.progress(tmp_path) == "checkpoint 36 of 360"  # no start time: no pace
    # 240 s per 12 updates = 20 s per update; 324 updates left = 6480 s.
    since = t0 + 3 * 3600 - 60
    pace = "checkpoint 36 of 360, 1.8 h to update 360 at 20 s per update"
    assert step.progress(tmp_path, since) == pace
    # One checkpoint since the start is no pace yet.
    assert step.progress(tmp_path, t0 + 3 * 3600 + 1) == "checkpoint 36 of 360"
    assert R._duration(2400) == "40 min" and R._duration(9000) == "2.5 h"
    # run_steps says where each running step is, every HEARTBEAT_S.
    monkeypatch.setattr(R, "POLL_S", 0.0)
    monkeypatch.setattr(R, "HEARTBEAT_S", 0.0)
    monkeypatch.setattr(R.subprocess, "Popen", _FakeRuns(tmp_path))
    only = ["separators", "near-novelty", "near-novision"]
    assert R.main(["--root", str(tmp_path), "--only", *only, "--jobs", "2"]) == 0
    out = capsys.readouterr().out
    assert "running: separators (running for 0 min)" in out
    assert "running: near-novelty (running for 0 min); near-novision (running for 0 min)" in out


def test_an_evaluation_under_way_lists_its_published_partial_results(tmp_path, capsys):
    """--list shows how many method results an unfinished evaluation has mirrored into
    published/.partial (the next machine resumes from them)."""
    from m2h_jax import published

    step = next(s for s in R.steps("tables-mini") if s.name == "eval-far-s0")
    assert step.progress(tmp_path) == ""
    done = Path(step.done)
    run, out = tmp_path / done.parts[0] / done.parts[1], tmp_path / done.parent
    cache = published.partial_dir(run, out, tmp_path / "published") / "cache"
    assert cache.parts[-6:-3] == ("published", ".partial", done.parts[1])
    cache.mkdir(parents=True)
    for n in ("heard__Move2Hear", "heard__Stand_In-Place"):
        (cache / f"{n}.npz").write_bytes(b"")
    assert step.progress(tmp_path) == "2 results in published/.partial (resumed from there)"
    assert R.main(["--root", str(tmp_path), "--plan", "tables-mini", "--only", "eval-far-s0",
                   "--list"]) == 0  # fmt: skip
    assert "to do" in (out := capsys.readouterr().out) and "; 2 results in published/" in out
