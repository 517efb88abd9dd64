"""`python -m m2h_jax.eval.reproduce`: every training run and evaluation behind RESULTS.md's
current tables ("The tables as they stand"), each after the runs it reads, skipped once done.

    python -m m2h_jax.eval.reproduce --list          # the steps, their commands and status
    python -m m2h_jax.eval.reproduce                 # run what is not done yet, in order
    python -m m2h_jax.eval.reproduce --jobs 2        # two at once (logs in runs/logs/reproduce/)
    python -m m2h_jax.eval.reproduce --only far-m2h-1 far-m2h-2 --dry-run

Each step is one `python -m m2h_jax.train` or `python -m m2h_jax.eval` command line, exactly as
RESULTS.md gives it. A training step whose run holds a checkpoint is started with `--resume`,
so a step killed half-way continues from its latest checkpoint; a step counts as done when its
output marker exists (a training run's `final_eval.json`, an evaluation's table holding the
rows it adds). Every run folder is derived from the step's flags through `m2h_jax.runs` (the
functions the trainer and the evaluation use), and later steps name earlier ones by step name
(`{far-m2h-1}` in a flag is that step's run folder, e.g. for `ppo.nav_init_from`); each step
lists those it reads in `needs`, and starts only once they are done. The first two far
Move2Hear budgets only seed warm starts, so they skip their final tables (`--no-final-table`)
and do not wait for pi_Q.

`--plan tables` (issue 27: every policy and every heuristic baseline's own f_R at 1 M env
steps, Move2Hear with two seeds): about 48 h one at a time on the 2-core Intel Xeon, from the
paces measured on 2026-12-20. A Move2Hear policy took 4.1 s per update (81 env-steps/s), 3.0-3.5 h
per run. A heuristic f_R run took 3.7 s per update beside a policy run, about 1.7 h alone
(estimated). In all: 4 Move2Hear runs, 3 learned baselines and 2 w/o-vision runs, about 29 h;
9 heuristic f_R runs, about 16 h; the evaluations, about 4 h. On the 2-core AMD EPYC
(2026-12-22, alone) the default near-target run took about 4 s per update with its
validations (360 updates in 24 min), the same pace. Run folders must outlive a session for
this plan: one 1 M-step policy alone is longer than a 3-hour session.

Budget of the default plan (round11), from RESULTS.md's timings on the project's 2-core CPU
machines (beside other jobs):
about 10 h in all one at a time, of which the three far Move2Hear budgets, which must run one
after the other, take 2-3 h (round 8's slower machine: about 4.5 h). With `--jobs 2` the other
runs go beside them: at most two at once on 24 GB (about 6-7 GB each), tests included.
"""
from __future__ import annotations

import argparse
import dataclasses
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

from m2h_jax import published
from m2h_jax.rl.learners import LEARNERS, baselines
from m2h_jax.runs import policy_run_dir, resolve_config, separator_run_dir

POLL_S = 5.0  # seconds between checks on running steps
HEARTBEAT_S = 900.0  # seconds between the lines that say how far the running steps are

# Round 6's pi_N settings: its own entropy, the auxiliary direction head, 10x the learning rate.
NAV = "--set ppo.nav_entropy_coef=0.01 --set ppo.nav_aux_coef=1.0"
LR1 = f"{NAV} --set ppo.nav_lr=1e-3"
FAR_EVAL = "--env far --episodes 64 --seeds 3 --batch 32"


