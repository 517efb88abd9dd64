"""The parts of `python -m m2h_jax.eval` (its `--suites`): what each runs and writes, on one
loaded `Evaluation` (m2h_jax.eval.session: config, banks, separators, methods). The command
line (m2h_jax.eval.cli) parses the flags and calls them in order."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import jax
import numpy as np

from m2h_jax import dsp
from m2h_jax.agents.policies import heuristic
from m2h_jax.data import banks_fingerprint, load_env_banks, scene_room_kinds
from m2h_jax.env.types import describe_sounds, sound_split
from m2h_jax.eval import runner as R
from m2h_jax.eval import suite as S
from m2h_jax.eval.session import Evaluation, keep_earlier_rows, note_dropped_rows
from m2h_jax.files import atomic_write_json
from m2h_jax.report import breakdowns, plots, stats
from m2h_jax.report import tables as report
from m2h_jax.report.breakdowns import (
    results_rows,
    scenario_pair_tables,
    seed_mean_std,
    start_distance_tables,
)
from m2h_jax.report.media import EpisodeRecord, save_episode_media
from m2h_jax.report.names import BLOCKS, SOUND_LABELS, name
from m2h_jax.report.viewer import write_viewer


def run_main(ev: Evaluation) -> dict[str, dict]:
    """Every method on the same episodes per sound condition (Tables 1 / 2): condition ->
    method -> per-episode results, also saved as results_<cond>.npz."""
    opts, results = ev.opts, {}
    t0 = time.perf_counter()
    for cond in ev.conds:
        split = ev.split_of(cond)
        b = ev.bar(ev.n_batches(opts.episodes) * len(ev.methods), f"{opts.env} {cond}")
        results[cond] = {m.name: ev.run(cond, m, opts.episodes, b, sound_split=split)
                         for m in ev.methods}  # fmt: skip
        b.close()
        results[cond] = keep_earlier_rows(ev, cond, results[cond], sound_split=split)
        R.save_results(ev.out / f"results_{cond}.npz", results[cond])
    ev.timed("main", t0)
    return results


def write_main_table(ev: Evaluation, results: dict) -> None:
    """Table 1 / 2 (with the no-separation reference block), printed, and the paired tests."""
    opts, conds = ev.opts, ev.conds
    tables: dict = {SOUND_LABELS[c]: results_rows(results[c]) for c in conds}
    # Reference block: the unprocessed mixture where the episodes start (Stand In-Place
    # never leaves that pose), scored like the separators' output.
    # Its episodes are the ones just run (same seeds and variant): no second run.
    stand = name("stand")
    if stand in results[conds[0]]:
        for c in conds:
            r = results[c][stand]
            mix = {"si_sdr": r["si_sdr_mixture"], "stft_distance": r["stft_distance_mixture"]}
            tables[(BLOCKS["reference"], SOUND_LABELS[c])] = results_rows({name("mixture"): mix})
            ev.summary.setdefault("mixture_at_start", {})[c] = {
                k: float(np.nanmean(v)) for k, v in mix.items()
            }
    note_dropped_rows(ev.out / f"table_{opts.env}.json", tables)
    paths = report.write_tables(ev.out, f"table_{opts.env}", tables,
                                title=f"{opts.env}-target, {opts.split} scenes")  # fmt: skip
    print(Path(paths["md"]).read_text())
    # Beside the paper's unpaired KS test: Move2Hear against each method on the same episodes.
    print(breakdowns.write_paired_tables(ev.out, f"paired_{opts.env}",
                                     {SOUND_LABELS[c]: results[c] for c in conds}, S.MAIN))


def write_main_figures(ev: Evaluation, results: dict) -> None:
    """Per-step SI-SDR (Fig. 3a) and SI-SDR vs inter-source distance (supp.) per condition."""
    for c in ev.conds:
        curves = {m: r["si_sdr_step_curve"] for m, r in results[c].items()}
        plots.plot_step_curves(ev.out / f"steps_{c}.png", curves,
                               title=f"{ev.opts.env}-target, {SOUND_LABELS[c].lower()} sounds")
        dist = {m: (r["min_source_distance"].ravel(), r["si_sdr"].ravel())
                for m, r in results[c].items()}  # fmt: skip
        plots.plot_vs_distance(ev.out / f"distance_{c}.png", dist,
                               title="final SI-SDR vs minimum inter-source distance")


def write_far_distance_tables(ev: Evaluation, results: dict) -> None:
    """Far-target: final SI-SDR and approach by start distance, and where episodes end
    relative to the target and to the nearest distractor."""
    labelled = {SOUND_LABELS[c]: results[c] for c in ev.conds}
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
    report.write_tables(ev.out, f"pairs_{ev.opts.env}", scenario_pair_tables(results, ev.conds),
                        metrics=("si_sdr",),
                        title="final SI-SDR by scenario pair (target vs distractor)")  # fmt: skip
    if ev.opts.env == "far":
        write_far_distance_tables(ev, results)
    return results


def far_ablation_rows(ev: Evaluation, cond: str, rows: dict, oracle_rows: dict) -> None:
    """Far-target Table 3 rows w/o pi_N (T_N = 0) and w/o pi_Q (T_N = T) into `rows`, and the
    privileged shortest-path pi_N bound into `oracle_rows` (and the summary)."""
    label, split = SOUND_LABELS[cond], ev.split_of(cond)
    for ident, sw in (("no_pi_n", 0), ("no_pi_q", ev.T)):
        rows[name(ident)] = ev.run(f"ablation-{cond}-sw{sw}", ev.main_method, ev.extra_eps,
                            sound_split=split, switch_step=sw)  # fmt: skip
    # Not an ablation: the bound a perfect pi_N would reach (same pi_Q and f_R).
    om = S.oracle_nav_method(ev.main_method)
    oracle = ev.run(f"ablation-{cond}-oracle", om, ev.extra_eps, sound_split=split)
    oracle_rows[(BLOCKS["bound"], label)] = results_rows({om.name: oracle})
    ev.summary.setdefault("oracle_nav", {})[cond] = {
        k: float(np.mean(oracle[k])) for k in
        ("si_sdr", "si_sdr_passive", "distance_to_target", "start_distance")
    }  # fmt: skip


def ablations_suite(ev: Evaluation, results: dict) -> None:
    """Table 3: w/o f_R (f_M alone), w/o vision, and far: w/o pi_N, w/o pi_Q (+ the bound)."""
    opts = ev.opts
    t0 = time.perf_counter()
    abl: dict = {}
    oracle_rows: dict = {}
    try:
        novision = S.novision_method(ev.cfg, opts.preset, opts.env, ev.seps, ev.train_banks,
                                     ev.main_method, ev.flags)  # fmt: skip
    except S.MissingRun as e:
        novision = None
        print(f"ablation w/o vision skipped: {e}")
        ev.summary["skipped"].append(f"{name('novision')}: {e}")
    for c in ev.conds:
        label, split = SOUND_LABELS[c], ev.split_of(c)
        r = results[c][S.MAIN]
        rows = {S.MAIN: r, name("no_refiner"): {"si_sdr": r["si_sdr_passive"],
                                                "stft_distance": r["stft_distance_passive"]}}
        if novision is not None:
            rows[novision.name] = ev.run(f"ablation-{c}", novision, opts.episodes,
                                         sound_split=split)
            ev.summary["budgets"][novision.name] = {
                "env_steps": novision.env_steps, "refiner_env_steps": novision.refiner_env_steps}
        if opts.env == "far":
            far_ablation_rows(ev, c, rows, oracle_rows)
        R.save_results(ev.out / f"ablations_{c}.npz", rows)  # per episode, for tables.json
        abl[label] = results_rows(rows)
    abl.update(oracle_rows)  # after every condition's ablation block
    note = "" if novision is not None else " (w/o vision: not trained, see summary.json)"
    report.write_tables(ev.out, f"ablations_{opts.env}", abl, title=f"ablations{note}")
    ev.timed("ablations", t0)


def noise_suite(ev: Evaluation, extra: list) -> None:
    """Fig. 4: heard-sound SI-SDR of the `extra` methods under microphone noise per SNR."""
    t0 = time.perf_counter()
    snrs = ev.opts.snrs
    noise: dict = {m.name: {} for m in extra}
    b = ev.bar(ev.n_batches(ev.extra_eps) * len(extra) * len(snrs), "noise")
    for m in extra:
        for snr in snrs:
            r = ev.run(f"noise{snr:g}", m, ev.extra_eps, b, sound_split=0,
                       noise_snr_db=float(snr))  # fmt: skip
            noise[m.name][float(snr)] = seed_mean_std(r["si_sdr"], ev.opts.seeds)
    b.close()
    plots.plot_noise(ev.out / "noise.png", noise, title="heard sounds, microphone noise")
    ev.summary["noise"] = {m: {str(k): v for k, v in d.items()} for m, d in noise.items()}
    _figure_json(ev, "noise", ev.summary["noise"])
    ev.timed("noise", t0)


def k3_suite(ev: Evaluation, extra: list) -> None:
    """Fig. 3b: SI-SDR of the `extra` methods with k = 3 sources (trained with k = 2)."""
    t0 = time.perf_counter()
    k3: dict = {m.name: {} for m in extra}
    for m in extra:
        for c in ev.conds:
            label, split = SOUND_LABELS[c], ev.split_of(c)
            r = ev.run(f"k3-{c}", m, ev.extra_eps, sound_split=split, num_sources=3)
            k3[m.name][label] = seed_mean_std(r["si_sdr"], ev.opts.seeds)
    plots.plot_bars(ev.out / "k3.png", k3, title="k = 3 sources (models trained with k = 2)")
    ev.summary["k3"] = k3
    _figure_json(ev, "k3", k3)
    ev.timed("k3", t0)


def _figure_json(ev: Evaluation, stem: str, si_sdr: dict) -> None:
    """<stem>.json beside <stem>.png: the figure's numbers (SI-SDR [mean, std] over seeds), kept
    when a later evaluation of other suites into the same folder rewrites summary.json."""
    atomic_write_json(ev.out / f"{stem}.json",
                      {"episodes": ev.extra_eps, "seeds": ev.opts.seeds, "split": ev.opts.split,
                       "si_sdr_mean_std": si_sdr})  # fmt: skip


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
        label, split = SOUND_LABELS[c], ev.split_of(c)
        res = {}
        for m in nav_methods:
            r = ev.run(f"nav-{c}", m, ev.extra_eps, sound_split=split)
            res[m.name] = {"spl": stats.spl_terms(r["success"], r["start_distance"],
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
    val_runner = R.Runner(ev.seps, val_banks, ev.runner.n_envs, ev.cfg.policy_eval.seed + 7,
                          banks_fingerprint(ev.cfg, "val"))  # fmt: skip
    sweep: dict = {c: {} for c in ev.conds}
    for c in ev.conds:
        split = sound_split(c, "val")
        for sw in range(0, T + 1, max(1, T // 5)):
            # heard keeps the cache name it had when the sweep ran on heard sounds alone
            name = f"switch-val-sw{sw}" + ("" if c == "heard" else f"-{c}")
            r = R.cached_run(val_runner, ev.out / "cache", name, ev.main_method, ev.extra_eps,
                             ev.opts.seeds, mirror=ev.mirror, sound_split=split,
                             switch_step=sw)  # fmt: skip
            sweep[c][sw] = seed_mean_std(r["si_sdr"], ev.opts.seeds)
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
    n = ev.opts.media_episodes
    scenes = jax.device_get(ev.banks.scenes)
    kinds = scene_room_kinds(ev.cfg, ev.opts.split)
    episodes = {}
    for m in sorted(ev.methods, key=lambda m: m.id != "move2hear"):  # Move2Hear's column first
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
    o = ev.opts
    title = f"{o.env}-target episodes, {o.split} scenes, heard sounds ({o.preset} preset)"
    write_viewer(ev.out / "media", episodes, title=title)
    ev.timed("media", t0)
