"""`python -m m2h_jax.diagnostics.policy_probe` (or `m2h_jax.diagnostics.policy_probe`): does a
trained far-target policy act on where the target is?

The cue probe (`diagnostics.cue_probe`) asks whether the direction is in pi_N's input; this asks
whether pi_N uses it. It runs the finished pi_N of a run (or the AV Navigator's policy) on
far-target episodes, samples its actions as training does, and records at every step the
target's side relative to the heading (front / left / back / right: azimuth within 45 degrees
of 0, 90, 180, -90), the geodesic distance, the policy's action probabilities and, where the run
trained one (`ppo.nav_aux_coef`), its auxiliary head's estimate of the target's direction.
Per band of geodesic distance it reports

* `turn_toward` / `turn_away`: with the target to the left or right, the mean probability of
  the turn toward it and of the turn away from it. A policy that ignores the direction has
  them equal; one that homes in puts more on `turn_toward`;
* `forward_front`: the probability of MoveForward with the target in front (against
  `forward_back`, with it behind);
* `gain_per_step`: geodesic metres gained per step (the navigation reward);
* `aux_cos`: the mean cosine between the auxiliary head's direction and the true one (1 is
  perfect, 0 is no better than a guess), where there is a head.

Writes `policy_probe.{md,json,png}` to --out (default: the run's folder, `policy_probe/`).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import chex
import jax
import jax.numpy as jnp
import numpy as np

from m2h_jax.config import ConfigError, add_config_args
from m2h_jax.data import load_env_banks
from m2h_jax.diagnostics.cue_probe import DISTANCE_BINS, in_bin
from m2h_jax.diagnostics.tools import add_tool_args, load_task, tool_main, write_outputs
from m2h_jax.env.core import direction_labels
from m2h_jax.env.types import (
    MOVE_FORWARD,
    SOUNDS,
    TURN_LEFT,
    TURN_RIGHT,
    describe_sounds,
    sound_split,
)
from m2h_jax.errors import exit_process
from m2h_jax.eval import suite
from m2h_jax.paths import enable_compile_cache
from m2h_jax.report.plots import finish_axes, new_figure, save_figure
from m2h_jax.rl import ppo
from m2h_jax.rl.learners import LEARNERS, MOVE2HEAR, LearnerSpec
from m2h_jax.rl.rollout import env_step, policy_apply, policy_apply_aux, reset_carry
from m2h_jax.runs import PRESETS

# The learners whose far-target policy may carry the auxiliary direction head (nav.aux_coef).
PROBED = [n for n, r in LEARNERS.items() if r.far is not None and r.far.supports_aux]


def target_side(azimuth: chex.Array) -> chex.Array:
    """0 front, 1 left, 2 back, 3 right: the quarter (centred on 0, 90, 180, -90 degrees, CCW
    from the heading) that the target's azimuth falls in."""
    q = jnp.floor_divide(jnp.mod(azimuth + jnp.pi / 4, 2 * jnp.pi), jnp.pi / 2)
    return q.astype(jnp.int32) % 4


def make_collector(spec: LearnerSpec, n_envs: int, steps: int):
    """jit: (key, policy params, refiner, seps, banks) -> per-step records [steps, n_envs, ...]
    of the policy acting (sampled actions) on fresh episodes of `spec`."""

    def collect(key, params, refiner, seps, banks):
        k0, k1 = jax.random.split(key)
        carry = reset_carry(k0, spec, seps, refiner, banks, n_envs)

        def body(c, k):
            ka, ke = jax.random.split(k)
            lab = direction_labels(c.env_state, banks)
            inputs = jax.tree.map(lambda x: x[None], spec.learner.inputs(c))
            start = c.episode_start[None]
            if spec.aux_dim:
                h, logits, _, aux = policy_apply_aux(spec.learner, spec.policy_net, params, c.h,
                                                     inputs, start)  # fmt: skip
                aux = aux[0]
            else:
                h, logits, _ = policy_apply(spec.learner, spec.policy_net, params, c.h, inputs,
                                            start)  # fmt: skip
                aux = jnp.full((n_envs, 2), jnp.nan)
            action, _ = ppo.sample_action(ka, logits[0])
            # `gain` in metres, not the learner's reward (the AV Navigator's is scaled)
            new, _, _ = env_step(ke, spec, seps, refiner, banks, c, action)
            rec = {"distance": lab["distance"], "side": target_side(lab["azimuth"]),
                   "azimuth": lab["azimuth"], "probs": jax.nn.softmax(logits[0]),
                   "gain": c.env_state.prev_distance - new.env_state.prev_distance,
                   "aux": aux}  # fmt: skip
            return new.replace(h=h), rec

        _, recs = jax.lax.scan(body, carry, jax.random.split(k1, steps))
        return recs

    return jax.jit(collect)