@dataclasses.dataclass(frozen=True)
class Step:
    """One command of the reproduction. `done` is the file that marks it finished, `holds` the
    strings that file must contain (an evaluation's table gains rows over time: "| Novelty" is
    that method's row), and `needs` the steps whose runs it reads (tests derive them from the
    flags)."""

    name: str
    module: str  # "m2h_jax.train" or "m2h_jax.eval"
    args: tuple[str, ...]
    done: str
    feeds: str  # what in RESULTS.md it produces
    holds: tuple[str, ...] = ()
    needs: tuple[str, ...] = ()  # the steps that must be done before this one starts

    @property
    def argv(self) -> list[str]:
        """The command line as the step first starts (argv_at: as it starts now)."""
        return [sys.executable, "-m", self.module, *self.args]

    def argv_at(self, root: Path) -> list[str]:
        """The command that runs the step now: a training step whose run holds a checkpoint
        continues it (--resume; train refuses --resume where nothing has begun)."""
        return [*self.argv, *(("--resume",) if self.checkpoints(root) else ())]

    @property
    def command(self) -> str:
        """The command line as a user types it."""
        return "python " + shlex.join(self.argv[1:])

    def updates(self) -> int | None:
        """A policy training step's PPO updates in all (from its flags), else None."""
        if self.module != "m2h_jax.train" or "--stage" in self.args:
            return None
        return _flags_config(self.args)[1].ppo.updates

    def checkpoints(self, root: Path) -> list[tuple[int, float]]:
        """A training step's kept checkpoints as (update, time written), oldest first."""
        ckpt = root / Path(self.done).parent / "ckpt"
        if self.module != "m2h_jax.train" or not ckpt.is_dir():
            return []
        return sorted((int(p.name), p.stat().st_mtime) for p in ckpt.iterdir() if p.name.isdigit())

    def progress(self, root: Path, since: float | None = None) -> str:
        """ "checkpoint 120 of 360" for a training step under way, else "". With `since` (when
        this process started it, epoch seconds), the pace of the checkpoints written since then
        gives the time left to the last update (a resumed run's older ones would include the
        time it was down)."""
        ck = self.checkpoints(root)
        if not ck:
            return ""
        update, total = ck[-1][0], self.updates()
        text = f"checkpoint {update}" + (f" of {total}" if total else "")
        mine = [c for c in ck if c[1] >= since] if since is not None else []
        if total and len(mine) >= 2 and update < total:
            per_update = (mine[-1][1] - mine[0][1]) / (mine[-1][0] - mine[0][0])
            text += (f", {_duration((total - update) * per_update)} to update {total} at "
                     f"{per_update:.0f} s per update")  # fmt: skip
        return text

    def is_done(self, root: Path) -> bool:
        """Its marker holds what it must, in its run folder or in that run's publication
        (published/<name>/: a step published from another machine is done)."""
        path = published.locate(root, self.done)
        if not path.is_file():
            return False
        text = path.read_text(errors="replace") if self.holds else ""
        return all(h in text for h in self.holds)


_FLAGS = argparse.ArgumentParser(add_help=False)
_FLAGS.add_argument("--env", default=None)
_FLAGS.add_argument("--learner", default="move2hear")
_FLAGS.add_argument("--preset", default="cpu")
_FLAGS.add_argument("--stage", default=None)
_FLAGS.add_argument("--set", dest="overrides", action="append", default=[])


def _flags_config(args: tuple[str, ...]):
    """(flags, config) of a step's train or eval flags: the options that name a run (--env,
    --learner, --preset, --set; the rest is the command's own)."""
    flags, _ = _FLAGS.parse_known_args(list(args))
    return flags, resolve_config(flags.preset, flags.env, None, flags.overrides)


def run_dir_of(args: tuple[str, ...]) -> str:
    """The run folder train's flags name (the separators' for --stage pretrain); for an
    evaluation's flags, the Move2Hear run it evaluates."""
    flags, cfg = _flags_config(args)
    if flags.stage == "pretrain":
        return str(separator_run_dir(cfg, flags.preset))
    return str(policy_run_dir(cfg, flags.preset, flags.env, LEARNERS[flags.learner]))


_RUN_DIRS: dict[str, str] = {}  # step name -> run folder, filled as the steps are defined


def _args(text: str) -> tuple[str, ...]:
    """Split a flag string, replacing `{step}` by that (earlier) step's run folder."""
    return tuple(shlex.split(re.sub(r"\{([\w-]+)\}", lambda m: _RUN_DIRS[m.group(1)], text)))


