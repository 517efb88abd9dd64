"""`python -m m2h_jax.diagnostics.oracle` (or `m2h_jax.diagnostics.oracle`): the listening-pose
oracle of the near-target task.

How much better could an agent hear, at best, from a pose near where the episode starts? For
each near-target episode this scores every heading at the K nodes nearest the start (the
target's node) with no policy at all, and reports how much the best pose within r metres
beats the start pose. Two scores per pose, both at the GT phase, as in the tables:

* the unprocessed mixture (its mean-ear magnitude scaled like M^G), and
* f_M's estimate M~ from the frozen separators f_B, f_M (what f_R and the policy build on).

If the start pose is (nearly) always the best one, no policy can gain by moving and a quality
policy should learn to stay; that is the question RESULTS.md asks of our world. The oracle is
an upper bound for one observation: f_R may still gain from several poses' observations.

Writes `oracle.{md,json}` and `oracle.png` (best score vs radius) to --out.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import chex
import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from m2h_jax import dsp
from m2h_jax.acoustics.bake import acoustics_hash
from m2h_jax.agents.episodes import score_mixture
from m2h_jax.config import add_config_args
from m2h_jax.data import load_env_banks
from m2h_jax.diagnostics.tools import add_tool_args, load_task, tool_main, write_outputs
from m2h_jax.env import core
from m2h_jax.env.types import Banks, EnvParams, describe_sounds, sound_split
from m2h_jax.errors import exit_process
from m2h_jax.nets import NetConfig
from m2h_jax.paths import enable_compile_cache
from m2h_jax.report.plots import finish_axes, new_figure, save_figure
from m2h_jax.rl.pretrain import SeparatorState, separate
from m2h_jax.runs import PRESETS

RADII = (0.0, 1.0, 2.0, 3.0, 4.0)


def nearest_nodes(banks: Banks, scene: chex.Array, start: chex.Array, k: int):
    """The k valid nodes nearest `start` by geodesic distance (start first): (nodes [k],
    distance [k] in m, valid [k]); fewer than k reachable nodes leave invalid slots."""
    geo = banks.scenes.geodesic[scene, start]
    ok = banks.scenes.node_mask[scene] & jnp.isfinite(geo)
    d = jnp.where(ok, geo, jnp.inf)
    order = jnp.argsort(d)[:k]
    return order.astype(jnp.int32), d[order], ok[order]


def pose_scores(
    net: NetConfig, seps: SeparatorState, state, banks: Banks, k: int
) -> dict[str, chex.Array]:
    """SI-SDR of the mixture and of M~ at each of 4 headings of the k nodes nearest the start
    of one episode (`state`: a reset EnvState): `mixture`, `f_M` [k, 4], `distance`, `valid`
    [k]; and `target_alone` [k, 4], the target's own binaural sound with no distractor (what
    the pose does to the target through its reverberation and the head alone)."""
    nodes, dist, valid = nearest_nodes(banks, state.scene, state.node, k)
    node_grid = jnp.repeat(nodes, 4)
    head_grid = jnp.tile(jnp.arange(4, dtype=jnp.int32), k)

    def wave_at(node, heading):
        s = state.replace(node=node, heading=heading)
        per_source = core.binaural_sources(s, banks)  # [k, 2, N]
        return jnp.mean(per_source, axis=0), per_source[0]  # the mixture (paper Eq. 1), target

    waves, alone = jax.vmap(wave_at)(node_grid, head_grid)  # [4k, 2, N] each
    spec = jax.vmap(dsp.stft)(waves)  # [4k, 2, F, T]
    shape = (4 * k, *state.target_mono_mag.shape)
    target = (jnp.broadcast_to(state.target_mono_mag, shape),
              jnp.broadcast_to(state.target_mono_phase, shape))  # fmt: skip
    mix = score_mixture(spec, *target)["si_sdr"]
    mix_log1p = jax.vmap(dsp.to_channels_last)(dsp.log1p_mag(spec))
    cls = jnp.full((4 * k,), state.src_classes[0], jnp.int32)
    _, mono, _ = separate(net, seps.params, seps.batch_stats, mix_log1p, cls, False)
    fm = dsp.separation_metrics(mono, *target, stft_kind="orig")["si_sdr"]
    own = score_mixture(jax.vmap(dsp.stft)(alone), *target)["si_sdr"]
    return {"mixture": mix.reshape(k, 4), "f_M": fm.reshape(k, 4), "distance": dist,
            "valid": valid, "start_heading": state.heading,
            "target_alone": own.reshape(k, 4)}  # fmt: skip


def make_scorer(net: NetConfig, env: EnvParams, k: int):
    """jit: (key [B, 2], seps, banks) -> pose scores of B fresh episodes (see pose_scores)."""

    def one(key, seps, banks):
        _, state, _ = core.reset_with_info(key, env, banks)
        return pose_scores(net, seps, state, banks, k)

    return jax.jit(jax.vmap(one, in_axes=(0, None, None)))


def summarize(r: dict[str, np.ndarray], radii=RADII) -> dict:
    """Means over episodes: the start pose (the episode's own heading: Stand In-Place), and
    the best pose within each radius (r = 0: the four headings on the start node, the Rotate
    oracle); `moved` is the share of episodes whose best pose within r is off the start node."""
    n = r["distance"].shape[0]
    out: dict = {"episodes": int(n)}
    for score in ("mixture", "f_M"):
        s = np.where(r["valid"][:, :, None], r[score], -np.inf)
        start = s[np.arange(n), 0, r["start_heading"]]
        rows = {"start": float(np.mean(start))}
        for rad in radii:
            inside = r["valid"] & (r["distance"] <= rad + 1e-6)
            best = np.where(inside[:, :, None], s, -np.inf).reshape(n, -1)
            arg = np.argmax(best, axis=1) // 4
            rows[f"best_within_{rad:g}m"] = float(np.mean(np.max(best, axis=1)))
            rows[f"moved_within_{rad:g}m"] = float(np.mean(arg != 0))
            rows[f"gain_within_{rad:g}m"] = float(np.mean(np.max(best, axis=1) - start))
        out[score] = rows
    return out


def to_markdown(summary: dict, radii=RADII) -> str:
    lines = [
        f"Listening-pose oracle, near-target, {summary['episodes']} episodes "
        f"({summary.get('split', '?')} scenes, acoustics.min_distance = "
        f"{summary.get('min_distance', '?')} m). SI-SDR in dB at the GT phase.",
        "",
        "| score | start pose | " + " | ".join(f"best ≤ {r:g} m" for r in radii) + " |",
        "|:---|---:|" + "---:|" * len(radii),
    ]
    for score, label in (("mixture", "mixture"), ("f_M", "f_M (M~)")):
        row = summary[score]
        cells = [
            f"{row[f'best_within_{r:g}m']:.2f} (+{row[f'gain_within_{r:g}m']:.2f}, "
            f"{100 * row[f'moved_within_{r:g}m']:.0f} % off start)"
            for r in radii
        ]
        lines.append(f"| {label} | {row['start']:.2f} | " + " | ".join(cells) + " |")
    lines += ["", "Cell: mean best SI-SDR (mean gain over the start pose, share of episodes "
              "whose best pose is off the start node). r = 0 m: the start node's four headings."]
    return "\n".join(lines) + "\n"


def plot(path: Path, summary: dict, radii=RADII) -> Path:
    """Best SI-SDR within each radius (solid) against the start pose (dashed)."""
    fig = new_figure((5.5, 3.8))
    ax = fig.add_subplot()
    for score, label in (("mixture", "mixture"), ("f_M", "f_M (M~)")):
        row = summary[score]
        ys = [row[f"best_within_{r:g}m"] for r in radii]
        line = ax.plot(radii, ys, "o-", label=f"best pose, {label}")[0]
        ax.axhline(row["start"], ls="--", color=line.get_color(), label=f"start pose, {label}")
    finish_axes(ax, "radius around the start (geodesic, m)", "SI-SDR (dB)",
                f"near-target pose oracle, min_distance {summary.get('min_distance', '?')} m")
    return save_figure(fig, path)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m m2h_jax.diagnostics.oracle",
        description="Near-target listening-pose oracle: the best SI-SDR (mixture and f_M) over "
        "every heading of the nodes nearest the start, against the start pose. Needs finished "
        "separators (python -m m2h_jax.train --stage pretrain).",
    )
    p.add_argument("--split", choices=["test", "val"], default="test", help="scenes to use")
    p.add_argument("--sounds", choices=["heard", "unheard"], default="heard",
                   help="heard: train-split clips; unheard: the --split scenes' clips")  # fmt: skip
    p.add_argument("--preset", choices=sorted(PRESETS), default="cpu",
                   help="the preset of the separators (as given to train)")
    add_config_args(p, "YAML config (default configs/near.yaml)",
                    "acoustics.min_distance=1.0")  # fmt: skip
    p.add_argument("--episodes", type=int, default=256, help="near-target episodes to score")
    p.add_argument("--nodes", type=int, default=25,
                   help="nodes nearest the start to score (25 covers about 3 m)")
    p.add_argument("--batch", type=int, default=8, help="episodes per jitted call")
    add_tool_args(p, "runs/oracle/near-<split>-<acoustics hash>",
                  "; give it to score a changed world with the default world's separators")
    return p


def main(argv: list[str] | None = None) -> int:
    return tool_main(build_parser(), run, ("episodes", "nodes", "batch"), argv)


def run(args) -> dict:
    t0 = time.perf_counter()
    cfg, seps, net, env = load_task(args, "near")
    banks = jax.device_put(load_env_banks(cfg, args.split, not args.no_progress))
    # The near-target episode rules exactly as training and evaluation draw them.
    env = env.replace(sound_split=sound_split(args.sounds, args.split))
    scorer = make_scorer(net, env, args.nodes)
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.episodes)
    parts = []
    for i in tqdm(range(0, args.episodes, args.batch), desc="oracle", unit="batch",
                  disable=args.no_progress):  # fmt: skip
        parts.append(jax.device_get(scorer(keys[i : i + args.batch], seps, banks)))
    res = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    summary = summarize(res)
    summary.update(split=args.split, sounds=describe_sounds(args.sounds, args.split),
                   nodes=args.nodes,
                   min_distance=cfg.acoustics.min_distance,
                   wall_s=round(time.perf_counter() - t0, 1))  # fmt: skip
    out = args.out or Path("runs") / "oracle" / f"near-{args.split}-{acoustics_hash(cfg)[:8]}"
    write_outputs(out, "oracle", to_markdown(summary), summary, plot)
    return summary


if __name__ == "__main__":
    enable_compile_cache()
    exit_process(main())