def summarise(rec: dict, bins=DISTANCE_BINS) -> dict:
    """Per distance band (and over all steps): the statistics of the module docstring."""
    d, side, p = rec["distance"], rec["side"], rec["probs"]
    aux = rec["aux"]
    has_aux = bool(np.isfinite(aux).all())
    aux_cos = (np.cos(np.arctan2(aux[:, 1], aux[:, 0]) - rec["azimuth"]) if has_aux
               else np.full(len(d), np.nan))  # fmt: skip

    def stats(m: np.ndarray) -> dict:
        left, right = m & (side == 1), m & (side == 3)
        lr = int(left.sum() + right.sum())
        toward = (p[left, TURN_LEFT].sum() + p[right, TURN_RIGHT].sum()) / max(lr, 1)
        away = (p[left, TURN_RIGHT].sum() + p[right, TURN_LEFT].sum()) / max(lr, 1)
        front, back = m & (side == 0), m & (side == 2)
        mean = lambda x, k: float(x[k].mean()) if k.any() else float("nan")  # noqa: E731
        return {
            "steps": int(m.sum()),
            "side_steps": [int((m & (side == s)).sum()) for s in range(4)],
            "turn_toward": float(toward) if lr else float("nan"),
            "turn_away": float(away) if lr else float("nan"),
            "forward_front": mean(p[:, MOVE_FORWARD], front),
            "forward_back": mean(p[:, MOVE_FORWARD], back),
            "gain_per_step": mean(rec["gain"], m),
            "aux_cos": mean(aux_cos, m) if has_aux else None,
        }

    rows = [{"lo": lo, "hi": hi, **stats(in_bin(d, lo, hi))} for lo, hi in bins]
    return {"bins": rows, "all": stats(np.ones(len(d), bool)), "aux": has_aux}


def _fmt(v, spec: str = ".3f") -> str:
    return "—" if v is None or (isinstance(v, float) and np.isnan(v)) else format(v, spec)


