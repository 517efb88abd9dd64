"""The parts of `python -m m2h_jax.eval` (its `--suites`): what each runs and writes, on one
loaded `Evaluation` (config, banks, separators, methods). The command line (m2h_jax.eval.cli)
parses the flags and calls them in order."""

from __future__ import annotations

import argparse
import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import numpy as np
from tqdm import tqdm

from m2h_jax import dsp
from m2h_jax.agents.policies import heuristic
from m2h_jax.config import ConfigError, load_config
from m2h_jax.data import banks_fingerprint, load_env_banks, scene_room_kinds
from m2h_jax.env.types import SOUNDS, describe_sounds, sound_split
from m2h_jax.eval import suite as S
from m2h_jax.report import breakdowns, plots
from m2h_jax.report import tables as report
from m2h_jax.report.media import EpisodeRecord, save_episode_media
from m2h_jax.report.names import name
from m2h_jax.report.viewer import write_viewer
from m2h_jax.rl.learners import MOVE2HEAR
from m2h_jax.runs import PRESETS, policy_run_dir, task_config_path
from m2h_jax.training.separators import load_separators

SUITES = ("main", "ablations", "noise", "k3", "nav", "switch", "media")
# Table labels of the sound conditions; their clip splits: env.types.sound_split (unheard = the
# clips of the evaluated scenes' own split).
LABELS = {"heard": "Heard", "unheard": "Unheard"}


REFERENCE = "Reference (no separation)"
MIXTURE_ROW = "Mixture at the start pose"
ORACLE_BLOCK = "Bound (privileged, not a baseline)"


