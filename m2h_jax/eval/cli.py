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
from m2h_jax.eval.options import DEFAULTS as D
from m2h_jax.eval.options import SUITES, EvalOptions
from m2h_jax.eval.session import load_evaluation
from m2h_jax.files import atomic_write_json
from m2h_jax.report.names import name as display_name
from m2h_jax.rl.learners import MOVE2HEAR, baselines
from m2h_jax.runs import PRESETS, preset_help


def _task_args(p: argparse.ArgumentParser) -> None:
    """What is evaluated: the task, the scenes and sounds, the runs' preset and config."""
    p.add_argument("--env", choices=["near", "far"], required=True,
                   help="near-target (Table 1) or far-target (Table 2) task")  # fmt: skip
    p.add_argument("--split", choices=["test", "val"], default=D.split,
                   help="scenes to evaluate on (test: unseen scenes, the paper's setting)")
    p.add_argument("--sounds", choices=["heard", "unheard", "both"], default=D.sounds,
                   help="heard: train-split clips; unheard: the clips of the --split scenes' own "
                   "split (test clips on test scenes, val clips on val; paper §5)")  # fmt: skip
    p.add_argument("--preset", choices=sorted(PRESETS), default=D.preset,
                   help="the training preset of the runs to evaluate (as given to train: "
                   f"{preset_help()}); a run not in runs/ is read from published/ (committed "
                   "runs, m2h_jax.published)")  # fmt: skip
    add_config_args(p, "YAML config of the runs, as given to train (default: "
                    "configs/<env>.yaml); it names the run folders", "ppo.updates=600")
    p.add_argument("--baseline-set", dest="baseline_overrides", action="append", default=None,
                   metavar="KEY=VALUE",
                   help="the learned baselines' (Novelty, AV Navigator) own --set flags, used "
                   "instead of --set to find their runs, when they were trained with other "
                   "settings than Move2Hear's (e.g. without nav.init_from); repeatable "
                   "(default: the --set flags)")  # fmt: skip
    p.add_argument("--run-dir", type=Path, default=D.run_dir,
                   help="the Move2Hear run of --env to evaluate (default: the folder the config "
                   "and preset name, runs/<env>-<preset>-<hash>); it must hold a finished run "
                   "of that task")  # fmt: skip


def _method_args(p: argparse.ArgumentParser) -> None:
    """Which methods, under which evaluation-only settings."""
    p.add_argument("--methods", nargs="+", default=list(D.methods),
                   help="evaluate only these baselines (kinds like novelty, doa, or names); "
                   "Move2Hear is always included")  # fmt: skip
    p.add_argument("--refiner-updates", type=int, default=D.refiner_updates,
                   help="updates that adapt each heuristic baseline's own f_R (from Move2Hear's) "
                   "on its own train episodes (default policy_eval.baseline_refiner_updates)")
    p.add_argument("--switch-step", type=int, default=D.switch_step,
                   help="far: T_N of the composite pi_N -> pi_Q (default policy_eval.switch_step)")
    p.add_argument("--far-start-from", choices=["every", "target"], default=D.far_start_from,
                   help="far: the start lies 4-12 m (world.far_start_range) from every source "
                   "(every, the rule the policies train under) or from the target alone (target: "
                   "the other reading of the paper's '4 to 12 m from other sources'; distractors "
                   "anywhere). target writes to <run dir>/eval/far-<split>-from-target by "
                   "default")  # fmt: skip


