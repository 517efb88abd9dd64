"""`python -m m2h_jax.eval --env near|far`: the paper's evaluation on a trained run.

Writes into `<run>/eval/<env>-<split>/` (default run: the Move2Hear run of this config/preset):
  table_<env>.{md,csv,json}        Table 1 (near) / 2 (far): final-step SI-SDR and STFT distance,
                                   heard and unheard, mean +- std over seeds, KS p vs Move2Hear
  steps_<cond>.png                 per-step SI-SDR of every method (Fig. 3a)
  pairs_<env>.{md,csv,json}        separation by scenario pair (supp.)
  distance_<cond>.png              separation vs minimum inter-source distance (supp.)
  ablations_<env>.{md,csv,json}    Table 3: w/o f_R (f_M alone), far: w/o pi_N, w/o pi_Q
  noise.png, k3.png                microphone-noise robustness (Fig. 4), k = 3 sources (Fig. 3b)
  navigation.{md,csv,json}         far: AV-navigation SPL / SR with distractors (supp.)
  switch_time.png                  far: the composite's switch time T_N swept on val (supp.)
  media/<method>/                  WAVs (mixture at start / end pose, predicted and true target),
                                   trajectory PNGs and view GIFs of a few episodes
  results_<cond>.npz, summary.json per-episode results, budgets and wall times
  cache/                           one npz per (condition, method): a rerun (after a crash, or
                                   with more methods) recomputes only what is missing or stale
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from m2h_jax import published
from m2h_jax.config import ConfigError, add_config_args
from m2h_jax.errors import guard
from m2h_jax.eval import parts as P
from m2h_jax.eval import suite as S
from m2h_jax.eval.parts import SUITES
from m2h_jax.files import atomic_write_json
from m2h_jax.report.names import name as display_name
from m2h_jax.rl.learners import MOVE2HEAR, baselines
from m2h_jax.runs import PRESETS


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m m2h_jax.eval",
        description="Evaluate Move2Hear and every baseline on the same episodes: the paper's "
        "tables (SI-SDR, STFT distance, KS tests), per-step curves, noise, k = 3, ablations, "
        "navigation, and listenable episodes. Needs finished runs of python -m m2h_jax.train.",
    )
    p.add_argument("--env", choices=["near", "far"], required=True,
                   help="near-target (Table 1) or far-target (Table 2) task")  # fmt: skip
    p.add_argument(
        "--split",
        choices=["test", "val"],
        default="test",
        help="scenes to evaluate on (test: unseen scenes, the paper's setting)",
    )
    p.add_argument(
        "--sounds",
        choices=["heard", "unheard", "both"],
        default="both",
        help="heard: train-split clips; unheard: the clips of the --split scenes' own split "
        "(test clips on test scenes, val clips on val; paper §5)",
    )
    p.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default="cpu",
        help="the training preset of the runs to evaluate (as given to train); a run not "
        "in runs/ is read from published/ (committed runs, m2h_jax.published)",
    )
    add_config_args(
        p,
        "YAML config of the runs, as given to train (default: "
        "configs/<env>.yaml); it names the run folders",
        "ppo.updates=600",
    )
    p.add_argument("--baseline-set", dest="baseline_overrides", action="append", default=None,
                   metavar="KEY=VALUE",
                   help="the learned baselines' (Novelty, AV Navigator) own --set flags, used "
                   "instead of --set to find their runs, when they were trained with other "
                   "settings than Move2Hear's (e.g. without ppo.nav_init_from); repeatable "
                   "(default: the --set flags)")  # fmt: skip
    p.add_argument(
        "--refiner-updates",
        type=int,
        default=None,
        help="updates that adapt each heuristic baseline's own f_R (from Move2Hear's) "
        "on its own train episodes (default policy_eval.baseline_refiner_updates)",
    )
    p.add_argument(
        "--switch-step",
        type=int,
        default=None,
        help="far: T_N of the composite pi_N -> pi_Q (default policy_eval.switch_step)",
    )
    p.add_argument(
        "--far-start-from",
        choices=["every", "target"],
        default="every",
        help="far: the start lies 4-12 m (world.far_start_range) from every source (every, "
        "the rule the policies train under) or from the target alone (target: the other "
        "reading of the paper's '4 to 12 m from other sources'; distractors anywhere). "
        "target writes to <run dir>/eval/far-<split>-from-target by default",
    )
    p.add_argument(
        "--episodes", type=int, default=1000, help="episodes per seed and condition (paper: 1000)"
    )
    p.add_argument("--seeds", type=int, default=3, help="evaluation seeds (paper: 3)")
    p.add_argument(
        "--batch",
        type=int,
        default=50,
        help="episodes run in lock-step per jitted call (memory vs speed)",
    )
    p.add_argument(
        "--methods",
        nargs="+",
        default=[],
        help="evaluate only these baselines (kinds like novelty, doa, or names); "
        "Move2Hear is always included",
    )
    p.add_argument(
        "--suites",
        nargs="+",
        choices=SUITES,
        default=list(SUITES),
        help="which parts to run (default all; nav / switch apply to far only)",
    )
    p.add_argument(
        "--extra-methods",
        nargs="+",
        default=["Stand In-Place", "Proximity Prior", "Novelty", "Move2Hear"],
        help="methods of the noise and k = 3 figures",
    )
    p.add_argument(
        "--snrs",
        nargs="+",
        type=float,
        default=[30.0, 20.0, 10.0, 5.0],
        help="microphone-noise SNRs (dB) of the noise figure",
    )
    p.add_argument(
        "--extra-episodes",
        type=int,
        default=None,
        help="episodes per seed for noise / k3 / nav / switch and the far-target "
        "w/o pi_N / w/o pi_Q rows (default --episodes)",
    )
    p.add_argument(
        "--media-episodes",
        type=int,
        default=3,
        help="episodes per method written as WAVs / PNGs / GIFs",
    )
    p.add_argument(
        "--run-dir",
        type=Path,
        default=None,
        help="the Move2Hear run of --env to evaluate (default: the folder the config "
        "and preset name, runs/<env>-<preset>-<hash>); it must hold a finished run "
        "of that task",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output folder (default <run dir>/eval/<env>-<split>)",
    )
    p.add_argument(
        "--publish",
        action="store_true",
        help="add this evaluation's outputs (tables, per-episode arrays, summary; no media "
        "or cache) to the evaluated run's publication, published/<run-name>/eval/ (the run "
        "must be published: python -m m2h_jax.train ... --publish)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def baseline_names(task: str) -> dict[str, str]:
    """identifier -> table name of every baseline of `task`'s table (what --methods may name):
    the learned ones, then the heuristic ones (rl.learners.baselines)."""
    return {r.name: display_name(r.name) for learned in (True, False)
            for r in baselines(task, learned)}  # fmt: skip


def check_methods(task: str, only: list[str], flag: str = "--methods",
                  kinds: bool = True) -> None:  # fmt: skip
    """ConfigError naming the known methods for a name in `only` that is none of them (with
    `kinds`, a kind such as doa names its baseline too)."""
    known = baseline_names(task)
    names = [*known.values(), S.MAIN]
    ok = {*names, *(known if kinds else ()), MOVE2HEAR.name}
    bad = [m for m in only if m not in ok]
    if bad:
        allowed = (f"kinds {', '.join(known)} or names " if kinds else "") + ", ".join(names)
        raise ConfigError(f"{flag}: unknown {', '.join(map(repr, bad))} for --env {task}; "
                          f"known: {allowed}")  # fmt: skip


def _check(args) -> None:
    if getattr(args, "far_start_from", "every") != "every" and args.env != "far":
        raise ConfigError("--far-start-from: applies to --env far only")
    check_methods(args.env, args.methods)
    check_methods(args.env, args.extra_methods, "--extra-methods", kinds=False)
    for name in ("episodes", "seeds", "batch", "media_episodes"):
        if getattr(args, name) < (0 if name == "media_episodes" else 1):
            raise ConfigError(f"--{name.replace('_', '-')}: must be >= 1, got "
                              f"{getattr(args, name)}")  # fmt: skip


def evaluate(args) -> dict:
    """The suites of --suites on the run `args` names (module docstring: what each writes);
    returns the summary written to summary.json."""
    ev = P.load_evaluation(args)
    results: dict[str, dict] = {}
    if {"main", "ablations"} & set(args.suites):
        results = P.main_suite(ev)
    if "ablations" in args.suites and results:
        P.ablations_suite(ev, results)
    extra = [m for m in ev.methods if m.name in args.extra_methods]
    if "noise" in args.suites:
        P.noise_suite(ev, extra)
    if "k3" in args.suites:
        P.k3_suite(ev, extra)
    if "nav" in args.suites and args.env == "far":
        P.nav_suite(ev)
    if "switch" in args.suites and args.env == "far":
        P.switch_suite(ev)
    if "media" in args.suites and args.media_episodes:
        P.media_suite(ev)
    summary, out = ev.summary, ev.out
    summary["wall_s"]["total"] = round(time.perf_counter() - ev.t_start, 1)
    summary["out"] = str(out)
    atomic_write_json(out / "summary.json", summary)
    print(f"evaluation written to {out} ({summary['wall_s']['total']:.0f} s)")
    if getattr(args, "publish", False):
        run_dir = ev.run_dir
        if not out.resolve().is_relative_to(run_dir.resolve()):
            raise ConfigError(f"--publish: {out} is not inside the evaluated run {run_dir} "
                              "(drop --out to publish)")  # fmt: skip
        if published.open_published(run_dir, None) is None:
            raise ConfigError(f"--publish: {run_dir} is not published; publish it first "
                              "(python -m m2h_jax.train ... --publish)")  # fmt: skip
        print(f"published -> {published.publish_eval(run_dir, out)}")
    return summary


INTERRUPTED = ("each method's finished results are kept in <out>/cache; run the same command "
               "again to compute only the rest")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def run() -> int:
        _check(args)
        evaluate(args)
        return 0

    return guard(run, INTERRUPTED)  # a config value, a bank file, a missing run: one line


if __name__ == "__main__":
    sys.exit(main())
