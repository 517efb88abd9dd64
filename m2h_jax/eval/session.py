"""One `python -m m2h_jax.eval` run, loaded: `Evaluation` holds what every part shares (the
options, config, frozen separators f_B / f_M, the train and evaluation banks, the methods with
their own f_R, the runner, the output folder and the summary that becomes summary.json);
`load_evaluation` builds it from `EvalOptions`."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
from tqdm import tqdm

from m2h_jax import published
from m2h_jax.config import ConfigError
from m2h_jax.data import banks_fingerprint, load_env_banks
from m2h_jax.env.types import SOUNDS, describe_sounds, sound_split
from m2h_jax.eval import runner as R
from m2h_jax.eval import suite as S
from m2h_jax.eval.options import EvalOptions
from m2h_jax.report import tables as report
from m2h_jax.rl.learners import MOVE2HEAR
from m2h_jax.runs import policy_run_dir, resolve_config
from m2h_jax.training.separators import load_separators


@dataclass
class Evaluation:
    """What every part of one `python -m m2h_jax.eval` run shares: the flags, the config, the
    frozen separators f_B / f_M, the train and evaluation banks, the methods (Move2Hear and
    the baselines, each with its own f_R), the runner, the output folder and the summary that
    becomes summary.json."""

    opts: EvalOptions
    cfg: Any
    seps: Any
    train_banks: Any
    banks: Any
    methods: list
    runner: R.Runner
    out: Path
    flags: str
    summary: dict
    t_start: float
    run_dir: Path | None = None  # the evaluated Move2Hear run (runs/<name>, maybe published)
    mirror: Path | None = None  # --publish: out/cache's copy in published/ (partial_dir)

    @property
    def conds(self) -> list[str]:
        """The sound conditions evaluated (heard, unheard)."""
        return list(SOUNDS) if self.opts.sounds == "both" else [self.opts.sounds]

    def split_of(self, cond: str) -> int:
        """The clip split of sound condition `cond` on the evaluated scenes."""
        return sound_split(cond, self.opts.split)

    @property
    def extra_eps(self) -> int:
        """Episodes per seed of noise / k3 / nav / switch and the far-target pi ablations."""
        return self.opts.extra_episodes or self.opts.episodes

    @property
    def main_method(self) -> S.Method:
        return next(m for m in self.methods if m.id == "move2hear")

    @property
    def T(self) -> int:
        """The episode length (steps) of the task."""
        return self.main_method.spec.env.max_steps

    @property
    def progress(self) -> bool:
        return self.opts.progress

    def n_batches(self, eps: int) -> int:
        """Jitted batches of one method over every seed for `eps` episodes per seed."""
        return -(-eps // self.runner.n_envs) * self.opts.seeds

    def run(self, tag: str, m, episodes: int, progress_bar=None, **variant):
        """Per-episode results of `m` under `variant`, cached in out/cache (resumable)."""
        return R.cached_run(self.runner, self.out / "cache", tag, m, episodes, self.opts.seeds,
                            progress_bar, self.mirror, **variant)  # fmt: skip

    def bar(self, total: int, desc: str):
        return tqdm(total=total, desc=desc, unit="batch", disable=not self.progress, leave=False)

    def timed(self, name: str, t0: float) -> None:
        self.summary["wall_s"][name] = round(time.perf_counter() - t0, 1)


def _summary(opts: EvalOptions, rule: str, methods: list, skipped: list) -> dict:
    """summary.json's start: what was evaluated, each method's f_R source and budgets."""
    return {"env": opts.env, "split": opts.split, "preset": opts.preset,
            "far_start_from": rule,
            "sounds": {c: describe_sounds(c, opts.split) for c in SOUNDS},
            "episodes": opts.episodes, "seeds": opts.seeds, "skipped": skipped,
            "methods": [m.name for m in methods],
            "refiner_source": {m.name: m.refiner_source for m in methods},
            "budgets": {m.name: {"env_steps": m.env_steps,
                                 "refiner_env_steps": m.refiner_env_steps}
                        for m in methods},
            "wall_s": {}}  # fmt: skip


def _methods(opts: EvalOptions, cfg, seps, train_banks) -> tuple[list, list, str]:
    """(the methods, the skipped messages, the train flags that name the runs): a missing run
    becomes a ConfigError naming how to train it; a far start rule other than "every" applies
    to every method alike (and keys its cache)."""
    # A missing run's hint repeats the flags that name it.
    flags = S.train_flags(opts.config, list(opts.overrides))
    bcfg, bflags = None, None
    if opts.baseline_overrides is not None:
        bcfg = resolve_config(opts.preset, opts.env, opts.config, opts.baseline_overrides)
        bflags = S.train_flags(opts.config, list(opts.baseline_overrides))
    try:
        methods, skipped = S.build_methods(
            cfg, opts.preset, opts.env, seps, train_banks, opts.methods, opts.progress,
            opts.refiner_updates, opts.switch_step, opts.run_dir, flags, bcfg, bflags,
        )  # fmt: skip
    except S.MissingRun as e:
        raise ConfigError(str(e)) from None
    for msg in skipped:
        print(f"skipped: {msg}")
    if opts.far_start_from != "every":
        for m in methods:
            m.spec = m.spec.with_env(far_start_from=opts.far_start_from)
            m.fingerprint += f"-from-{opts.far_start_from}"
    return methods, skipped, flags


def load_evaluation(opts: EvalOptions) -> Evaluation:
    """The config, separators, banks and methods of `opts` (a wrong --run-dir is refused
    before anything loads; a missing run becomes a ConfigError naming how to train it)."""
    cfg = resolve_config(opts.preset, opts.env, opts.config, opts.overrides)
    t_start = time.perf_counter()
    if opts.run_dir is not None:  # refuse a wrong run before loading anything
        try:
            S.check_run_dir(opts.run_dir, opts.env)
        except S.MissingRun as e:
            raise ConfigError(f"--run-dir {e}") from None
    seps = load_separators(cfg, opts.preset)  # never pretrains: evaluation needs a run
    train_banks = jax.device_put(load_env_banks(cfg, "train", opts.progress))
    methods, skipped, flags = _methods(opts, cfg, seps, train_banks)
    banks = jax.device_put(load_env_banks(cfg, opts.split, opts.progress))
    run_dir = opts.run_dir or policy_run_dir(cfg, opts.preset, opts.env, MOVE2HEAR)
    rule = opts.far_start_from
    suffix = "" if rule == "every" else f"-from-{rule}"
    out = opts.out or run_dir / "eval" / f"{opts.env}-{opts.split}{suffix}"
    out.mkdir(parents=True, exist_ok=True)
    runner = R.Runner(seps, banks, min(opts.batch, opts.episodes), cfg.policy_eval.seed,
                      banks_fingerprint(cfg, opts.split))  # fmt: skip
    return Evaluation(opts, cfg, seps, train_banks, banks, methods, runner, out, flags,
                      _summary(opts, rule, methods, skipped), t_start, run_dir,
                      _resume_published(opts, run_dir, out))  # fmt: skip


def _resume_published(opts: EvalOptions, run_dir: Path, out: Path) -> Path | None:
    """With --publish, the folder in published/ that mirrors out/cache (partial_dir), after
    copying into out/cache what an earlier machine left there: an evaluation longer than a
    session resumes from its committed half."""
    if not opts.publish or not out.resolve().is_relative_to(run_dir.resolve()):
        return None
    mirror = published.partial_dir(run_dir, out) / "cache"
    copied = R.sync_cache(mirror, out / "cache")
    if copied:
        print(f"resuming: {len(copied)} cached results from {mirror} (an earlier machine's)")
    return mirror


def keep_earlier_rows(ev: Evaluation, cond: str, res: dict, **variant) -> dict:
    """`res` with the methods that --methods leaves out this time but an earlier evaluation
    ran on these very episodes (their cached results, said in one line), in table order: a
    table is not rewritten with fewer rows for asking about fewer methods."""
    if not ev.opts.methods:
        return res
    kept = R.earlier_results(ev.runner, ev.out / "cache", cond, ev.opts.episodes, ev.opts.seeds,
                             set(res), **variant)  # fmt: skip
    if kept:
        print(f"{cond}: kept the rows of {', '.join(kept)} from {ev.out / 'cache'} (evaluated "
              "earlier on these episodes; not in --methods this time)")  # fmt: skip
    return dict(sorted({**res, **kept}.items(), key=lambda kv: S.table_rank(kv[0])))


def note_dropped_rows(path: Path, tables: dict) -> None:
    """Say which methods a table at `path` had that its rewrite lacks (a baseline whose run
    is gone: skipped above), before it is rewritten."""
    if not path.is_file():
        return
    now = {r.method for rows in tables.values() for r in rows}
    before = {r.method for rows in report.read_tables_json(path).values() for r in rows}
    if before - now:
        print(f"note: {path.with_suffix('.md')} loses its rows of "
              f"{', '.join(sorted(before - now))} (not evaluated now, none cached)")