def _episode_args(p: argparse.ArgumentParser) -> None:
    """How many episodes, which parts, and where the outputs go."""
    p.add_argument("--episodes", type=int, default=D.episodes,
                   help="episodes per seed and condition (paper: 1000)")
    p.add_argument("--seeds", type=int, default=D.seeds, help="evaluation seeds (paper: 3)")
    p.add_argument("--batch", type=int, default=D.batch,
                   help="episodes run in lock-step per jitted call (memory vs speed)")
    p.add_argument("--suites", nargs="+", choices=SUITES, default=list(D.suites),
                   help="which parts to run (default all; nav / switch apply to far only)")
    p.add_argument("--extra-methods", nargs="+", default=list(D.extra_methods),
                   help="methods of the noise and k = 3 figures")
    p.add_argument("--snrs", nargs="+", type=float, default=list(D.snrs),
                   help="microphone-noise SNRs (dB) of the noise figure")
    p.add_argument("--extra-episodes", type=int, default=D.extra_episodes,
                   help="episodes per seed for noise / k3 / nav / switch and the far-target "
                   "w/o pi_N / w/o pi_Q rows (default --episodes)")  # fmt: skip
    p.add_argument("--media-episodes", type=int, default=D.media_episodes,
                   help="episodes per method written as WAVs / PNGs / GIFs")
    p.add_argument("--out", type=Path, default=D.out,
                   help="output folder (default <run dir>/eval/<env>-<split>)")
    p.add_argument("--publish", action="store_true",
                   help="add this evaluation's outputs (tables, per-episode arrays, summary; no "
                   "media or cache) to the evaluated run's publication, "
                   "published/<run-name>/eval/ (the run must be published: python -m "
                   "m2h_jax.train ... --publish); meanwhile each finished method's results "
                   "are copied to published/.partial/ (commit it: the next machine resumes "
                   "from there)")  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m m2h_jax.eval",
        description="Evaluate Move2Hear and every baseline on the same episodes: the paper's "
        "tables (SI-SDR, STFT distance, KS tests), per-step curves, noise, k = 3, ablations, "
        "navigation, and listenable episodes. Needs finished runs of python -m m2h_jax.train.",
    )
    _task_args(p)
    _method_args(p)
    _episode_args(p)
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


def check(opts: EvalOptions) -> None:
    """What can be refused before anything loads (ConfigError naming the flag)."""
    if opts.far_start_from != "every" and opts.env != "far":
        raise ConfigError("--far-start-from: applies to --env far only")
    check_methods(opts.env, list(opts.methods))
    check_methods(opts.env, list(opts.extra_methods), "--extra-methods", kinds=False)
    for name in ("episodes", "seeds", "batch", "media_episodes"):
        if getattr(opts, name) < (0 if name == "media_episodes" else 1):
            raise ConfigError(f"--{name.replace('_', '-')}: must be >= 1, got "
                              f"{getattr(opts, name)}")  # fmt: skip


def evaluate(opts: EvalOptions) -> dict:
    """The suites of `opts.suites` on the run `opts` names (module docstring: what each
    writes); returns the summary written to summary.json."""
    ev = load_evaluation(opts)
    suites = set(opts.suites)
    results: dict[str, dict] = {}
    if {"main", "ablations"} & suites:
        results = P.main_suite(ev)
    if "ablations" in suites and results:
        P.ablations_suite(ev, results)
    extra = [m for m in ev.methods if m.name in opts.extra_methods]
    if "noise" in suites:
        P.noise_suite(ev, extra)
    if "k3" in suites:
        P.k3_suite(ev, extra)
    if "nav" in suites and opts.env == "far":
        P.nav_suite(ev)
    if "switch" in suites and opts.env == "far":
        P.switch_suite(ev)
    if "media" in suites and opts.media_episodes:
        P.media_suite(ev)
    summary, out = ev.summary, ev.out
    summary["wall_s"]["total"] = round(time.perf_counter() - ev.t_start, 1)
    summary["out"] = str(out)
    atomic_write_json(out / "summary.json", summary)
    print(f"evaluation written to {out} ({summary['wall_s']['total']:.0f} s)")
    if opts.publish:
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
    opts = EvalOptions.from_args(build_parser().parse_args(argv))

    def run() -> int:
        check(opts)
        evaluate(opts)
        return 0

    return guard(run, INTERRUPTED)  # a config value, a bank file, a missing run: one line


if __name__ == "__main__":
    sys.exit(main())