def _rows(results: dict, metrics=("si_sdr", "stft_distance")):
    ref = S.MAIN if S.MAIN in results else None
    return report.results_table({m: {k: r[k] for k in metrics} for m, r in results.items()}, ref,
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


def seed_mean_std(si_sdr: np.ndarray, seeds: int) -> tuple[float, float]:
    """(mean over every episode, std across the seed means; 0 with one seed) of a per-episode
    metric [seeds, episodes]: one point of the noise (Fig. 4), k = 3 (Fig. 3b) and T_N figures."""
    seed_means = np.nanmean(si_sdr, axis=1)
    return (float(np.nanmean(si_sdr)), float(np.std(seed_means, ddof=1)) if seeds > 1 else 0.0)


def scenario_pair_tables(results: dict, conds: list[str]) -> dict:
    """Supp. scenario-pair table: final SI-SDR rows per (sound condition, target vs distractor
    pair), from `results[cond][method]` per-episode arrays; a pair that some seed has no
    episode of is left out."""
    pair_tables = {}
    for c in conds:
        scen = S.scenario_of(next(iter(results[c].values()))["src_classes"])
        for pair in ("S vs S", "S vs M", "S vs B", "M vs S", "M vs M", "M vs B"):
            mask = scen == pair
            if not mask.any(axis=1).all():  # every seed needs episodes of the pair
                continue
            sub = {m: {"si_sdr": np.where(mask, r["si_sdr"], np.nan)}
                   for m, r in results[c].items()}  # fmt: skip
            pair_tables[(LABELS[c], pair)] = _rows(sub, ("si_sdr",))
    return pair_tables


@dataclass
class Evaluation:
    """What every part of one `python -m m2h_jax.eval` run shares: the flags, the config, the
    frozen separators f_B / f_M, the train and evaluation banks, the methods (Move2Hear and
    the baselines, each with its own f_R), the runner, the output folder and the summary that
    becomes summary.json."""

    args: argparse.Namespace
    cfg: Any
    seps: Any
    train_banks: Any
    banks: Any
    methods: list
    runner: S.Runner
    out: Path
    flags: str
    summary: dict
    t_start: float
    run_dir: Path | None = None  # the evaluated Move2Hear run (runs/<name>, maybe published)

    @property
    def conds(self) -> list[str]:
        """The sound conditions evaluated (heard, unheard)."""
        return list(SOUNDS) if self.args.sounds == "both" else [self.args.sounds]

    def split_of(self, cond: str) -> int:
        """The clip split of sound condition `cond` on the evaluated scenes."""
        return sound_split(cond, self.args.split)

    @property
    def extra_eps(self) -> int:
        """Episodes per seed of noise / k3 / nav / switch and the far-target pi ablations."""
        return self.args.extra_episodes or self.args.episodes

    @property
    def main_method(self) -> S.Method:
        return next(m for m in self.methods if m.name == S.MAIN)

    @property
    def T(self) -> int:
        """The episode length (steps) of the task."""
        return self.main_method.spec.env.max_steps

    @property
    def progress(self) -> bool:
        return not self.args.no_progress

    def n_batches(self, eps: int) -> int:
        """Jitted batches of one method over every seed for `eps` episodes per seed."""
        return -(-eps // self.runner.n_envs) * self.args.seeds

    def run(self, tag: str, m, episodes: int, progress_bar=None, **variant):
        """Per-episode results of `m` under `variant`, cached in out/cache (resumable)."""
        return S.cached_run(self.runner, self.out / "cache", tag, m, episodes, self.args.seeds,
                            progress_bar, **variant)  # fmt: skip

    def bar(self, total: int, desc: str):
        return tqdm(total=total, desc=desc, unit="batch", disable=not self.progress, leave=False)

    def timed(self, name: str, t0: float) -> None:
        self.summary["wall_s"][name] = round(time.perf_counter() - t0, 1)


def load_evaluation(args) -> Evaluation:
    """The config, separators, banks and methods of `args` (a wrong --run-dir is refused
    before anything loads; a missing run becomes a ConfigError naming how to train it)."""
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
    rule = getattr(args, "far_start_from", "every")
    if rule != "every":  # the episodes' start rule, for every method alike (and its cache)
        for m in methods:
            m.spec = m.spec.with_env(far_start_from=rule)
            m.fingerprint += f"-from-{rule}"
    banks = jax.device_put(load_env_banks(cfg, args.split, progress))
    run_dir = args.run_dir or policy_run_dir(cfg, args.preset, args.env, MOVE2HEAR)
    suffix = "" if rule == "every" else f"-from-{rule}"
    default_out = run_dir / "eval" / f"{args.env}-{args.split}{suffix}"
    out = args.out or default_out
    out.mkdir(parents=True, exist_ok=True)
    runner = S.Runner(seps, banks, min(args.batch, args.episodes), cfg.policy_eval.seed,
                      banks_fingerprint(cfg, args.split))  # fmt: skip
    summary: dict = {"env": args.env, "split": args.split, "preset": args.preset,
                     "far_start_from": rule,
                     "sounds": {c: describe_sounds(c, args.split) for c in SOUNDS},
                     "episodes": args.episodes, "seeds": args.seeds, "skipped": skipped,
                     "methods": [m.name for m in methods],
                     "refiner_source": {m.name: m.refiner_source for m in methods},
                     "budgets": {m.name: {"env_steps": m.env_steps,
                                          "refiner_env_steps": m.refiner_env_steps}
                                 for m in methods},
                     "wall_s": {}}  # fmt: skip
    return Evaluation(args, cfg, seps, train_banks, banks, methods, runner, out, flags, summary,
                      t_start, run_dir)  # fmt: skip


def run_main(ev: Evaluation) -> dict[str, dict]:
    """Every method on the same episodes per sound condition (Tables 1 / 2): condition ->
    method -> per-episode results, also saved as results_<cond>.npz."""
    args, results = ev.args, {}
    t0 = time.perf_counter()
    for cond in ev.conds:
        split = ev.split_of(cond)
        b = ev.bar(ev.n_batches(args.episodes) * len(ev.methods), f"{args.env} {cond}")
        results[cond] = {m.name: ev.run(cond, m, args.episodes, b, sound_split=split)
                         for m in ev.methods}  # fmt: skip
        b.close()
        results[cond] = keep_earlier_rows(ev, cond, results[cond], sound_split=split)
        S.save_results(ev.out / f"results_{cond}.npz", results[cond])
    ev.timed("main", t0)
    return results


def keep_earlier_rows(ev: Evaluation, cond: str, res: dict, **variant) -> dict:
    """`res` with the methods that --methods leaves out this time but an earlier evaluation
    ran on these very episodes (their cached results, said in one line), in table order: a
    table is not rewritten with fewer rows for asking about fewer methods."""
    if not ev.args.methods:
        return res
    kept = S.earlier_results(ev.runner, ev.out / "cache", cond, ev.args.episodes, ev.args.seeds,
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


def write_main_table(ev: Evaluation, results: dict) -> None:
    """Table 1 / 2 (with the no-separation reference block), printed, and the paired tests."""
    args, conds = ev.args, ev.conds
    tables: dict = {LABELS[c]: _rows(results[c]) for c in conds}
    # Reference block: the unprocessed mixture where the episodes start (Stand In-Place
    # never leaves that pose), scored like the separators' output.
    # Its episodes are the ones just run (same seeds and variant): no second run.
    if "Stand In-Place" in results[conds[0]]:
        for c in conds:
            r = results[c]["Stand In-Place"]
            mix = {"si_sdr": r["si_sdr_mixture"], "stft_distance": r["stft_distance_mixture"]}
            tables[(REFERENCE, LABELS[c])] = _rows({MIXTURE_ROW: mix})
            ev.summary.setdefault("mixture_at_start", {})[c] = {
                k: float(np.nanmean(v)) for k, v in mix.items()
            }
    note_dropped_rows(ev.out / f"table_{args.env}.json", tables)
    paths = report.write_tables(ev.out, f"table_{args.env}", tables,
                                title=f"{args.env}-target, {args.split} scenes")  # fmt: skip
    print(Path(paths["md"]).read_text())
    # Beside the paper's unpaired KS test: Move2Hear against each method on the same episodes.
    print(breakdowns.write_paired_tables(ev.out, f"paired_{args.env}",
                                     {LABELS[c]: results[c] for c in conds}, S.MAIN))


def write_main_figures(ev: Evaluation, results: dict) -> None:
    """Per-step SI-SDR (Fig. 3a) and SI-SDR vs inter-source distance (supp.) per condition."""
    for c in ev.conds:
        curves = {m: r["si_sdr_step_curve"] for m, r in results[c].items()}
        plots.plot_step_curves(ev.out / f"steps_{c}.png", curves,
                               title=f"{ev.args.env}-target, {LABELS[c].lower()} sounds")
        dist = {m: (r["min_source_distance"].ravel(), r["si_sdr"].ravel())
                for m, r in results[c].items()}  # fmt: skip
        plots.plot_vs_distance(ev.out / f"distance_{c}.png", dist,
                               title="final SI-SDR vs minimum inter-source distance")


def write_far_distance_tables(ev: Evaluation, results: dict) -> None:
    """Far-target: final SI-SDR and approach by start distance, and where episodes end
    relative to the target and to the nearest distractor."""
    labelled = {LABELS[c]: results[c] for c in ev.conds}
    start_tables = start_distance_tables(labelled, ev.main_method.spec.env.far_start_range)
    report.write_tables(ev.out, "by_start_far", start_tables,
                        metrics=("si_sdr", "approach"),
                        title="final SI-SDR and approach (start minus final geodesic "
                        "distance to the target) by start distance")  # fmt: skip
    breakdowns.write_end_distance_table(ev.out, "by_end_far", labelled)
    breakdowns.write_end_distance_table(ev.out, "by_distractor_far", labelled,
                                    key="distance_to_distractor",
                                    what="the nearest distractor")  # fmt: skip


def main_suite(ev: Evaluation) -> dict[str, dict]:
    """The main tables, paired tests, figures and scenario pairs (and far-target distance
    tables); returns the per-episode results the ablations reuse."""
    results = run_main(ev)
    write_main_table(ev, results)
    write_main_figures(ev, results)
    report.write_tables(ev.out, f"pairs_{ev.args.env}", scenario_pair_tables(results, ev.conds),
                        metrics=("si_sdr",),
                        title="final SI-SDR by scenario pair (target vs distractor)")  # fmt: skip
    if ev.args.env == "far":
        write_far_distance_tables(ev, results)
    return results


def far_ablation_rows(ev: Evaluation, cond: str, rows: dict, oracle_rows: dict) -> None:
    """Far-target Table 3 rows w/o pi_N (T_N = 0) and w/o pi_Q (T_N = T) into `rows`, and the
    privileged shortest-path pi_N bound into `oracle_rows` (and the summary)."""
    label, split = LABELS[cond], ev.split_of(cond)
    for ident, sw in (("no_pi_n", 0), ("no_pi_q", ev.T)):
        rows[name(ident)] = ev.run(f"ablation-{cond}-sw{sw}", ev.main_method, ev.extra_eps,
                            sound_split=split, switch_step=sw)  # fmt: skip
    # Not an ablation: the bound a perfect pi_N would reach (same pi_Q and f_R).
    om = S.oracle_nav_method(ev.main_method)
    oracle = ev.run(f"ablation-{cond}-oracle", om, ev.extra_eps, sound_split=split)
    oracle_rows[(ORACLE_BLOCK, label)] = _rows({om.name: oracle})
    ev.summary.setdefault("oracle_nav", {})[cond] = {
        k: float(np.mean(oracle[k])) for k in
        ("si_sdr", "si_sdr_passive", "distance_to_target", "start_distance")
    }  # fmt: skip


def ablations_suite(ev: Evaluation, results: dict) -> None:
    """Table 3: w/o f_R (f_M alone), w/o vision, and far: w/o pi_N, w/o pi_Q (+ the bound)."""
    args = ev.args
    t0 = time.perf_counter()
    abl: dict = {}
    oracle_rows: dict = {}
    try:
        novision = S.novision_method(ev.cfg, args.preset, args.env, ev.seps, ev.train_banks,
                                     ev.main_method, ev.flags)  # fmt: skip
    except S.MissingRun as e:
        novision = None
        print(f"ablation w/o vision skipped: {e}")
        ev.summary["skipped"].append(f"w/o vision: {e}")
    for c in ev.conds:
        label, split = LABELS[c], ev.split_of(c)
        r = results[c][S.MAIN]
        rows = {S.MAIN: r, "w/o f_R": {"si_sdr": r["si_sdr_passive"],
                                       "stft_distance": r["stft_distance_passive"]}}
        if novision is not None:
            rows["w/o vision"] = ev.run(f"ablation-{c}", novision, args.episodes,
                                        sound_split=split)
            ev.summary["budgets"]["w/o vision"] = {
                "env_steps": novision.env_steps, "refiner_env_steps": novision.refiner_env_steps}
        if args.env == "far":
            far_ablation_rows(ev, c, rows, oracle_rows)
        S.save_results(ev.out / f"ablations_{c}.npz", rows)  # per episode, for tables.json
        abl[label] = _rows(rows)
    abl.update(oracle_rows)  # after every condition's ablation block
    note = "" if novision is not None else " (w/o vision: not trained, see summary.json)"
    report.write_tables(ev.out, f"ablations_{args.env}", abl, title=f"ablations{note}")
    ev.timed("ablations", t0)


def noise_suite(ev: Evaluation, extra: list) -> None:
    """Fig. 4: heard-sound SI-SDR of the `extra` methods under microphone noise per SNR."""
    t0 = time.perf_counter()
    snrs = ev.args.snrs
    noise: dict = {m.name: {} for m in extra}
    b = ev.bar(ev.n_batches(ev.extra_eps) * len(extra) * len(snrs), "noise")
    for m in extra:
        for snr in snrs:
            r = ev.run(f"noise{snr:g}", m, ev.extra_eps, b, sound_split=0,
                       noise_snr_db=float(snr))  # fmt: skip
            noise[m.name][float(snr)] = seed_mean_std(r["si_sdr"], ev.args.seeds)
    b.close()
    plots.plot_noise(ev.out / "noise.png", noise, title="heard sounds, microphone noise")
    ev.summary["noise"] = {m: {str(k): v for k, v in d.items()} for m, d in noise.items()}
    ev.timed("noise", t0)


def k3_suite(ev: Evaluation, extra: list) -> None:
    """Fig. 3b: SI-SDR of the `extra` methods with k = 3 sources (trained with k = 2)."""
    t0 = time.perf_counter()
    k3: dict = {m.name: {} for m in extra}
    for m in extra:
        for c in ev.conds:
            label, split = LABELS[c], ev.split_of(c)
            r = ev.run(f"k3-{c}", m, ev.extra_eps, sound_split=split, num_sources=3)
            k3[m.name][label] = seed_mean_std(r["si_sdr"], ev.args.seeds)
    plots.plot_bars(ev.out / "k3.png", k3, title="k = 3 sources (models trained with k = 2)")
    ev.summary["k3"] = k3
    ev.timed("k3", t0)


def nav_suite(ev: Evaluation) -> None:
    """Far-target supp. navigation table: SPL / SR with distractors of Random, Move Forward,
    the AV Navigator and Move2Hear's pi_N alone (T_N = T)."""
    t0 = time.perf_counter()
    base = ev.main_method
    net = base.spec.net
    trained = {m.id: m for m in ev.methods}
    nav_methods = [*(S.Method(h, heuristic(h, net), {}, base.refiner, base.spec)
                     for h in ("random", "forward")),
                   *[trained[i] for i in ("avnav",) if i in trained],
                   dataclasses.replace(S.method_variant(base, switch_step=ev.T), id="pi_n")]
    nav_tables = {}
    for c in ev.conds:
        label, split = LABELS[c], ev.split_of(c)
        res = {}
        for m in nav_methods:
            r = ev.run(f"nav-{c}", m, ev.extra_eps, sound_split=split)
            res[m.name] = {"spl": report.spl_terms(r["success"], r["start_distance"],
                                                   r["path_length"]),
                           "success": r["success"]}  # fmt: skip
        nav_tables[label] = report.results_table(res, name("pi_n"), ("spl", "success"))
    report.write_tables(ev.out, "navigation", nav_tables, metrics=("spl", "success"),
                        title="AV navigation with distractors (success: ending on the "
                        "target's node)")  # fmt: skip
    ev.timed("nav", t0)


def switch_suite(ev: Evaluation) -> None:
    """Far-target supp. figure: the composite's switch time T_N swept on val scenes."""
    t0 = time.perf_counter()
    T = ev.T
    val_banks = jax.device_put(load_env_banks(ev.cfg, "val", ev.progress))
    val_runner = S.Runner(ev.seps, val_banks, ev.runner.n_envs, ev.cfg.policy_eval.seed + 7,
                          banks_fingerprint(ev.cfg, "val"))  # fmt: skip
    sweep: dict = {c: {} for c in ev.conds}
    for c in ev.conds:
        split = sound_split(c, "val")
        for sw in range(0, T + 1, max(1, T // 5)):
            # heard keeps the cache name it had when the sweep ran on heard sounds alone
            name = f"switch-val-sw{sw}" + ("" if c == "heard" else f"-{c}")
            r = S.cached_run(val_runner, ev.out / "cache", name, ev.main_method, ev.extra_eps,
                             ev.args.seeds, sound_split=split, switch_step=sw)  # fmt: skip
            sweep[c][sw] = seed_mean_std(r["si_sdr"], ev.args.seeds)
    plots.plot_switch_time(ev.out / "switch_time.png",
                           {describe_sounds(c, "val"): sweep[c] for c in ev.conds},
                           title="far-target, switch time swept on val")  # fmt: skip
    ev.summary["switch_time"] = {describe_sounds(c, "val"): {str(k): v for k, v in d.items()}
                                 for c, d in sweep.items()}  # fmt: skip
    ev.timed("switch", t0)


def _heard(mag: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """A magnitude as heard with the GT mono phase (the paper's evaluation; the WAVs)."""
    return dsp.wave_from_magnitude(np.asarray(mag, np.float32), np.asarray(phase))


def media_suite(ev: Evaluation) -> None:
    """WAVs, trajectory PNGs and view GIFs of the first --media-episodes of every method, and
    the page that shows them side by side (media/index.html, m2h_jax.report.viewer)."""
    t0 = time.perf_counter()
    n = ev.args.media_episodes
    scenes = jax.device_get(ev.banks.scenes)
    kinds = scene_room_kinds(ev.cfg, ev.args.split)
    episodes = {}
    for m in sorted(ev.methods, key=lambda m: m.name != S.MAIN):  # Move2Hear's column first
        rec = ev.runner.record(S.method_variant(m.ready(), sound_split=0), n)
        folder = ev.out / "media" / m.name.replace(" ", "_").replace("/", "-")
        episodes[m.name] = []
        for i in range(n):
            r = EpisodeRecord(
                scene=int(rec["scene"][i]), nodes=rec["node"][:, i],
                headings=rec["heading"][:, i], src_nodes=rec["src_nodes"][i],
                src_classes=rec["src_classes"][i], si_sdr_per_step=rec["si_sdr_step"][:, i],
                mix_start=rec["mix_start"][i], mix_end=rec["mix_end"][i],
                pred_wave=_heard(rec["pred_mag"][i], rec["target_phase"][i]),
                target_wave=_heard(rec["target_mag"][i], rec["target_phase"][i]),
                views=rec["rgb"][:, i],
            )  # fmt: skip
            episodes[m.name].append(
                (r, save_episode_media(folder, r, scenes, prefix=f"ep{i}", room_kinds=kinds))
            )
    a = ev.args
    title = f"{a.env}-target episodes, {a.split} scenes, heard sounds ({a.preset} preset)"
    write_viewer(ev.out / "media", episodes, title=title)
    ev.timed("media", t0)