def _train(name: str, feeds: str, args: str, *needs: str, table: bool = True) -> Step:
    """A training step into the run folder its flags name; every one reads the separators.
    `table=False`: a budget that only seeds a warm start skips its final table (and so does
    not wait for pi_Q)."""
    argv = (*_args(args), *(() if table else ("--no-final-table",)))
    _RUN_DIRS[name] = run = run_dir_of(argv)
    marker = "pretrain_metrics.json" if "--stage" in argv else "final_eval.json"
    return Step(name, "m2h_jax.train", argv, f"{run}/{marker}", feeds,
                needs=needs if name == "separators" else ("separators", *needs))  # fmt: skip


def _eval(name: str, out: str, feeds: str, args: str, needs: tuple[str, ...], *holds: str) -> Step:
    """An evaluation step; `out` is its marker inside the evaluated Move2Hear run's folder."""
    argv = _args(args)
    return Step(name, "m2h_jax.eval", argv, f"{run_dir_of(argv)}/{out}", feeds, holds,
                ("separators", *needs))  # fmt: skip


# In priority order: with --jobs 2 the far Move2Hear budgets (which must run one after the
# other) take one lane and everything Table 2 needs beside them the other.
STEPS: tuple[Step, ...] = (
    _train("separators", "the bake, f_B and f_M (every run reads them)", "--stage pretrain"),
    _train("far-m2h-1", "Table 3 far (first budget)", f"--env far {LR1}", table=False),
    _train("near-m2h", "Table 1 Move2Hear (pi_Q + f_R); pi_Q of the far composite",
           "--env near"),
    _train("far-m2h-2", "the privileged bound (second budget)",
           f"--env far {LR1} --set ppo.nav_init_from={{far-m2h-1}}", "far-m2h-1", table=False),
    _train("far-novelty", "Table 2 Novelty",
           # The learned far baselines keep rounds 3-4's settings: pi_N's entropy only.
           "--env far --learner novelty --set ppo.nav_entropy_coef=0.01"),
    _train("far-m2h-3", "Table 2 Move2Hear (third budget)",
           f"--env far {NAV} --set ppo.nav_lr=5e-4 --set ppo.nav_init_from={{far-m2h-2}}",
           "far-m2h-2", "near-m2h"),
    _train("far-avnav", "Table 2 AV Navigator",
           "--env far --learner avnav --set ppo.nav_entropy_coef=0.01"),
    _eval("eval-far-table2", "eval/far-test/table_far.md", "Table 2, per-step curves",
          f"{FAR_EVAL} --methods stand rotate random novelty avnav --suites main {NAV} "
          "--set ppo.nav_lr=5e-4 --set ppo.nav_init_from={far-m2h-2} "
          "--baseline-set ppo.nav_entropy_coef=0.01",
          ("far-m2h-3", "near-m2h", "far-novelty", "far-avnav"), "| Novelty", "| AV Navigator"),
    _train("near-novelty", "Table 1 Novelty", "--env near --learner novelty"),
    _train("near-novision", "Table 3 near w/o vision", "--env near --learner novision"),
    _train("far-novision", "Table 3 far w/o vision", f"--env far --learner novision {LR1}"),
    _eval("eval-near", "eval/near-test/ablations_near.md",
          "Table 1, Table 3 near, near noise and k = 3",
          "--env near --episodes 128 --seeds 3 --batch 64 --extra-episodes 64 --snrs 20 10 0",
          ("near-m2h", "near-novelty", "near-novision"), "| w/o vision"),
    _eval("eval-far-table3", "eval/far-test/ablations_far.md",
          "Table 3 far", f"{FAR_EVAL} --methods stand rotate random --suites main ablations {LR1}",
          ("far-m2h-1", "near-m2h", "far-novision"), "| w/o vision"),
    _eval("eval-far-bound", "eval/far-test/ablations_far.md", "the privileged bound",
          f"{FAR_EVAL} --methods stand rotate random --suites main ablations {LR1} "
          "--set ppo.nav_init_from={far-m2h-1}",
          ("far-m2h-2", "near-m2h"), "| oracle pi_N"),
    _eval("eval-far-noise", "eval/far-test/k3.png", "far noise and k = 3",
          f"{FAR_EVAL} --methods stand proximity --suites noise k3 --extra-methods "
          "'Stand In-Place' 'Proximity Prior' Move2Hear --extra-episodes 32 --snrs 20 10 0 "
          f"{LR1}", ("far-m2h-1", "near-m2h")),
)  # fmt: skip


