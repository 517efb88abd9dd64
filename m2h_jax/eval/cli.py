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
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from m2h_jax.config import ConfigError, add_config_args, load_config

SUITES = ("main", "ablations", "noise", "k3", "nav", "switch", "media")
SOUNDS = {"heard": ("Heard", 0), "unheard": ("Unheard", 2)}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m m2h_jax.eval",
        description="Evaluate Move2Hear and every baseline on the same episodes: the paper's "
        "tables (SI-SDR, STFT distance, KS tests), per-step curves, noise, k = 3, ablations, "
        "navigation, and listenable episodes. Needs finished runs of python -m m2h_jax.train.",
    )
    p.add_argument("--env", choices=["near", "far"], required=True,
                   help="near-target (Table 1) or far-target (Table 2) task")  # fmt: skip
    p.add_argument("--split", choices=["test", "val"], default="test",
                   help="scenes to evaluate on (test: unseen scenes, the paper's setting)")
    p.add_argument("--sounds", choices=["heard", "unheard", "both"], default="both",
                   help="heard: train-split clips; unheard: test-split clips (paper §5)")
    p.add_argument("--preset", choices=["smoke", "cpu", "paper"], default="cpu",
                   help="the training preset of the runs to evaluate (as given to train)")
    add_config_args(p, "YAML config of the runs, as given to train (default: "
                    "configs/<env>.yaml); it names the run folders", "ppo.updates=600")
    p.add_argument("--baseline-set", dest="baseline_overrides", action="append", default=None,
                   metavar="KEY=VALUE",
                   help="the learned baselines' (Novelty, AV Navigator) own --set flags, used "
                   "instead of --set to find their runs, when they were trained with other "
                   "settings than Move2Hear's (e.g. without ppo.nav_init_from); repeatable "
                   "(default: the --set flags)")  # fmt: skip
    p.add_argument("--refiner-updates", type=int, default=None,
                   help="updates that adapt each heuristic baseline's own f_R (from Move2Hear's) "
                   "on its own train episodes (default policy_eval.baseline_refiner_updates)")
    p.add_argument("--switch-step", type=int, default=None,
                   help="far: T_N of the composite pi_N -> pi_Q (default policy_eval.switch_step)")
    p.add_argument("--episodes", type=int, default=1000,
                   help="episodes per seed and condition (paper: 1000)")
    p.add_argument("--seeds", type=int, default=3, help="evaluation seeds (paper: 3)")
    p.add_argument("--batch", type=int, default=50,
                   help="episodes run in lock-step per jitted call (memory vs speed)")
    p.add_argument("--methods", nargs="+", default=[],
                   help="evaluate only these baselines (kinds like novelty, doa, or names); "
                   "Move2Hear is always included")
    p.add_argument("--suites", nargs="+", choices=SUITES, default=list(SUITES),
                   help="which parts to run (default all; nav / switch apply to far only)")
    p.add_argument("--extra-methods", nargs="+",
                   default=["Stand In-Place", "Proximity Prior", "Novelty", "Move2Hear"],
                   help="methods of the noise and k = 3 figures")
    p.add_argument("--snrs", nargs="+", type=float, default=[30.0, 20.0, 10.0, 5.0],
                   help="microphone-noise SNRs (dB) of the noise figure")
    p.add_argument("--extra-episodes", type=int, default=None,
                   help="episodes per seed for noise / k3 / nav / switch and the far-target "
                   "w/o pi_N / w/o pi_Q rows (default --episodes)")
    p.add_argument("--media-episodes", type=int, default=3,
                   help="episodes per method written as WAVs / PNGs / GIFs")
    p.add_argument("--run-dir", type=Path, default=None,
                   help="the Move2Hear run of --env to evaluate (default: the folder the config "
                   "and preset name, runs/<env>-<preset>-<hash>); it must hold a finished run "
                   "of that task")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default <run dir>/eval/<env>-<split>)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def _check(args) -> None:
    for name in ("episodes", "seeds", "batch", "media_episodes"):
        if getattr(args, name) < (0 if name == "media_episodes" else 1):
            raise ConfigError(f"--{name.replace('_', '-')}: must be >= 1, got "
                              f"{getattr(args, name)}")  # fmt: skip