def to_markdown(res: dict) -> str:
    head = (f"policy probe, {res['run']} ({res.get('sounds', res['split'] + ' scenes')}, "
            f"{res['episodes']} episodes x "
            f"{res['steps']} steps, sampled actions)\n\n")  # fmt: skip
    lines = ["| geodesic distance | steps | turn toward | turn away | forward, target front | "
             "forward, target behind | gain (m / step) | aux cos |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
    for r in [*res["bins"], {**res["all"], "lo": None, "hi": None}]:
        if r["lo"] is None:
            name = "all"
        elif r["hi"] >= 99:
            name = f">= {r['lo']:g} m"
        else:
            name = f"{r['lo']:g}-{r['hi']:g} m"
        lines.append(
            f"| {name} | {r['steps']} | {_fmt(r['turn_toward'])} | {_fmt(r['turn_away'])} | "
            f"{_fmt(r['forward_front'])} | {_fmt(r['forward_back'])} | "
            f"{_fmt(r['gain_per_step'], '+.3f')} | {_fmt(r['aux_cos'])} |"
        )
    return head + "\n".join(lines) + "\n"


def plot(path: Path, res: dict) -> Path:
    rows = [r for r in res["bins"] if r["steps"]]
    x = [(r["lo"] + min(r["hi"], 14.0)) / 2 for r in rows]
    fig = new_figure((10.0, 3.8))
    ax = fig.add_subplot(1, 2, 1)
    for key, style, label in (("turn_toward", "o-", "turn toward the target"),
                              ("turn_away", "x--", "turn away from it"),
                              ("forward_front", "s-", "forward, target in front"),
                              ("forward_back", "v--", "forward, target behind")):  # fmt: skip
        ax.plot(x, [r[key] for r in rows], style, label=label)
    finish_axes(ax, "geodesic distance to the target (m)", "action probability",
                "does the policy act on the target's side?")  # fmt: skip
    ax = fig.add_subplot(1, 2, 2)
    ax.plot(x, [r["gain_per_step"] for r in rows], "o-", label="geodesic gain (m / step)")
    if res["aux"]:
        ax.plot(x, [r["aux_cos"] for r in rows], "s-", label="aux head: cos(error)")
    ax.axhline(0.0, color="k", lw=0.8)
    finish_axes(ax, "geodesic distance to the target (m)", "", Path(res["run"]).name)
    return save_figure(fig, path)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m m2h_jax.diagnostics.policy_probe",
        description="Does a trained far-target policy (pi_N, or the AV Navigator's) turn and "
        "walk toward the target? Action probabilities by the target's side and distance, and "
        "the auxiliary direction head's accuracy where the run has one. Needs the finished "
        "far run that the config names (python -m m2h_jax.train --env far).",
    )
    p.add_argument("--learner", choices=PROBED, default=MOVE2HEAR.name,
                   help="whose far-target policy: Move2Hear's pi_N, its w/o-vision ablation, "
                   "or the AV Navigator")  # fmt: skip
    p.add_argument("--preset", choices=sorted(PRESETS), default="cpu",
                   help="the preset the run was trained with")
    add_config_args(p, "YAML config (default configs/far.yaml)", "ppo.nav_aux_coef=1.0")
    p.add_argument("--run-dir", type=Path, default=None,
                   help="the far run's folder (default: the one the config and preset name)")
    p.add_argument("--split", choices=["val", "test"], default="val", help="scenes")
    p.add_argument("--sounds", choices=list(SOUNDS), default="heard",
                   help="heard: train-split clips; unheard: the --split scenes' own clips "
                   "(rounds 5-6's committed probes ran on unheard)")  # fmt: skip
    p.add_argument("--episodes", type=int, default=64, help="episodes (one batch)")
    add_tool_args(p, "<run dir>/policy_probe")
    return p


def main(argv: list[str] | None = None) -> int:
    return tool_main(build_parser(), run, ("episodes",), argv)


def run(args) -> dict:
    t0 = time.perf_counter()
    cfg, seps, _, _ = load_task(args, "far")
    train_banks = jax.device_put(load_env_banks(cfg, "train", not args.no_progress))
    try:
        state, spec, run_dir = suite.restore_policy(
            cfg, args.preset, "far", LEARNERS[args.learner], seps, train_banks, args.run_dir,
            suite.train_flags(args.config, args.overrides),
        )  # fmt: skip
    except suite.MissingRun as e:
        raise ConfigError(str(e)) from None
    split = sound_split(args.sounds, args.split)
    spec = dataclasses.replace(spec, env=spec.env.replace(sound_split=split))
    banks = jax.device_put(load_env_banks(cfg, args.split, not args.no_progress))
    collect = make_collector(spec, args.episodes, spec.env.max_steps)
    recs = jax.device_get(collect(jax.random.PRNGKey(args.seed), state.policy.params,
                                  state.refiner, seps, banks))  # fmt: skip
    flat = {k: np.asarray(v).reshape(-1, *np.shape(v)[2:]) for k, v in recs.items()}
    res = summarise(flat)
    res.update(run=str(run_dir), learner=args.learner, split=args.split,
               sounds=describe_sounds(args.sounds, args.split),
               episodes=args.episodes, steps=spec.env.max_steps,
               wall_s=round(time.perf_counter() - t0, 1))  # fmt: skip
    write_outputs(args.out or Path(run_dir) / "policy_probe", "policy_probe",
                  to_markdown(res), res, plot)  # fmt: skip
    return res


if __name__ == "__main__":
    enable_compile_cache()
    exit_process(main())
