"""`python -m m2h_jax.diagnostics.calibrate`: does the world let moving help? Statistics of a world
config and its separators, measured against the paper's passive baselines (val split, heard
sounds, fixed episodes), with f_B and f_M alone: no policy and no f_R is trained.

The paper's premise is that where the agent listens matters. Its passive baselines show how
much it matters in SoundSpaces/Matterport3D (Table 1, heard: near-target Stand In-Place 3.49 dB
and DoA / Random / Proximity Prior +0.14 / +0.19 / +0.25 dB over it; far-target Stand In-Place
0.74 dB). Those orderings are mostly properties of the world and the separators, so they are
what a world is calibrated against. Every score is f_M's estimate M~ (or the raw mixture) at
one pose, SI-SDR at the GT phase as in the tables:

* `oracle_gain_2m_db`: the best pose (node and heading) within 2 m geodesic of the near-target
  start minus the start pose, for f_M, for the mixture, and cross-validated for both (the pose
  chosen with one draw of the episode's clips, scored with another draw of the same classes),
  so that a noisier score cannot raise the gain; and, cross-validated, the target's own
  binaural sound without the distractor (`target_alone_cross_validated`): the share of the
  mixture's gain that its reverberation and the head give, the rest being the distractor's;
* `moving_minus_stand_db`: DoA, Random and Proximity Prior minus Stand In-Place, near-target,
  f_M at the last step (T = 20), every agent on the same episodes;
* `near_stand_db`, `far_stand_db` and `near_minus_far_stand_db`, and the three again on
  unheard sounds (`unheard`: the val clips, the same episodes otherwise), the sound condition
  training's val curves report beside heard;
* `far_cue_accuracy_by_distance`: the best-neighbour probe of m2h_jax.diagnostics.
  cue_probe (linear, on one frame of f_B's output; fitted on train scenes, scored on val) per
  band of the current geodesic distance to the target, against the majority class (`chance`);
  `above_chance`: the 95 % lower bound of accuracy - chance, resampling val walks, is > 0;
* `far_cue_delta_accuracy_by_distance`: the same, given the change since the walk's previous
  step per action taken (cue_probe.delta_features), what pi_N's memory could use; reported only;
* `far_cue_accuracy_by_features`: the one-frame probe on the mixture's band magnitudes
  (`mixture`, what E_B's input holds), on them with the interaural phase and coherence they
  drop (`mixture_interaural`, m2h_jax.diagnostics.interaural), and on the target alone's
  (`target_alone`, `target_alone_interaural`: no distractor, what the world leaves of the
  direction); reported only: it tells a cue lost in the world from one lost in the
  observation;
* `separator_minus_mixture_db_by_band`: f_M minus the raw mixture, per band of the unclamped
  3-D distance from the target source to the ears' centre, on random-walk poses of near- and
  far-target episodes.

Prints one JSON line (also written to --out, default docs/results/calibration_val.json, with a
figure beside it) that names the world and acoustics hashes and the separator run measured,
and says for each of issue 26's targets whether it is met.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from m2h_jax.acoustics.bake import acoustics_hash
from m2h_jax.config import ConfigError, add_config_args
from m2h_jax.data import load_env_banks
from m2h_jax.diagnostics import cue_probe, walks
from m2h_jax.diagnostics.collectors import (
    make_agent_runner,
    make_oracle_scorer,
    make_walk_collector,
    source_table,
)
from m2h_jax.env import core
from m2h_jax.env.types import EnvParams, describe_sounds, sound_split
from m2h_jax.errors import exit_process, guard
from m2h_jax.files import atomic_write_json
from m2h_jax.nets import NetConfig
from m2h_jax.paths import enable_compile_cache
from m2h_jax.report.plots import finish_axes, new_figure, save_figure
from m2h_jax.rl.learners import spec_from_config
from m2h_jax.rl.pretrain import SeparatorState
from m2h_jax.runs import PRESETS, resolve_config, separator_run_dir
from m2h_jax.training.separators import ensure_separators, load_separators
from m2h_jax.world.scene import world_hash

ORACLE_RADIUS = 2.0  # m geodesic around the near-target start
MOVERS = ("doa", "random", "proximity")
CUE_BANDS = ((4.0, 6.0), (6.0, 8.0), (8.0, 10.0), (10.0, 12.0))
CUE_MIN_SAMPLES = 200  # val steps in a band
CUE_MIN_WALKS = walks.MIN_WALKS  # val walks in a band (20: fewer make too narrow a bootstrap)
DISTANCE_BANDS = ((0.0, 1.0), (1.0, 2.0), (2.0, 4.0), (4.0, 8.0), (8.0, 12.0))
DEFAULT_OUT = Path("docs/results/calibration_val.json")

# Issue 26's targets on val (the paper's heard Table 1 in brackets).
TARGETS = {
    "oracle_gain_2m_db (cross-validated f_M)": ">= 1.0 dB",
    "near_minus_far_stand_db": "<= 5.5 dB (twice the paper's 3.49 - 0.74 = 2.75)",
    "far_stand_db": ">= -0.5 dB (paper 0.74)",
    "far_cue_above_chance": "every band 4-12 m",
    "separator_minus_mixture_db": ">= 0.5 dB in every band",
}
DELTA_ENTRY = "far_cue_delta_above_chance (reported)"  # shown beside its target, not judged


# --------------------------------------------------------------------------------------------
# Statistics (numpy; tested against hand computations)
# --------------------------------------------------------------------------------------------


def best_pose(scores: np.ndarray, distance: np.ndarray, valid: np.ndarray,
              radius: float) -> np.ndarray:  # fmt: skip
    """Per episode, the flat index (node * 4 + heading) of the best-scoring pose among the
    valid nodes within `radius` m: scores [E, K, 4], distance and valid [E, K]."""
    inside = valid & (distance <= radius + 1e-6)
    s = np.where(inside[:, :, None], scores, -np.inf).reshape(len(scores), -1)
    return np.argmax(s, axis=1)


def oracle_gain(choose: np.ndarray, score: np.ndarray, distance: np.ndarray, valid: np.ndarray,
                start_heading: np.ndarray, radius: float = ORACLE_RADIUS) -> float:  # fmt: skip
    """Mean over episodes of `score` at the pose that is best by `choose` within `radius` of
    the start (node 0 of each row: the nearest node is the start itself) minus `score` at the
    start pose. With choose = score it is the oracle's gain (>= 0); with choose from another
    draw of the clips it is cross-validated (can be < 0)."""
    e = len(score)
    pick = best_pose(choose, distance, valid, radius)
    flat = score.reshape(e, -1)
    return float(np.mean(flat[np.arange(e), pick] - score[np.arange(e), 0, start_heading]))


def by_band(distance: np.ndarray, values: np.ndarray, bands) -> list[dict]:
    """Mean and count of `values` per band [lo, hi) of `distance` (all 1-D, same length)."""
    rows = []
    for lo, hi in bands:
        m = (distance >= lo) & (distance < hi)
        rows.append({"lo": lo, "hi": hi, "n": int(m.sum()),
                     "mean_db": float(np.mean(values[m])) if m.any() else None})  # fmt: skip
    return rows


def cue_accuracy(train: dict, val: dict, kind: str = "frame", bands=CUE_BANDS,
                 key: str = "b_sep") -> list[dict]:  # fmt: skip
    """The best-neighbour probe on f_B's output (cue_probe.direction_rows; `kind` "frame" or
    "delta", cue_probe.probe_features) per band: accuracy, `chance` (the majority-class rate
    of the band's val steps), bootstrap-over-walks lower bounds and `enough` steps and walks."""
    rows = cue_probe.direction_rows(train, val, bands, cue_probe.probe_features(kind, key))
    for r in rows:
        if "accuracy" in r:
            r["enough"] = r["n"] >= CUE_MIN_SAMPLES and r["walks"] >= CUE_MIN_WALKS
    return rows


# --------------------------------------------------------------------------------------------
# The measurement
# --------------------------------------------------------------------------------------------


def _oracle_part(net: NetConfig, seps: SeparatorState, near: EnvParams, banks, base,
                 args) -> tuple[dict, int]:  # fmt: skip
    """1. The near-target listening-pose oracle, with a second clip draw for cross-validation:
    (its gains, episodes scored)."""
    scorer = make_oracle_scorer(net, near)
    keys = jax.random.split(jax.random.fold_in(base, 1), args.episodes)
    parts = [jax.device_get(scorer(keys[i : i + args.batch], seps, banks["val"]))
             for i in range(0, args.episodes, args.batch)]  # fmt: skip
    r = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    covered = bool(np.all(~r["valid"][:, -1] | (r["distance"][:, -1] > ORACLE_RADIUS)))

    def gain(choose: str, score: str) -> float:
        return oracle_gain(r[choose], r[score], r["distance"], r["valid"], r["start_heading"])

    both = lambda a, b: 0.5 * (gain(a, b) + gain(b, a))  # noqa: E731
    return {"mixture": gain("mixture", "mixture"), "f_M": gain("f_M", "f_M"),
            # the pose chosen on one draw of the clips, scored on the other; both directions
            "f_M_cross_validated": both("f_M", "f_M_b"),
            "mixture_cross_validated": both("mixture", "mixture_b"),
            # The mixture's gain split: the target alone (its reverberation and the head; no
            # distractor) and what is left, the distractor's share.
            "target_alone_cross_validated": both("target_alone", "target_alone_b"),
            "nodes_within_2m_all_scored": covered}, int(len(r["distance"]))  # fmt: skip


def _walk_part(cfg, net: NetConfig, seps: SeparatorState, near: EnvParams, far: EnvParams,
               banks, base, args, progress: bool) -> tuple[dict, list, dict]:  # fmt: skip
    """3. Random walks: the far cue probes (fitted on train, scored on val) and f_M vs the
    mixture by distance band: ({"frame", "delta", "by_features"} cue rows, bands, walk
    steps)."""
    ear = cfg.acoustics.ear_height
    walk_far = make_walk_collector(net, far, args.walk_episodes, far.max_steps, ear)
    walk_near = make_walk_collector(net, near, 2 * args.walk_episodes, near.max_steps, ear)
    src = {s: jnp.asarray(source_table(cfg, s, banks[s].scenes.node_xy.shape[1], progress))
           for s in banks}  # fmt: skip
    flat = lambda recs: {k: np.asarray(v).reshape(-1, *v.shape[2:]) for k, v in recs.items()}
    far_train = flat(jax.device_get(walk_far(jax.random.fold_in(base, 4), seps, banks["train"],
                                             src["train"])))  # fmt: skip
    far_val = flat(jax.device_get(walk_far(jax.random.fold_in(base, 5), seps, banks["val"],
                                           src["val"])))  # fmt: skip
    near_val = flat(jax.device_get(walk_near(jax.random.fold_in(base, 6), seps, banks["val"],
                                             src["val"])))  # fmt: skip
    cues = {"frame": cue_accuracy(far_train, far_val),
            "delta": cue_accuracy(far_train, far_val, "delta")}
    # Where is the direction lost? One frame of the mixture's magnitudes (what E_B's input
    # holds), with the interaural phase and coherence they drop, and the same for the target
    # alone (no distractor: what the world leaves of the direction at all).
    cues["by_features"] = {f"{key}{'_interaural' if kind == 'interaural' else ''}":
                           cue_accuracy(far_train, far_val, kind, key=key)
                           for key in ("mixture", "target_alone")
                           for kind in ("frame", "interaural")}  # fmt: skip
    pooled = {k: np.concatenate([far_val[k], near_val[k]]) for k in
              ("distance_3d", "f_M_db", "mixture_db", "target_alone_db")}  # fmt: skip
    bands = by_band(pooled["distance_3d"], pooled["f_M_db"] - pooled["mixture_db"],
                    DISTANCE_BANDS)  # fmt: skip
    for key, column in (("mixture_db", "mixture_db"), ("target_alone_db", "target_alone_db")):
        for row, band in zip(bands, by_band(pooled["distance_3d"], pooled[key],
                                            DISTANCE_BANDS)):  # fmt: skip
            row[column] = band["mean_db"]
    steps = {"far_train": len(far_train["distance"]), "far_val": len(far_val["distance"]),
             "near_val": len(near_val["distance"])}  # fmt: skip
    return cues, bands, steps


def measure(cfg, net: NetConfig, seps: SeparatorState, args, progress: bool) -> dict:
    """All statistics of the module docstring, on val scenes and heard (train-split) clips."""
    near = spec_from_config(cfg, "near", net).env.replace(sound_split=0)
    far = spec_from_config(cfg, "far", net).env.replace(sound_split=0)
    banks = {s: jax.device_put(load_env_banks(cfg, s, progress)) for s in ("train", "val")}
    base = jax.random.PRNGKey(args.seed)
    bar = tqdm(total=5, desc="calibrate", unit="part", disable=not progress, file=sys.stderr)
    o, oracle_episodes = _oracle_part(net, seps, near, banks, base, args)
    bar.update()

    # 2. Heuristic agents on the same near-target episodes; Stand In-Place far-target.
    def agents(env, kinds, fold, sounds="heard"):
        run = make_agent_runner(net, env, kinds, args.batch_agents)
        b = core.clips_of(banks["val"], sound_split(sounds, "val"))
        n = -(-args.episodes // args.batch_agents)
        outs = [jax.device_get(run(jax.random.fold_in(jax.random.fold_in(base, fold), i), seps,
                                   b)) for i in range(n)]  # fmt: skip
        return {k: np.concatenate([o[k] for o in outs]) for k in kinds}

    near_scores = agents(near, ("stand", *MOVERS), 2)
    bar.update()
    far_scores = agents(far, ("stand",), 3)
    # Stand In-Place again on unheard sounds (the val clips), the same episodes otherwise: what
    # training's val curves and final tables report beside heard (env.types.sound_split).
    unheard = {t: agents(env, ("stand",), fold, "unheard")["stand"]
               for t, env, fold in (("near", near, 2), ("far", far, 3))}  # fmt: skip
    bar.update()
    cues, bands, steps = _walk_part(cfg, net, seps, near, far, banks, base, args, progress)
    bar.update(2)
    bar.close()
    stand_near = float(np.mean(near_scores["stand"]))
    stand_far = float(np.mean(far_scores["stand"]))
    return {
        "oracle_gain_2m_db": o,
        "moving_minus_stand_db": {k: float(np.mean(near_scores[k] - near_scores["stand"]))
                                  for k in MOVERS},  # fmt: skip
        "near_stand_db": stand_near,
        "far_stand_db": stand_far,
        "near_minus_far_stand_db": stand_near - stand_far,
        "unheard": {"sounds": describe_sounds("unheard", "val"),
                    "near_stand_db": float(np.mean(unheard["near"])),
                    "far_stand_db": float(np.mean(unheard["far"])),
                    "near_minus_far_stand_db": float(np.mean(unheard["near"])
                                                     - np.mean(unheard["far"]))},
        "far_cue_accuracy_by_distance": cues["frame"],
        "far_cue_delta_accuracy_by_distance": cues["delta"],
        "far_cue_accuracy_by_features": cues["by_features"],
        "separator_minus_mixture_db_by_band": bands,
        "episodes": {"near": len(near_scores["stand"]), "far": len(far_scores["stand"]),
                     "oracle": oracle_episodes, "walk_steps": steps},
    }


def check_targets(s: dict) -> dict:
    """Issue 26's targets: {name: {"value", "target", "met"}}, and the delta probe's bands
    above chance reported beside them (`DELTA_ENTRY`, "met": None)."""
    cue = s["far_cue_accuracy_by_distance"]
    bands = s["separator_minus_mixture_db_by_band"]
    worst_band = min((b["mean_db"] for b in bands if b["mean_db"] is not None), default=None)
    values = {
        "oracle_gain_2m_db (cross-validated f_M)": s["oracle_gain_2m_db"]["f_M_cross_validated"],
        "near_minus_far_stand_db": s["near_minus_far_stand_db"],
        "far_stand_db": s["far_stand_db"],
        "far_cue_above_chance": [bool(b.get("above_chance", False)) for b in cue],
        "separator_minus_mixture_db": worst_band,
    }
    met = {
        "oracle_gain_2m_db (cross-validated f_M)": values[
            "oracle_gain_2m_db (cross-validated f_M)"] >= 1.0,
        "near_minus_far_stand_db": values["near_minus_far_stand_db"] <= 5.5,
        "far_stand_db": values["far_stand_db"] >= -0.5,
        "far_cue_above_chance": all(values["far_cue_above_chance"])
        and all(b.get("enough", False) for b in cue),
        "separator_minus_mixture_db": worst_band is not None and worst_band >= 0.5
        and all(b["mean_db"] is not None for b in bands),
    }
    delta = [bool(b.get("above_chance", False)) for b in s["far_cue_delta_accuracy_by_distance"]]
    return {**{k: {"value": values[k], "target": TARGETS[k], "met": bool(met[k])} for k in TARGETS},
            DELTA_ENTRY: {"value": delta, "target": "none: reported", "met": None}}  # fmt: skip


def plot(path: Path, s: dict) -> Path:
    """f_M minus the mixture per distance band, and both far cue probes against chance."""
    fig = new_figure((10.0, 3.8))
    ax = fig.add_subplot(1, 2, 1)
    rows = [b for b in s["separator_minus_mixture_db_by_band"] if b["mean_db"] is not None]
    labels = [f"{b['lo']:g}-{b['hi']:g}" for b in rows]
    ax.bar(labels, [b["mean_db"] for b in rows], color="tab:blue")
    ax.axhline(0.5, color="k", ls="--", lw=0.8, label="target +0.5 dB")
    ax.axhline(0.0, color="k", lw=0.8)
    finish_axes(ax, "3-D source-ear distance (m)", "f_M minus mixture (dB)",
                "separator gain over the raw mixture")  # fmt: skip
    ax = fig.add_subplot(1, 2, 2)
    for key, name, color in (("far_cue_accuracy_by_distance", "one frame", "tab:blue"),
                             ("far_cue_delta_accuracy_by_distance", "with change", "tab:red")):
        cue = [b for b in s[key] if "accuracy" in b]
        x = [f"{b['lo']:g}-{b['hi']:g}" for b in cue]
        ax.plot(x, [b["accuracy"] for b in cue], "o-", color=color, label=f"{name}: accuracy")
        ax.plot(x, [b["lower_95"] for b in cue], "v--", color=color, label="its 95 % lower bound")
        ax.plot(x, [b["chance"] for b in cue], "s:", color=color, alpha=0.6, label="its chance")
    finish_axes(ax, "geodesic distance to the target (m)", "best-direction accuracy",
                "far-target direction cue (f_B output; bounds by walk)")  # fmt: skip
    return save_figure(fig, path)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m m2h_jax.diagnostics.calibrate",
        description="Calibration statistics of a world and its separators on val scenes with "
        "heard sounds (issue 26): the near-target pose oracle, the passive baselines' "
        "ordering, near vs far Stand In-Place, the far direction cue by distance and f_M "
        "against the raw mixture by distance. Bakes and pretrains what it needs on first use. "
        "Prints one JSON line.",
    )
    p.add_argument("--preset", choices=sorted(PRESETS), default="cpu",
                   help="the preset of the world and separators (as given to train)")
    add_config_args(p, "YAML config over the preset (default: built-in defaults)",
                    "acoustics.min_distance=1.0")  # fmt: skip
    p.add_argument("--separators", type=Path, default=None,
                   help="a finished separator run folder (default: the one this config names, "
                   "pretrained first if missing)")  # fmt: skip
    p.add_argument("--episodes", type=int, default=256,
                   help="near- and far-target episodes per statistic (fixed by --seed)")
    p.add_argument("--walk-episodes", type=int, default=64,
                   help="far-target random walks per split (near-target: twice as many)")
    p.add_argument("--batch", type=int, default=8, help="oracle episodes per jitted call")
    p.add_argument("--batch-agents", type=int, default=32,
                   help="episodes per jitted call of the baseline agents")
    p.add_argument("--seed", type=int, default=0, help="episode seed")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT,
                   help=f"JSON file to write (default {DEFAULT_OUT}; a PNG goes beside it)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def run(args) -> dict:
    for name in ("episodes", "walk_episodes", "batch", "batch_agents"):
        if getattr(args, name) < 1:
            raise ConfigError(f"--{name.replace('_', '-')}: must be >= 1, got "
                              f"{getattr(args, name)}")  # fmt: skip
    t0 = time.perf_counter()
    progress = not args.no_progress
    cfg = resolve_config(args.preset, None, args.config, args.overrides)
    if cfg.soundspaces.root:
        raise ConfigError("soundspaces.root: calibration measures a baked world; unset it")
    if args.separators is not None:
        seps, sep_dir = load_separators(cfg, args.preset, args.separators), args.separators
    else:
        seps, sep_dir = ensure_separators(cfg, args.preset, progress), separator_run_dir(
            cfg, args.preset)
    s = measure(cfg, cfg.nets, seps, args, progress)
    s["targets"] = check_targets(s)
    s.update(
        split="val", sounds="heard", sounds_described=describe_sounds("heard", "val"),
        preset=args.preset, overrides=list(args.overrides),
        world_hash=world_hash(cfg), acoustics_hash=acoustics_hash(cfg),
        separators={"run": str(sep_dir), "step": int(seps.step)},
        seed=args.seed, wall_s=round(time.perf_counter() - t0, 1),
    )  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(args.out, s)
    plot(args.out.with_suffix(".png"), s)
    return s


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def calibrate() -> int:
        with contextlib.redirect_stdout(sys.stderr):  # stdout holds the JSON line alone
            s = run(args)
        print(json.dumps(s, separators=(",", ":")))
        return 0

    return guard(calibrate)


if __name__ == "__main__":
    enable_compile_cache()
    exit_process(main())