REFERENCE = "Reference (no separation)"
MIXTURE_ROW = "Mixture at the start pose"
ORACLE_BLOCK = "Bound (privileged, not a baseline)"


def _rows(results: dict, metrics=("si_sdr", "stft_distance")):
    from m2h_jax.eval.report import results_table
    from m2h_jax.eval.suite import MAIN

    ref = MAIN if MAIN in results else None
    return results_table({m: {k: r[k] for k in metrics} for m, r in results.items()}, ref,
                         metrics)  # fmt: skip


def start_distance_tables(results: dict, start_range: tuple[float, float]) -> dict:
    """Far-target rows per start-distance bin (edges 6, 8, 10 m inside `start_range`, the last
    bin closed): final SI-SDR and approach (start minus final geodesic distance to the
    target), KS-tested against Move2Hear. `results`: column label -> method -> per-episode
    arrays [seeds, episodes], the same episodes for every method. A bin that some seed has no
    episode in is left out (its seed spread is undefined)."""
    lo, hi = start_range
    edges = [lo, *[e for e in (6.0, 8.0, 10.0) if lo < e < hi], hi]
    tables = {}
    for label, res in results.items():
        d0 = next(iter(res.values()))["start_distance"]
        for a, b in zip(edges[:-1], edges[1:]):
            mask = (d0 >= a) & ((d0 < b) if b < hi else (d0 <= b))
            if not mask.any(axis=1).all():
                continue
            sub = {m: {"si_sdr": np.where(mask, r["si_sdr"], np.nan),
                       "approach": np.where(mask, r["start_distance"] - r["distance_to_target"],
                                            np.nan)}
                   for m, r in res.items()}  # fmt: skip
            tables[(f"start {a:g}-{b:g} m", label)] = _rows(sub, ("si_sdr", "approach"))
    return tables