# Issue 27's tables: every policy and every baseline's f_R at >= 1 M env steps (3126 updates
# of 16 envs x 20 steps = 1,000,320; a multiple of the cycle U = 6), Move2Hear with two
# training seeds near and far (seed s's far composite uses seed s's pi_Q), in the issue's
# priority order. pi_N keeps round 6's settings (docs/departures.md). The evaluation steps
# follow once these runs exist.
M1 = "--set ppo.updates=3126 --set ppo.eval_every=312 --set ppo.ckpt_every=48"
SEED1 = "--set ppo.seed=1"
_TABLES_FAR = f"{M1} {LR1}"
# The heuristic baselines' --learner names per task (their own f_R runs).
_HEURISTIC = {t: [r.name for r in baselines(t, learned=False)] for t in ("near", "far")}
_TABLES_EVAL = "--episodes 256 --seeds 3 --batch 64"
_TABLES_EVAL_FAR = "--episodes 256 --seeds 3 --batch 32"
_TABLES_EXTRA = ("--methods stand proximity --extra-methods 'Stand In-Place' 'Proximity Prior' "
                 "Move2Hear --extra-episodes 64 --snrs 20 10 0")
# The far learned baselines' own flags (they read pi_N's entropy, not its lr or aux head).
_TABLES_BASE = ("--baseline-set ppo.updates=3126 --baseline-set ppo.eval_every=312 "
                "--baseline-set ppo.ckpt_every=48 --baseline-set ppo.nav_entropy_coef=0.01")
