"""`python -m m2h_jax.eval.reproduce`: every training run and evaluation behind RESULTS.md's
current tables ("The tables as they stand"), in dependency order, each skipped once done.

    python -m m2h_jax.eval.reproduce --list          # the steps, their commands and status
    python -m m2h_jax.eval.reproduce                 # run what is not done yet, in order
    python -m m2h_jax.eval.reproduce --only far-m2h-1 far-m2h-2 --dry-run

Each step is one `python -m m2h_jax.train` or `python -m m2h_jax.eval` command line, exactly as
RESULTS.md gives it. Training steps pass `--resume`, so a step killed half-way continues from
its latest checkpoint; a step counts as done when its output marker exists (a training run's
`final_eval.json`, an evaluation's table holding the rows it adds). The run folders' hashes
below follow from the flags (tests check them against `policy_run_dir`), and later steps name
earlier ones by them (`ppo.nav_init_from`, `--run-dir`-free evaluations of the default run).

Budget, from RESULTS.md's timings on the project's 2-core CPU machines (beside other jobs):
about 10 h in all, of which the three far Move2Hear budgets, which must run one after the
other, take 2-3 h (round 8's slower machine: about 4.5 h). The other training runs may run
beside them: at most two at once while tests run too (about 6-7 GB each in 24 GB).
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import subprocess
import sys
from pathlib import Path

# Round 6's pi_N settings: its own entropy, the auxiliary direction head, 10x the learning rate.
NAV = "--set ppo.nav_entropy_coef=0.01 --set ppo.nav_aux_coef=1.0"
LR1 = f"{NAV} --set ppo.nav_lr=1e-3"
FAR_EVAL = "--env far --episodes 64 --seeds 3 --batch 32"


@dataclasses.dataclass(frozen=True)
class Step:
    """One command of the reproduction. `done` is the file that marks it finished, and
    `holds` the strings that file must contain (an evaluation's table gains rows over time:
    "| Novelty" is that method's row)."""

    name: str
    module: str  # "m2h_jax.train" or "m2h_jax.eval"
    args: tuple[str, ...]
    done: str
    feeds: str  # what in RESULTS.md it produces
    holds: tuple[str, ...] = ()

    @property
    def argv(self) -> list[str]:
        resume = ("--resume",) if self.module == "m2h_jax.train" else ()
        return [sys.executable, "-m", self.module, *self.args, *resume]

    @property
    def command(self) -> str:
        """The command line as a user types it."""
        return "python " + shlex.join(self.argv[1:])

    def is_done(self, root: Path) -> bool:
        path = root / self.done
        if not path.is_file():
            return False
        text = path.read_text(errors="replace") if self.holds else ""
        return all(h in text for h in self.holds)


def _train(name: str, run: str, feeds: str, args: str) -> Step:
    return Step(name, "m2h_jax.train", tuple(shlex.split(args)), f"runs/{run}/final_eval.json",
                feeds)  # fmt: skip


def _eval(name: str, out: str, feeds: str, args: str, *holds: str) -> Step:
    return Step(name, "m2h_jax.eval", tuple(shlex.split(args)), out, feeds, holds)


STEPS: tuple[Step, ...] = (
    _train("near-m2h", "near-cpu-66b9ec84", "separators; Table 1 Move2Hear (pi_Q + f_R)",
           "--env near"),
    _train("near-novelty", "novelty-near-cpu-f12d05ff", "Table 1 Novelty",
           "--env near --learner novelty"),
    _train("near-novision", "novision-near-cpu-6f6aa593", "Table 3 near w/o vision",
           "--env near --learner novision"),
    _train("far-m2h-1", "far-cpu-25b27472", "Table 3 far (first budget)", f"--env far {LR1}"),
    _train("far-m2h-2", "far-cpu-ae6da6ed", "the privileged bound (second budget)",
           f"--env far {LR1} --set ppo.nav_init_from=runs/far-cpu-25b27472"),
    _train("far-m2h-3", "far-cpu-697730f9", "Table 2 Move2Hear (third budget)",
           f"--env far {NAV} --set ppo.nav_lr=5e-4 --set ppo.nav_init_from=runs/far-cpu-ae6da6ed"),
    # The learned far baselines keep rounds 3-4's settings: pi_N's entropy only.
    _train("far-novelty", "novelty-far-cpu-a20faeef", "Table 2 Novelty",
           "--env far --learner novelty --set ppo.nav_entropy_coef=0.01"),
    _train("far-avnav", "avnav-far-cpu-60c1153f", "Table 2 AV Navigator",
           "--env far --learner avnav --set ppo.nav_entropy_coef=0.01"),
    _train("far-novision", "novision-far-cpu-da0ed8ee", "Table 3 far w/o vision",
           f"--env far --learner novision {LR1}"),
    _eval("eval-near", "runs/near-cpu-66b9ec84/eval/near-test/ablations_near.md",
          "Table 1, Table 3 near, near noise and k = 3",
          "--env near --episodes 128 --seeds 3 --batch 64 --extra-episodes 64 --snrs 20 10 0",
          "| w/o vision"),
    _eval("eval-far-table2", "runs/far-cpu-697730f9/eval/far-test/table_far.md",
          "Table 2, per-step curves",
          f"{FAR_EVAL} --methods stand rotate random novelty avnav --suites main {NAV} "
          "--set ppo.nav_lr=5e-4 --set ppo.nav_init_from=runs/far-cpu-ae6da6ed "
          "--baseline-set ppo.nav_entropy_coef=0.01",
          "| Novelty", "| AV Navigator"),
    _eval("eval-far-table3", "runs/far-cpu-25b27472/eval/far-test/ablations_far.md",
          "Table 3 far", f"{FAR_EVAL} --methods stand rotate random --suites main ablations {LR1}",
          "| w/o vision"),
    _eval("eval-far-bound", "runs/far-cpu-ae6da6ed/eval/far-test/ablations_far.md",
          "the privileged bound",
          f"{FAR_EVAL} --methods stand rotate random --suites main ablations {LR1} "
          "--set ppo.nav_init_from=runs/far-cpu-25b27472",
          "| oracle pi_N"),
    _eval("eval-far-noise", "runs/far-cpu-25b27472/eval/far-test/k3.png", "far noise and k = 3",
          f"{FAR_EVAL} --methods stand proximity --suites noise k3 --extra-methods "
          "'Stand In-Place' 'Proximity Prior' Move2Hear --extra-episodes 32 --snrs 20 10 0 "
          f"{LR1}"),
)  # fmt: skip


def select(names: list[str] | None) -> list[Step]:
    """The steps named (all when None), in the reproduction's order."""
    if not names:
        return list(STEPS)
    known = {s.name for s in STEPS}
    bad = [n for n in names if n not in known]
    if bad:
        raise SystemExit(f"error: --only: unknown step(s) {', '.join(bad)}; "
                         f"known: {', '.join(s.name for s in STEPS)}")  # fmt: skip
    return [s for s in STEPS if s.name in names]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m m2h_jax.eval.reproduce",
        description="Run, in order, every training and evaluation behind RESULTS.md's current "
        "tables, skipping the steps already done (run from the repository root).",
    )
    p.add_argument(
        "--list",
        action="store_true",
        help="print each step's status, what it feeds and its command; run nothing",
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
        "--root",
        type=Path,
        default=Path("."),
        help="the repository root, where runs/ lives (default: the current folder)",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    steps = select(args.only)
    if args.list:
        for s in steps:
            state = "done" if s.is_done(args.root) else "to do"
            print(f"{s.name:16s} {state:6s} {s.feeds}\n    {s.command}")
        return 0
    todo = [s for s in steps if not s.is_done(args.root)]
    for i, s in enumerate(todo, 1):
        print(f"[{i}/{len(todo)}] {s.name}: {s.command}", flush=True)
        if args.dry_run:
            continue
        rc = subprocess.call(s.argv, cwd=args.root)
        if rc != 0:
            print(f"error: step {s.name} failed with exit code {rc}; rerun to continue "
                  f"from it (training steps resume from their latest checkpoint)",
                  file=sys.stderr)  # fmt: skip
            return rc
    if not todo:
        print("every step is done")
    return 0


if __name__ == "__main__":
    sys.exit(main())