def evaluate(args) -> dict:
    import jax
    from tqdm import tqdm

    from m2h_jax.bake import load_env_banks
    from m2h_jax.eval import plots, report
    from m2h_jax.eval import suite as S
    from m2h_jax.train import PRESETS, load_separators, policy_run_dir, task_config_path

    config = args.config if args.config is not None else task_config_path(args.env)
    cfg = load_config(config, args.overrides, base_overrides=PRESETS[args.preset])
    t_start = time.perf_counter()
    if args.run_dir is not None:  # refuse a wrong run before loading anything
        try:
            S.check_run_dir(args.run_dir, args.env)
        except S.MissingRun as e:
            raise ConfigError(f"--run-dir {e}") from None
    seps = load_separators(cfg, args.preset)  # never pretrains: evaluation needs a run
    # A missing run's hint repeats the flags that name it.
    flags = S.train_flags(args.config, args.overrides)
    bcfg, bflags = None, None
    if args.baseline_overrides is not None:
        bcfg = load_config(config, args.baseline_overrides, base_overrides=PRESETS[args.preset])
        bflags = S.train_flags(args.config, args.baseline_overrides)
    progress = not args.no_progress
    train_banks = jax.device_put(load_env_banks(cfg, "train", progress))
    try:
        methods, skipped = S.build_methods(
            cfg, args.preset, args.env, seps, train_banks, tuple(args.methods), progress,
            args.refiner_updates, args.switch_step, args.run_dir, flags, bcfg, bflags,
        )  # fmt: skip
    except S.MissingRun as e:
        raise ConfigError(str(e)) from None
    for msg in skipped:
        print(f"skipped: {msg}")
    banks = jax.device_put(load_env_banks(cfg, args.split, progress))
    run_dir = args.run_dir or policy_run_dir(cfg, args.preset, args.env)
    default_out = run_dir / "eval" / f"{args.env}-{args.split}"
    out = args.out or default_out
    out.mkdir(parents=True, exist_ok=True)
    runner = S.Runner(seps, banks, min(args.batch, args.episodes), cfg.policy_eval.seed)
    conds = list(SOUNDS) if args.sounds == "both" else [args.sounds]
    extra_eps = args.extra_episodes or args.episodes
    main_method = next(m for m in methods if m.name == S.MAIN)
    T = main_method.spec.env.max_steps
    n_batches = lambda eps: -(-eps // runner.n_envs) * args.seeds
    summary: dict = {"env": args.env, "split": args.split, "preset": args.preset,
                     "episodes": args.episodes, "seeds": args.seeds, "skipped": skipped,
                     "methods": [m.name for m in methods], "wall_s": {}}  # fmt: skip

    cache = out / "cache"

    def run(tag: str, m, episodes: int, progress_bar=None, **variant):
        """Per-episode results of `m` under `variant`, cached in out/cache (resumable)."""
        return S.cached_run(runner, cache, tag, m, episodes, args.seeds, progress_bar, **variant)

    def bar(total: int, desc: str):
        return tqdm(total=total, desc=desc, unit="batch", disable=not progress, leave=False)

    def timed(name: str, t0: float) -> None:
        summary["wall_s"][name] = round(time.perf_counter() - t0, 1)

    results: dict[str, dict] = {}
    if {"main", "ablations"} & set(args.suites):
        t0 = time.perf_counter()
        for cond in conds:
            label, split = SOUNDS[cond]
            b = bar(n_batches(args.episodes) * len(methods), f"{args.env} {cond}")
            results[cond] = {m.name: run(cond, m, args.episodes, b, sound_split=split)
                             for m in methods}  # fmt: skip
            b.close()
            S.save_results(out / f"results_{cond}.npz", results[cond])
        timed("main", t0)
        tables: dict = {SOUNDS[c][0]: _rows(results[c]) for c in conds}
        # Reference block: the unprocessed mixture where the episodes start (Stand In-Place
        # never leaves that pose), scored like the separators' output.
        # Its episodes are the ones just run (same seeds and variant): no second run.
        if "Stand In-Place" in results[conds[0]]:
            for c in conds:
                r = results[c]["Stand In-Place"]
                mix = {"si_sdr": r["si_sdr_mixture"], "stft_distance": r["stft_distance_mixture"]}
                tables[(REFERENCE, SOUNDS[c][0])] = _rows({MIXTURE_ROW: mix})
                summary.setdefault("mixture_at_start", {})[c] = {
                    k: float(np.nanmean(v)) for k, v in mix.items()
                }
        paths = report.write_tables(out, f"table_{args.env}", tables,
                                    title=f"{args.env}-target, {args.split} scenes")  # fmt: skip
        print(Path(paths["md"]).read_text())
        # Beside the paper's unpaired KS test: Move2Hear against each method on the same episodes.
        print(report.write_paired_tables(out, f"paired_{args.env}",
                                         {SOUNDS[c][0]: results[c] for c in conds}, S.MAIN))
        for c in conds:
            curves = {m: r["si_sdr_step_curve"] for m, r in results[c].items()}
            plots.plot_step_curves(out / f"steps_{c}.png", curves,
                                   title=f"{args.env}-target, {SOUNDS[c][0].lower()} sounds")
            dist = {m: (r["min_source_distance"].ravel(), r["si_sdr"].ravel())
                    for m, r in results[c].items()}  # fmt: skip
            plots.plot_vs_distance(out / f"distance_{c}.png", dist,
                                   title="final SI-SDR vs minimum inter-source distance")
        pair_tables = {}
        for c in conds:
            scen = S.scenario_of(next(iter(results[c].values()))["src_classes"])
            for pair in ("S vs S", "S vs M", "S vs B", "M vs S", "M vs M", "M vs B"):
                mask = scen == pair
                if not mask.any(axis=1).all():  # every seed needs episodes of the pair
                    continue
                sub = {m: {"si_sdr": np.where(mask, r["si_sdr"], np.nan)}
                       for m, r in results[c].items()}  # fmt: skip
                pair_tables[(SOUNDS[c][0], pair)] = _rows(sub, ("si_sdr",))
        report.write_tables(out, f"pairs_{args.env}", pair_tables, metrics=("si_sdr",),
                            title="final SI-SDR by scenario pair (target vs distractor)")
        if args.env == "far":
            labelled = {SOUNDS[c][0]: results[c] for c in conds}
            start_tables = start_distance_tables(labelled, main_method.spec.env.far_start_range)
            report.write_tables(out, "by_start_far", start_tables,
                                metrics=("si_sdr", "approach"),
                                title="final SI-SDR and approach (start minus final geodesic "
                                "distance to the target) by start distance")  # fmt: skip
            report.write_end_distance_table(out, "by_end_far", labelled)
            report.write_end_distance_table(out, "by_distractor_far", labelled,
                                            key="distance_to_distractor",
                                            what="the nearest distractor")  # fmt: skip

    if "ablations" in args.suites and results:
        t0 = time.perf_counter()
        abl: dict = {}
        oracle_rows: dict = {}
        try:
            novision = S.novision_method(cfg, args.preset, args.env, seps, train_banks,
                                         main_method, flags)  # fmt: skip
        except S.MissingRun as e:
            novision = None
            print(f"ablation w/o vision skipped: {e}")
            summary["skipped"].append(f"w/o vision: {e}")
        for c in conds:
            label, split = SOUNDS[c]
            r = results[c][S.MAIN]
            rows = {S.MAIN: r, "w/o f_R": {"si_sdr": r["si_sdr_passive"],
                                           "stft_distance": r["stft_distance_passive"]}}
            if novision is not None:
                rows["w/o vision"] = run(f"ablation-{c}", novision, args.episodes,
                                         sound_split=split)
            if args.env == "far":
                for name, sw in (("w/o pi_N", 0), ("w/o pi_Q", T)):
                    rows[name] = run(f"ablation-{c}-sw{sw}", main_method, extra_eps,
                                     sound_split=split, switch_step=sw)
                # Not an ablation: the bound a perfect pi_N would reach (same pi_Q and f_R).
                om = S.oracle_nav_method(main_method)
                oracle = run(f"ablation-{c}-oracle", om, extra_eps, sound_split=split)
                oracle_rows[(ORACLE_BLOCK, label)] = _rows({om.name: oracle})
                summary.setdefault("oracle_nav", {})[c] = {
                    k: float(np.mean(oracle[k])) for k in
                    ("si_sdr", "si_sdr_passive", "distance_to_target", "start_distance")
                }  # fmt: skip
            abl[label] = _rows(rows)
        abl.update(oracle_rows)  # after every condition's ablation block
        note = "" if novision is not None else " (w/o vision: not trained, see summary.json)"
        report.write_tables(out, f"ablations_{args.env}", abl, title=f"ablations{note}")
        timed("ablations", t0)

    extra = [m for m in methods if m.name in args.extra_methods]
    if "noise" in args.suites:
        t0 = time.perf_counter()
        noise: dict = {m.name: {} for m in extra}
        b = bar(n_batches(extra_eps) * len(extra) * len(args.snrs), "noise")
        for m in extra:
            for snr in args.snrs:
                r = run(f"noise{snr:g}", m, extra_eps, b, sound_split=0, noise_snr_db=float(snr))
                seed_means = np.nanmean(r["si_sdr"], axis=1)
                noise[m.name][float(snr)] = (float(np.nanmean(r["si_sdr"])),
                                             float(np.std(seed_means, ddof=1))
                                             if args.seeds > 1 else 0.0)  # fmt: skip
        b.close()
        plots.plot_noise(out / "noise.png", noise, title="heard sounds, microphone noise")
        summary["noise"] = {m: {str(k): v for k, v in d.items()} for m, d in noise.items()}
        timed("noise", t0)

    if "k3" in args.suites:
        t0 = time.perf_counter()
        k3: dict = {m.name: {} for m in extra}
        for m in extra:
            for c in conds:
                label, split = SOUNDS[c]
                r = run(f"k3-{c}", m, extra_eps, sound_split=split, num_sources=3)
                seed_means = np.nanmean(r["si_sdr"], axis=1)
                k3[m.name][label] = (float(np.nanmean(r["si_sdr"])),
                                     float(np.std(seed_means, ddof=1)) if args.seeds > 1 else 0.0)
        plots.plot_bars(out / "k3.png", k3, title="k = 3 sources (models trained with k = 2)")
        summary["k3"] = k3
        timed("k3", t0)

    if "nav" in args.suites and args.env == "far":
        t0 = time.perf_counter()
        from m2h_jax.agents.policies import Agent

        net = main_method.spec.net
        base = main_method
        nav_methods = [S.Method("Random", Agent("random", net), {}, base.refiner, base.spec),
                       S.Method("Move Forward", Agent("forward", net), {}, base.refiner,
                                base.spec),
                       *[m for m in methods if m.name == "AV Navigator"],
                       dataclasses.replace(S.method_variant(base, switch_step=T),
                                           name="Move2Hear (pi_N)")]
        nav_tables = {}
        for c in conds:
            label, split = SOUNDS[c]
            res = {}
            for m in nav_methods:
                r = run(f"nav-{c}", m, extra_eps, sound_split=split)
                res[m.name] = {"spl": report.spl_terms(r["success"], r["start_distance"],
                                                       r["path_length"]),
                               "success": r["success"]}  # fmt: skip
            nav_tables[label] = report.results_table(res, "Move2Hear (pi_N)", ("spl", "success"))
        report.write_tables(out, "navigation", nav_tables, metrics=("spl", "success"),
                            title="AV navigation with distractors (success: ending on the "
                            "target's node)")  # fmt: skip
        timed("nav", t0)

    if "switch" in args.suites and args.env == "far":
        t0 = time.perf_counter()
        val_banks = jax.device_put(load_env_banks(cfg, "val", progress))
        val_runner = S.Runner(seps, val_banks, runner.n_envs, cfg.policy_eval.seed + 7)
        sweep = {}
        for sw in range(0, T + 1, max(1, T // 5)):
            r = S.cached_run(val_runner, cache, f"switch-val-sw{sw}", main_method, extra_eps,
                             args.seeds, sound_split=0, switch_step=sw)  # fmt: skip
            sm = np.nanmean(r["si_sdr"], axis=1)
            sweep[sw] = (float(np.nanmean(r["si_sdr"])),
                         float(np.std(sm, ddof=1)) if args.seeds > 1 else 0.0)
        plots.plot_switch_time(out / "switch_time.png", sweep, title="far-target, val scenes")
        summary["switch_time"] = {str(k): v for k, v in sweep.items()}
        timed("switch", t0)

    if "media" in args.suites and args.media_episodes:
        t0 = time.perf_counter()
        from m2h_jax.eval.media import EpisodeRecord, save_episode_media

        scenes = jax.device_get(banks.scenes)
        from m2h_jax.bake import scene_room_kinds

        kinds = scene_room_kinds(cfg, args.split)
        for m in methods:
            rec = runner.record(S.method_variant(m.ready(), sound_split=0), args.media_episodes)
            folder = out / "media" / m.name.replace(" ", "_").replace("/", "-")
            for i in range(args.media_episodes):
                save_episode_media(folder, EpisodeRecord(
                    scene=int(rec["scene"][i]), nodes=rec["node"][:, i],
                    headings=rec["heading"][:, i], src_nodes=rec["src_nodes"][i],
                    src_classes=rec["src_classes"][i], si_sdr_per_step=rec["si_sdr_step"][:, i],
                    mix_start=rec["mix_start"][i], mix_end=rec["mix_end"][i],
                    pred_mag=rec["pred_mag"][i], target_mag=rec["target_mag"][i],
                    target_phase=rec["target_phase"][i], views=rec["rgb"][:, i],
                ), scenes, prefix=f"ep{i}", room_kinds=kinds)  # fmt: skip
        timed("media", t0)

    summary["wall_s"]["total"] = round(time.perf_counter() - t_start, 1)
    summary["out"] = str(out)
    from m2h_jax.runlog import atomic_write_json

    atomic_write_json(out / "summary.json", summary)
    print(f"evaluation written to {out} ({summary['wall_s']['total']:.0f} s)")
    return summary


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        _check(args)
        evaluate(args)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