TABLES: tuple[Step, ...] = (
    _train("separators", "the bake, f_B and f_M (every run reads them)", "--stage pretrain"),
    _train("near-m2h-s0", "Table 1 Move2Hear, seed 0 (pi_Q + f_R)", f"--env near {M1}"),
    _train("near-m2h-s1", "Table 1 Move2Hear, seed 1", f"--env near {M1} {SEED1}"),
    _train("far-m2h-s0", "Table 2 Move2Hear, seed 0 (pi_N + f_R; composite with seed 0's pi_Q)",
           f"--env far {_TABLES_FAR}", "near-m2h-s0"),
    _train("far-m2h-s1", "Table 2 Move2Hear, seed 1", f"--env far {_TABLES_FAR} {SEED1}",
           "near-m2h-s1"),
    _train("near-novelty-1m", "Table 1 Novelty", f"--env near --learner novelty {M1}"),
    _train("far-novelty-1m", "Table 2 Novelty",
           f"--env far --learner novelty {M1} --set ppo.nav_entropy_coef=0.01"),
    _train("far-avnav-1m", "Table 2 AV Navigator",
           f"--env far --learner avnav {M1} --set ppo.nav_entropy_coef=0.01"),
    *(_train(f"near-{k}-fr", f"Table 1 {k}'s own f_R (Move2Hear's refiner budget)",
             f"--env near --learner {k} {M1}")
      for k in _HEURISTIC["near"]),
    *(_train(f"far-{k}-fr", f"Table 2 {k}'s own f_R (Move2Hear's refiner budget)",
             f"--env far --learner {k} {M1}")
      for k in _HEURISTIC["far"]),
    _train("near-novision-1m", "Table 3 near w/o vision", f"--env near --learner novision {M1}"),
    _train("far-novision-1m", "Table 3 far w/o vision",
           f"--env far --learner novision {_TABLES_FAR}"),
    # Test split, every method on the same episodes (256 x 3 seeds per cell). Seed 0's run is
    # evaluated with every baseline and the ablations; seed 1's alone (--methods Move2Hear),
    # on the same episodes (they depend on policy_eval.seed, not ppo.seed): paper_tables
    # pools the two.
    _eval("eval-near-s0", "eval/near-test/ablations_near.md", "Table 1, Table 3 near",
          f"--env near {M1} {_TABLES_EVAL} --suites main ablations",
          ("near-m2h-s0", "near-novelty-1m", "near-novision-1m",
           *(f"near-{k}-fr" for k in _HEURISTIC["near"])),
          "| w/o vision"),
    _eval("eval-near-s1", "eval/near-test/table_near.md", "Table 1, Move2Hear seed 1",
          f"--env near {M1} {SEED1} {_TABLES_EVAL} --methods Move2Hear --suites main",
          ("near-m2h-s1",)),
    _eval("eval-far-s0", "eval/far-test/ablations_far.md", "Table 2, Table 3 far",
          f"--env far {_TABLES_FAR} {_TABLES_EVAL_FAR} --suites main ablations {_TABLES_BASE}",
          ("far-m2h-s0", "near-m2h-s0", "far-novelty-1m", "far-avnav-1m", "far-novision-1m",
           *(f"far-{k}-fr" for k in _HEURISTIC["far"])),
          "| w/o vision"),
    _eval("eval-far-s1", "eval/far-test/table_far.md", "Table 2, Move2Hear seed 1",
          f"--env far {_TABLES_FAR} {SEED1} {_TABLES_EVAL_FAR} --methods Move2Hear --suites main",
          ("far-m2h-s1", "near-m2h-s1")),
    # Table 2 again under the other reading of the far start rule (4-12 m from the target
    # alone), reported beside it (docs/departures.md, row 12).
    _eval("eval-far-s0-target", "eval/far-test-from-target/table_far.md",
          "Table 2, starts 4-12 m from the target alone",
          f"--env far {_TABLES_FAR} {_TABLES_EVAL_FAR} --suites main --far-start-from target "
          f"{_TABLES_BASE}",
          ("far-m2h-s0", "near-m2h-s0", "far-novelty-1m", "far-avnav-1m",
           *(f"far-{k}-fr" for k in _HEURISTIC["far"]))),
    _eval("eval-far-s1-target", "eval/far-test-from-target/table_far.md",
          "Table 2 from the target alone, Move2Hear seed 1",
          f"--env far {_TABLES_FAR} {SEED1} {_TABLES_EVAL_FAR} --methods Move2Hear --suites main "
          "--far-start-from target", ("far-m2h-s1", "near-m2h-s1")),
    # The figures beside the tables, on seed 0's runs: microphone noise (Fig. 4) and k = 3
    # sources (Fig. 3b) near and far, the far AV-navigation SPL / SR (supp.), and T_N swept on
    # val (supp.; the tables read policy_eval.switch_step, which this sweep is there to check),
    # and the media the episode viewer pages show (docs/viewer.md).
    _eval("eval-near-extra", "eval/near-test/k3.png", "near noise and k = 3",
          f"--env near {M1} {_TABLES_EVAL} --suites noise k3 media {_TABLES_EXTRA}",
          ("near-m2h-s0", "near-stand-fr", "near-proximity-fr")),
    _eval("eval-far-extra", "eval/far-test/switch_time.png",
          "far noise, k = 3, navigation SPL / SR, T_N on val",
          f"--env far {_TABLES_FAR} {_TABLES_EVAL_FAR} --suites noise k3 nav switch media "
          f"{_TABLES_EXTRA}", ("far-m2h-s0", "near-m2h-s0", "far-stand-fr", "far-proximity-fr")),
)  # fmt: skip

# --plan: round11 holds the commands of RESULTS.md's tables (at today's defaults, which name
# new run folders since the world and separators changed); tables is issue 27's (training).
PLANS: dict[str, tuple[Step, ...]] = {"round11": STEPS, "tables": TABLES}


