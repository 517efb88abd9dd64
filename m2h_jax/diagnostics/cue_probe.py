"""`python -m m2h_jax.diagnostics.cue_probe` (or `m2h_jax.diagnostics.cue_probe`): is the target's
direction in pi_N's audio observation?

pi_N must find a target 4-12 m away from what it hears. This probe asks, with no policy
training at all, whether the direction is there to be heard. It walks far-target episodes with
uniformly random actions (what an untrained pi_N does), and at every step records

* features: per ear, the log power of 16 frequency bands (32 bins each) of f_B's output B~ (what
  E_B sees) and of the binaural mixture; ILD = left minus right;
* labels: the target's azimuth from the heading (Euclidean, counter-clockwise: > 0 is left),
  the geodesic distance to it, and the *relative direction* of the best next step on the
  navigation graph (0 front, 1 left, 2 back, 3 right: the neighbour with the smallest
  geodesic distance, ties to the lower index).

* the *onset share*: the energy of the binaural RIR from the target in 3.75 ms from its
  onset (the direct sound and the reflections right behind it, which carry the direction),
  as a share of the whole RIR's, in dB. A direct-to-reverberant-ratio proxy that says how
  much of what reaches the ears still points at the source.

Linear probes (standardised multinomial logistic regression, fitted on train scenes, scored
on val scenes) then measure, per band of geodesic distance, how well the features predict
left/right of the target and the best relative direction, against the majority class, with
95 % intervals that resample whole val walks (m2h_jax.diagnostics.walks: a walk's steps
are not independent). A linear probe is a lower bound on what a network could extract from
one observation; pi_N's GRU may also integrate over steps, which `delta_features` (the change
since the walk's previous step, per action taken) stands in for in calibrate's second probe.

Writes `cue_probe.{md,json}` and `cue_probe.png` to --out.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax

from m2h_jax.acoustics.bake import acoustics_hash
from m2h_jax.config import add_config_args
from m2h_jax.data import load_env_banks
from m2h_jax.diagnostics import walks
from m2h_jax.diagnostics.tools import add_tool_args, load_task, tool_main, write_outputs
from m2h_jax.env import core
from m2h_jax.env.core import direction_labels
from m2h_jax.env.types import NUM_ACTIONS, Banks, EnvParams, EnvState
from m2h_jax.errors import exit_process
from m2h_jax.nets import NetConfig
from m2h_jax.paths import enable_compile_cache
from m2h_jax.report.plots import finish_axes, new_figure, save_figure
from m2h_jax.rl.pretrain import separate
from m2h_jax.runs import PRESETS

N_BANDS = 16
HIGH_BANDS = slice(8, 16)  # 4-8 kHz at 16 kHz sampling: where the head shadows one ear
ONSET_WINDOW = 60  # samples: 3.75 ms at 16 kHz
ONSET_FLOOR_DB = -20.0  # the onset: the first sample within this of the RIR's peak power
DISTANCE_BINS = ((0.0, 2.0), (2.0, 4.0), (4.0, 6.0), (6.0, 8.0), (8.0, 10.0), (10.0, 99.0))


def band_log_power(mag: chex.Array) -> chex.Array:
    """Linear magnitudes [N, 512, T, 2] -> log mean power per band and ear [N, 16, 2]."""
    n, f, t, c = mag.shape
    chex.assert_equal(f % N_BANDS, 0)
    p = jnp.square(mag).reshape(n, N_BANDS, f // N_BANDS, t, c).mean(axis=(2, 3))
    return jnp.log(p + 1e-8)


def onset_share_db(rir: chex.Array, window: int = ONSET_WINDOW,
                   floor_db: float = ONSET_FLOOR_DB) -> chex.Array:  # fmt: skip
    """Binaural RIR [2, L] -> energy in `window` samples from the onset (the first sample whose
    two-ear power is within `floor_db` of the peak's) over the whole RIR's energy, in dB."""
    p = jnp.sum(jnp.square(rir), axis=0)
    onset = jnp.argmax(p >= p.max() * 10.0 ** (floor_db / 10.0))
    t = jnp.arange(p.shape[0])
    early = jnp.sum(jnp.where((t >= onset) & (t < onset + window), p, 0.0))
    return 10.0 * jnp.log10(jnp.maximum(early, 1e-30) / jnp.maximum(p.sum(), 1e-30))


def target_onset_share_db(state: EnvState, banks: Banks) -> chex.Array:
    """Per env [N]: `onset_share_db` of the target's binaural RIR at the agent's pose."""

    def one(scene, node, heading, src):
        h = core.rir_spectra(banks.acoustics, scene, node, heading, src[:1])[0]  # [2, F]
        return onset_share_db(jnp.fft.irfft(h, n=core.N, axis=-1))

    return jax.vmap(one)(state.scene, state.node, state.heading, state.src_nodes)


def make_collector(net: NetConfig, env: EnvParams, n_envs: int, steps: int):
    """jit: (key, seps, banks) -> per-step features, labels and walk bookkeeping
    (walks.walk_fields) of `n_envs` random-walk far-target episodes, each [steps, n_envs, ...]."""

    def observe(obs, state, seps, banks):
        bin_sep, _, _ = separate(net, seps.params, seps.batch_stats, obs.mix_mag,
                                 obs.target_class, False)  # fmt: skip
        return {"b_sep": band_log_power(bin_sep),
                "mixture": band_log_power(jnp.expm1(obs.mix_mag)),
                "onset_share_db": target_onset_share_db(state, banks),
                **direction_labels(state, banks)}  # fmt: skip

    def collect(key, seps, banks):
        k0, k1 = jax.random.split(key)
        vreset = jax.vmap(core.reset, in_axes=(0, None, None))
        obs, state = vreset(jax.random.split(k0, n_envs), env, banks)

        def body(c, k):
            obs, state = c
            ka, ks = jax.random.split(k)
            action = jax.random.randint(ka, (n_envs,), 0, NUM_ACTIONS)
            rec = {**observe(obs, state, seps, banks), **walks.walk_fields(state, action)}
            obs, state, _, _, _ = jax.vmap(core.step, in_axes=(0, 0, 0, None, None))(
                jax.random.split(ks, n_envs), state, action, env, banks
            )
            return (obs, state), rec

        _, recs = jax.lax.scan(body, (obs, state), jax.random.split(k1, steps))
        return recs

    return jax.jit(collect)


Model = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def fit_logistic(x: np.ndarray, y: np.ndarray, n_classes: int, l2: float = 1e-3,
                 steps: int = 1500) -> Model:  # fmt: skip
    """Standardised multinomial logistic regression by full-batch Adam: (W, b, mean, std)."""
    mean, std = x.mean(0), x.std(0) + 1e-6
    xs = jnp.asarray((x - mean) / std, jnp.float32)
    ys = jnp.asarray(y, jnp.int32)

    def loss(p):
        logits = xs @ p["w"] + p["b"]
        ce = optax.softmax_cross_entropy_with_integer_labels(logits, ys).mean()
        return ce + l2 * jnp.sum(p["w"] ** 2)

    opt = optax.adam(0.05)
    p = {"w": jnp.zeros((x.shape[1], n_classes)), "b": jnp.zeros((n_classes,))}

    @jax.jit
    def train(p):
        def step(c, _):
            p, s = c
            g = jax.grad(loss)(p)
            u, s = opt.update(g, s, p)
            return (optax.apply_updates(p, u), s), None

        return jax.lax.scan(step, (p, opt.init(p)), None, length=steps)[0][0]

    p = train(p)
    return np.asarray(p["w"]), np.asarray(p["b"]), mean, std


def predict(model: Model, x: np.ndarray) -> np.ndarray:
    w, b, mean, std = model
    return np.argmax(((x - mean) / std) @ w + b, axis=1)


def ild(f: np.ndarray) -> np.ndarray:
    return f[..., 0] - f[..., 1]


def with_level(f: np.ndarray) -> np.ndarray:
    return np.concatenate([ild(f), f.mean(-1)], axis=1)


def in_bin(distance: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Steps with geodesic distance in [lo, hi), the target's own node left out."""
    return (distance >= lo) & (distance < hi) & (distance > 0)


# A split's records -> (probe inputs [M, D], the rows [M] of the records they describe).
Features = Callable[[dict], tuple[np.ndarray, np.ndarray]]


def change_features(d: np.ndarray) -> np.ndarray:
    """A change of band log power [M, 16, 2] -> [M, 50]: per ear and band (32), the level per
    ear (mean over bands, 2) and the ILD per band (16)."""
    chex.assert_shape(d, (None, N_BANDS, 2))
    return np.concatenate([d.reshape(len(d), -1), d.mean(1), ild(d)], axis=1)


def delta_features(f: np.ndarray, action: np.ndarray, walk: np.ndarray,
                   t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """What a policy with memory could use. For every step of band log power f [M, 16, 2] whose
    walk has the step before it (`rows`; a walk's first step has none and is left out): the
    frame's own features (with_level, 32), the one-hot of the action taken between the two
    steps (3) and the change since the step before (change_features, 50) in that action's block
    of 3 x 50, zeros in the others. A linear probe then weighs the change per move: a falling
    ILD means the target came to the front after TurnLeft and went behind after TurnRight, so
    one weight for every move would cancel. Returns (x [R, 185], rows [R])."""
    chex.assert_shape(f, (len(walk), N_BANDS, 2))
    chex.assert_equal_shape([action, walk, t])
    prev = walks.predecessors(walk, t)
    rows = np.flatnonzero(prev >= 0)
    move = np.eye(NUM_ACTIONS)[action[prev[rows]]]
    change = change_features(f[rows] - f[prev[rows]])
    gated = (move[:, :, None] * change[:, None, :]).reshape(len(rows), -1)
    return np.concatenate([with_level(f[rows]), move, gated], axis=1), rows


def probe_features(kind: str, key: str = "b_sep") -> Features:
    """The best-direction probe's inputs from records[key]: `frame` (with_level of every step),
    `delta` (delta_features of every step with a predecessor in its walk) or `interaural`
    (with_level and records[key + "_interaural"], the phase and coherence the magnitudes drop:
    m2h_jax.diagnostics.interaural)."""
    if kind == "frame":
        return lambda r: (with_level(r[key]), np.arange(len(r[key])))
    if kind == "delta":
        return lambda r: delta_features(r[key], r["action"], r["walk"], r["t"])
    if kind == "interaural":
        return lambda r: (np.concatenate([with_level(r[key]), r[f"{key}_interaural"]], axis=1),
                          np.arange(len(r[key])))  # fmt: skip
    raise ValueError(f"probe_features: expected 'frame', 'delta' or 'interaural', got {kind!r}")


def direction_rows(train: dict, val: dict, bands, features: Features) -> list[dict]:
    """Per band of the step's geodesic distance: the best-direction probe on `features`, fitted
    on the band's train steps and scored on its val steps, with `chance` (the majority class),
    intervals by resampling val walks (walks.bootstrap_over_walks: `lower_95` of the accuracy,
    `margin_lower_95` of accuracy - chance) and `above_chance` (margin_lower_95 > 0). A band
    with < 10 steps in either split reports `n` and `walks` alone."""
    (xt, rt), (xv, rv) = features(train), features(val)
    rows = []
    for lo, hi in bands:
        mt, m = in_bin(train["distance"][rt], lo, hi), in_bin(val["distance"][rv], lo, hi)
        walk, best = val["walk"][rv][m], val["best_dir"][rv][m]
        row = {"lo": lo, "hi": hi, "n": int(m.sum()), "walks": int(len(np.unique(walk)))}
        if m.sum() >= 10 and mt.sum() >= 10:
            model = fit_logistic(xt[mt], train["best_dir"][rt][mt], 4)
            b = walks.bootstrap_over_walks(predict(model, xv[m]) == best, best, walk, 4)
            row.update(accuracy=b["accuracy"], chance=b["chance"], lower_95=b["lower_95"],
                       margin_lower_95=b["margin_lower_95"],
                       above_chance=bool(b["margin_lower_95"] > 0), interval=walks.INTERVAL)
        rows.append(row)
    return rows


def probe(train: dict, val: dict, bins=DISTANCE_BINS) -> dict:
    """Per distance bin (val steps with distance in [lo, hi), the target's node excluded): the
    correlation of the 4-8 kHz ILD with sin(azimuth), the accuracy of left/right from ILD (one
    probe on all train steps) and of the best relative direction from ILD and level (a probe
    per bin, direction_rows), each with its majority-class rate and the bootstrap-over-walks
    95 % lower bounds of the accuracy and of accuracy - majority; for B~ and for the mixture."""
    out: dict = {"bins": [list(b) for b in bins], "steps_train": int(len(train["distance"])),
                 "steps_val": int(len(val["distance"])), "interval": walks.INTERVAL}  # fmt: skip
    for feat in ("b_sep", "mixture"):
        lr_model = fit_logistic(ild(train[feat]), (train["azimuth"] > 0).astype(int), 2)
        rows = []
        for d in direction_rows(train, val, bins, probe_features("frame", feat)):
            row = {k: d[k] for k in ("lo", "hi", "n", "walks")}
            if "accuracy" in d:
                m = in_bin(val["distance"], d["lo"], d["hi"])
                hv = ild(val[feat][m])[:, HIGH_BANDS].mean(1)
                left = (val["azimuth"][m] > 0).astype(int)
                lr = walks.bootstrap_over_walks(predict(lr_model, ild(val[feat][m])) == left,
                                                left, val["walk"][m], 2)  # fmt: skip
                row.update(
                    corr_ild_sin_az=float(np.corrcoef(hv, np.sin(val["azimuth"][m]))[0, 1]),
                    lr_acc=lr["accuracy"], lr_majority=lr["chance"], lr_lower_95=lr["lower_95"],
                    lr_margin_lower_95=lr["margin_lower_95"], dir_acc=d["accuracy"],
                    dir_majority=d["chance"], dir_lower_95=d["lower_95"],
                    dir_margin_lower_95=d["margin_lower_95"],
                )  # fmt: skip
            rows.append(row)
        out[feat] = rows
    share = []
    for lo, hi in bins:
        m = in_bin(val["distance"], lo, hi)
        row = {"lo": lo, "hi": hi, "n": int(m.sum())}
        if m.any():
            q = np.percentile(val["onset_share_db"][m], [25, 50, 75])
            row.update(q25=float(q[0]), median=float(q[1]), q75=float(q[2]))
        share.append(row)
    out["onset_share_db"] = share
    return out


def to_markdown(res: dict) -> str:
    lines = [
        f"Direction-cue probe, far-target random walks ({res.get('episodes', '?')} episodes x "
        f"{res.get('steps', '?')} steps per split; fitted on train scenes, scored on "
        f"{res.get('split', 'val')} scenes). Lower bounds: 95 %, {res.get('interval', '')} "
        "(val walks resampled with replacement), of accuracy - majority; > 0 is above chance; "
        f"* marks a band of fewer than {walks.MIN_WALKS} walks, whose bound is too narrow.",
        "",
        "| features | geodesic distance | val steps (walks) | corr(ILD 4-8 kHz, sin az) | "
        "left/right acc (majority) | lower bound | best direction acc (majority) | "
        "lower bound |",
        "|:---|:---|---:|---:|---:|---:|---:|---:|",
    ]
    for feat, label in (("b_sep", "B~ (f_B)"), ("mixture", "mixture")):
        for r in res[feat]:
            span = f"{r['lo']:g}-{r['hi']:g} m" if r["hi"] < 99 else f">= {r['lo']:g} m"
            steps = f"{r['n']} ({r['walks']})"
            if "lr_acc" not in r:
                lines.append(f"| {label} | {span} | {steps} | too few | | | | |")
                continue
            few = "*" if r["walks"] < walks.MIN_WALKS else ""
            lines.append(
                f"| {label} | {span} | {steps} | {r['corr_ild_sin_az']:.2f} | "
                f"{r['lr_acc']:.2f} ({r['lr_majority']:.2f}) | "
                f"{r['lr_margin_lower_95']:+.3f}{few} | "
                f"{r['dir_acc']:.2f} ({r['dir_majority']:.2f}) | "
                f"{r['dir_margin_lower_95']:+.3f}{few} |"
            )
    lines += [
        "",
        f"Onset share of the target's binaural RIR ({ONSET_WINDOW / 16:.2f} ms from the onset, "
        "over the whole RIR; dB, val steps):",
        "",
        "| geodesic distance | val steps | median | quartiles |",
        "|:---|---:|---:|---:|",
    ]
    for r in res.get("onset_share_db", []):
        span = f"{r['lo']:g}-{r['hi']:g} m" if r["hi"] < 99 else f">= {r['lo']:g} m"
        if "median" in r:
            lines.append(f"| {span} | {r['n']} | {r['median']:.1f} | "
                         f"{r['q25']:.1f} to {r['q75']:.1f} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def plot(path: Path, res: dict) -> Path:
    def mid(r):
        return (r["lo"] + min(r["hi"], 14.0)) / 2

    fig = new_figure((10.0, 3.8))
    ax = fig.add_subplot(1, 2, 1)
    rows = [r for r in res["b_sep"] if "lr_acc" in r]
    x = [mid(r) for r in rows]
    ax.plot(x, [r["corr_ild_sin_az"] for r in rows], "o-", label="corr(ILD, sin az)")
    ax.plot(x, [r["lr_acc"] - r["lr_majority"] for r in rows], "s-",
            label="left/right acc - majority")  # fmt: skip
    ax.plot(x, [r["dir_acc"] - r["dir_majority"] for r in rows], "^-",
            label="best-direction acc - majority")  # fmt: skip
    ax.plot(x, [r["dir_margin_lower_95"] for r in rows], "v:", color="tab:green",
            label="its 95 % lower bound (by walk)")  # fmt: skip
    ax.axhline(0.0, color="k", lw=0.8)
    finish_axes(ax, "geodesic distance to the target (m)", "cue strength (B~)",
                "direction cue in f_B's output vs distance")  # fmt: skip
    share = [r for r in res.get("onset_share_db", []) if "median" in r]
    if share:
        ax = fig.add_subplot(1, 2, 2)
        x = [mid(r) for r in share]
        ax.fill_between(x, [r["q25"] for r in share], [r["q75"] for r in share], alpha=0.3,
                        label="quartiles")  # fmt: skip
        ax.plot(x, [r["median"] for r in share], "o-", label="median")
        finish_axes(ax, "geodesic distance to the target (m)", "dB",
                    f"target RIR: energy in {ONSET_WINDOW / 16:.2f} ms from the onset / all")
    return save_figure(fig, path)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m m2h_jax.diagnostics.cue_probe",
        description="Far-target direction-cue probe: how well linear probes on f_B's output "
        "(and the mixture) predict where the target is, per geodesic distance. Needs finished "
        "separators (python -m m2h_jax.train --stage pretrain).",
    )
    p.add_argument("--split", choices=["val", "test"], default="val",
                   help="scenes the probes are scored on (they are fitted on train scenes)")
    p.add_argument("--preset", choices=sorted(PRESETS), default="cpu",
                   help="the preset of the separators (as given to train)")
    add_config_args(p, "YAML config (default configs/far.yaml)", "acoustics.min_distance=1.0")
    p.add_argument("--episodes", type=int, default=64, help="random-walk episodes per split")
    p.add_argument("--steps", type=int, default=100, help="steps per episode")
    add_tool_args(p, "runs/cue_probe/far-<acoustics hash>")
    return p


def main(argv: list[str] | None = None) -> int:
    return tool_main(build_parser(), run, ("episodes", "steps"), argv)


def run(args) -> dict:
    t0 = time.perf_counter()
    cfg, seps, net, env = load_task(args, "far")  # the far-target episode rules of training
    collect = make_collector(net, env, args.episodes, args.steps)
    data = {}
    for i, split in enumerate(("train", args.split)):
        banks = jax.device_put(load_env_banks(cfg, split, not args.no_progress))
        recs = jax.device_get(collect(jax.random.PRNGKey(args.seed + i), seps, banks))
        data[split] = {k: np.asarray(v).reshape(-1, *v.shape[2:]) for k, v in recs.items()}
        print(f"{split}: {len(data[split]['distance'])} steps", flush=True)
    res = probe(data["train"], data[args.split])
    res.update(episodes=args.episodes, steps=args.steps, split=args.split,
               min_distance=cfg.acoustics.min_distance,
               wall_s=round(time.perf_counter() - t0, 1))  # fmt: skip
    out = args.out or Path("runs") / "cue_probe" / f"far-{acoustics_hash(cfg)[:8]}"
    write_outputs(out, "cue_probe", to_markdown(res), res, plot)
    return res


if __name__ == "__main__":
    enable_compile_cache()
    exit_process(main())
