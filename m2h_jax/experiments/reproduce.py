"""`python -m m2h_jax.experiments.reproduce`: every training run and evaluation behind a
plan's tables (`--plan tables-mini`: RESULTS.md's; round11, the default: the cpu tables of
the history's round 12), each after the runs it reads, skipped once done.

    python -m m2h_jax.experiments.reproduce --list      # the steps, their commands and status
    python -m m2h_jax.experiments.reproduce             # run what is not done yet, in order
    python -m m2h_jax.experiments.reproduce --jobs 2    # two at once (runs/logs/reproduce/)
    python -m m2h_jax.experiments.reproduce --only far-m2h-1 far-m2h-2 --dry-run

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

`--plan tables-mini` (issue 44): the same tables at the mini preset, Move2Hear with three
seeds per task, Novelty and AV Navigator with two, then the test split at 1000 episodes x 3
seeds per cell. A mini policy takes about 42 min per 1 M env steps on the 2-core AMD EPYC
(2026-12-24, alone: 1.6-1.7 s per update), so its 23 training runs are about 16 h one at a
time, several sessions: publish each run as it finishes (`--publish`) and commit it, and the
next machine counts it as done.

Budget of the default plan (round11), from RESULTS.md's timings on the project's 2-core CPU
machines (beside other jobs):
about 10 h in all one at a time, of which the three far Move2Hear budgets, which must run one
after the other, take 2-3 h (round 8's slower machine: about 4.5 h). With `--jobs 2` the other
runs go beside them: at most two at once on 24 GB (about 6-7 GB each), tests included.
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

from m2h_jax import published
from m2h_jax.experiments.plans import PLANS, Planned
from m2h_jax.rl.learners import LEARNERS, MOVE2HEAR
from m2h_jax.runs import policy_run_dir, resolve_config, separator_run_dir

POLL_S = 5.0  # seconds between checks on running steps
HEARTBEAT_S = 900.0  # seconds between the lines that say how far the running steps are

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

    def partial_results(self, root: Path) -> int:
        """An evaluation step's method results mirrored to published/.partial by an earlier
        machine or this one (it resumes from them; m2h_jax.published.partial_dir), else 0."""
        done = Path(self.done)
        if self.module != "m2h_jax.eval" or len(done.parts) < 3:
            return 0
        run = Path(root) / done.parts[0] / done.parts[1]
        folder = published.partial_dir(run, Path(root) / done.parent, Path(root) / published.ROOT)
        return len(list((folder / "cache").glob("*.npz")))

    def progress(self, root: Path, since: float | None = None) -> str:
        """ "checkpoint 120 of 360" for a training step under way, "3 results in
        published/.partial" for an evaluation under way, else "". With `since` (when this
        process started it, epoch seconds), the pace of the checkpoints written since then
        gives the time left to the last update (a resumed run's older ones would include the
        time it was down)."""
        n = self.partial_results(root)
        if n:
            return f"{n} results in published/.partial (resumed from there)"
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
_FLAGS.add_argument("--learner", default=MOVE2HEAR.name)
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


def _args(text: str, run_dirs: dict[str, str]) -> tuple[str, ...]:
    """Split a flag string, replacing `{step}` by that (earlier) step's run folder."""
    return tuple(shlex.split(re.sub(r"\{([\w-]+)\}", lambda m: run_dirs[m.group(1)], text)))


def _resolve(p: Planned, run_dirs: dict[str, str]) -> Step:
    """A planned step with its run folder and marker derived from its flags (runs.py);
    records a training step's folder in `run_dirs` for the steps after it."""
    argv = (*_args(p.args, run_dirs), *(() if p.table else ("--no-final-table",)))
    needs = p.needs if p.name == "separators" else ("separators", *p.needs)
    if p.module == "m2h_jax.eval":
        return Step(p.name, p.module, argv, f"{run_dir_of(argv)}/{p.out}", p.feeds, p.holds, needs)
    run_dirs[p.name] = run = run_dir_of(argv)
    marker = "pretrain_metrics.json" if "--stage" in argv else "final_eval.json"
    return Step(p.name, p.module, argv, f"{run}/{marker}", p.feeds, needs=needs)


@functools.cache
def steps(plan: str = "round11") -> tuple[Step, ...]:
    """The steps of `plan` (a key of plans.PLANS) with their run folders, resolved on first use
    (each reads the config its flags name)."""
    run_dirs: dict[str, str] = {}
    return tuple(_resolve(p, run_dirs) for p in PLANS[plan])


def select(names: list[str] | None, plan: str = "round11") -> list[Step]:
    """The steps named (all when None) of `plan`, in the reproduction's order."""
    planned = steps(plan)
    if not names:
        return list(planned)
    known = {s.name for s in planned}
    bad = [n for n in names if n not in known]
    if bad:
        raise SystemExit(f"error: --only: unknown step(s) {', '.join(bad)} in --plan {plan}; "
                         f"known: {', '.join(s.name for s in planned)}")  # fmt: skip
    return [s for s in planned if s.name in names]


def _positive(text: str) -> int:
    n = int(text)
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {n}")
    return n


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m m2h_jax.experiments.reproduce",
        description="Run every training and evaluation behind a plan's tables (--plan "
        "tables-mini: RESULTS.md's), each after the steps it reads, skipping the steps "
        "already done (run from the repository root).",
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
        help="round11 (default): the commands behind the cpu tables (the history's round 12), "
        "at today's defaults "
        "(the world and separators have changed since: docs/calibration.md); "
        "tables: issue 27's runs, every policy and every baseline's own f_R at 1 M env steps, "
        "Move2Hear with two seeds (training; the evaluation steps follow); tables-mini: "
        "issue 44's, the same at the mini preset with three Move2Hear seeds and two per "
        "learned baseline, evaluated at 1000 episodes x 3 seeds per cell (RESULTS.md's tables)",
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
    by_name = {s.name: s for s in steps(plan)}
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
        print("the tables, beside the paper's: python -m m2h_jax.experiments.paper_tables")
    return rc


if __name__ == "__main__":
    sys.exit(main())