def select(names: list[str] | None, plan: str = "round11") -> list[Step]:
    """The steps named (all when None) of `plan`, in the reproduction's order."""
    steps = PLANS[plan]
    if not names:
        return list(steps)
    known = {s.name for s in steps}
    bad = [n for n in names if n not in known]
    if bad:
        raise SystemExit(f"error: --only: unknown step(s) {', '.join(bad)} in --plan {plan}; "
                         f"known: {', '.join(s.name for s in steps)}")  # fmt: skip
    return [s for s in steps if s.name in names]


def _positive(text: str) -> int:
    n = int(text)
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {n}")
    return n


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m m2h_jax.eval.reproduce",
        description="Run every training and evaluation behind RESULTS.md's current tables, each "
        "after the steps it reads, skipping the steps already done (run from the repository "
        "root).",
    )
    p.add_argument(
        "--list",
        action="store_true",
        help="print each step's status (with a training step's latest checkpoint), what it "
        "feeds, what it waits for and its command; run nothing",
    )
    p.add_argument(
        "--plan",
        choices=sorted(PLANS),
        default="round11",
        help="round11 (default): the commands behind RESULTS.md's tables, at today's defaults "
        "(the world and separators have changed since: docs/calibration.md); "
        "tables: issue 27's runs, every policy and every baseline's own f_R at 1 M env steps, "
        "Move2Hear with two seeds (training; the evaluation steps follow)",
    )
    p.add_argument(
        "--only",
        nargs="+",
        metavar="STEP",
        help="run only these steps (names as --list prints them)",
    )
    p.add_argument(
        "--dry-run",
        action="store_true",
        help="print the commands that would run (steps not yet done); run nothing",
    )
    p.add_argument(
        "--jobs",
        type=_positive,
        default=1,
        help="run up to this many steps at once, each as soon as the steps it reads are done "
        "(default 1, in order). With 2 or more each step's output goes to "
        "runs/logs/reproduce/<step>.log (without progress bars). On the 2-core, 24 GB CPU "
        "machine use at most 2: each training takes about 6-7 GB and both cores are shared",
    )
    p.add_argument(
        "--publish",
        action="store_true",
        help="run every step with --publish: each finished training run and evaluation is "
        "copied into published/ (weights without optimizer state, records, per-episode "
        "arrays; checksummed) to commit, so that the next machine counts it as done",
    )
    p.add_argument(
        "--root",
        type=Path,
        default=Path("."),
        help="the repository root, where runs/ lives (default: the current folder)",
    )
    return p


def _check_needs(todo: list[Step], root: Path, plan: str = "round11") -> None:
    """Every step's needs are either done already or among the steps to run."""
    names = {s.name for s in todo}
    by_name = {s.name: s for s in PLANS[plan]}
    for s in todo:
        missing = [n for n in s.needs if n not in names and not by_name[n].is_done(root)]
        if missing:
            raise SystemExit(f"error: step {s.name} needs {', '.join(missing)}, which is not "
                             f"done: add it to --only (or run without --only)")  # fmt: skip


def _launch(step: Step, root: Path, log: Path | None, publish: bool = False) -> subprocess.Popen:
    """Start the step (with --publish: its finished run or evaluation goes into published/);
    with `log`, its output goes there (appended, without progress bars), else to our
    stdout."""
    argv = [*step.argv_at(root), *(["--publish"] if publish else [])]
    if log is None:
        return subprocess.Popen(argv, cwd=root)
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "ab") as f:  # the child keeps its own handle
        return subprocess.Popen([*argv, "--no-progress"], cwd=root, stdout=f,
                                stderr=subprocess.STDOUT)  # fmt: skip


def _say(msg: str) -> None:
    print(f"{time.strftime('%H:%M:%S')} {msg}", flush=True)


def _duration(seconds: float) -> str:
    """About how long: "40 min", "2.5 h"."""
    return f"{seconds / 60:.0f} min" if seconds < 5400 else f"{seconds / 3600:.1f} h"


def _heartbeat(running: dict, root: Path) -> str:
    """One line on every running step: its checkpoint and the time left, else its run time."""
    parts = []
    for name, (step, _, t0, wall0) in running.items():
        at = step.progress(root, since=wall0)
        parts.append(f"{name} ({at or 'running for ' + _duration(time.monotonic() - t0)})")
    return "running: " + "; ".join(parts)


def run_steps(todo: list[Step], root: Path, jobs: int, publish: bool = False) -> int:
    """Run `todo` (in priority order), at most `jobs` at once, each once its needs are done
    (`publish`: each with --publish). A failure starts nothing new, lets the running steps
    finish and returns its exit code."""
    pending = {s.name for s in todo}  # not finished yet (waiting or running)
    waiting = list(todo)
    running: dict[str, tuple[Step, subprocess.Popen, float, float]] = {}
    failed = 0
    beat = time.monotonic()
    logs = root / "runs" / "logs" / "reproduce" if jobs > 1 else None
    try:
        while waiting or running:
            while not failed and len(running) < jobs:
                ready = next((s for s in waiting if not pending & set(s.needs)), None)
                if ready is None:
                    break
                waiting.remove(ready)
                log = logs / f"{ready.name}.log" if logs is not None else None
                where = f" (log: {log})" if log is not None else ""
                _say(f"start {ready.name}{where}: {ready.command}")
                proc = _launch(ready, root, log, publish)
                running[ready.name] = (ready, proc, time.monotonic(), time.time())
            if not running:
                break  # a failure left steps waiting
            time.sleep(POLL_S)
            if time.monotonic() - beat >= HEARTBEAT_S:
                beat = time.monotonic()
                _say(_heartbeat(running, root))
            for name, (step, proc, t0, _) in list(running.items()):
                rc = proc.poll()
                if rc is None:
                    continue
                del running[name]
                took = f"{(time.monotonic() - t0) / 60:.1f} min"
                if rc == 0 and not step.is_done(root):
                    rc = 1
                    print(f"error: step {name} exited 0 but {step.done} is missing or lacks "
                          f"{', '.join(step.holds)}", file=sys.stderr)  # fmt: skip
                if rc != 0:
                    failed = failed or rc
                    print(f"error: step {name} failed with exit code {rc} after {took}; rerun "
                          f"to continue from it (training steps resume from their latest "
                          f"checkpoint)", file=sys.stderr)  # fmt: skip
                    continue
                pending.discard(name)
                _say(f"done {name} in {took}")
    except KeyboardInterrupt:
        for _, proc, *_ in running.values():
            proc.terminate()
        for _, proc, *_ in running.values():
            proc.wait()
        print("interrupted; rerun to continue (training steps resume)", file=sys.stderr)
        return 130
    if waiting:  # after a failure; or needs that never come (a cycle: tests rule it out)
        print(f"not started: {', '.join(s.name for s in waiting)}", file=sys.stderr)
        return failed or 1
    return failed


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    steps = select(args.only, args.plan)
    if args.list:
        for s in steps:
            state = "done" if s.is_done(args.root) else "to do"
            needs = f" (after {', '.join(s.needs)})" if s.needs else ""
            at = s.progress(args.root) if state == "to do" else ""
            at = f"; {at}" if at else ""
            print(f"{s.name:16s} {state:6s} {s.feeds}{needs}{at}\n    {s.command}")
        return 0
    todo = [s for s in steps if not s.is_done(args.root)]
    if not todo:
        print("every step is done")
        return 0
    _check_needs(todo, args.root, args.plan)
    if args.dry_run:
        for i, s in enumerate(todo, 1):
            print(f"[{i}/{len(todo)}] {s.name}: {s.command}")
        return 0
    rc = run_steps(todo, args.root, args.jobs, args.publish)
    if rc == 0:
        print("the tables, beside the paper's: python -m m2h_jax.eval.paper_tables")
    return rc


if __name__ == "__main__":
    sys.exit(main())
