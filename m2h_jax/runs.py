"""What a run is called and what it is configured from, for every command line alike: the
presets, a task's documented config file, one config resolved from (preset, file, --set), and
the run directories (`runs/separators-<preset>-<hash>`, `runs/<env>-<preset>-<hash>`,
`runs/<learner>-<env>-<preset>-<hash>`).

train, eval and reproduce derive folders only through `separator_run_dir` and
`policy_run_dir`, so a run is found by the flags that made it; `run_config` is the config a
run reads, as its folder records it (m2h_jax.records).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Protocol

from m2h_jax.config import (
    Config,
    config_hash,
    hash_view,
    load_config,
    to_dict,
)

# Presets: config overrides applied below --config and --set.
PRESETS: dict[str, tuple[str, ...]] = {
    # Minutes on a laptop CPU: a tiny world, tiny nets, a few updates. For CI and trying out.
    "smoke": (
        "world.num_scenes.train=2",
        "world.num_scenes.val=1",
        "world.num_scenes.test=1",
        "world.min_footprint=[10, 12]",
        "world.max_footprint=[11, 13]",
        "world.max_rooms=5",
        "sounds.clips_per_class=12",
        "nets.preset=smoke",
        # Plain XLA convolutions (tested equal to the fast matmul form): at these tiny widths
        # they run as fast and compile ~2x faster, which is most of a smoke run's time.
        "nets.impl=plain",
        "nets.refiner_residual=true",
        "pretrain.steps=20",
        "pretrain.near_fraction=0.5",
        "pretrain.batch_size=4",
        "pretrain.chunk=5",
        "pretrain.eval_every=10",
        "pretrain.eval_batches=1",
        "pretrain.ckpt_every=10",
        "pretrain.samples=2",
        "render.width=40",  # E_V's 8/4 -> 4/2 -> 3/1 convs need >= 36 px
        "render.height=40",
        "ppo.num_envs=2",
        "ppo.cycle=2",
        "ppo.updates=4",
        "ppo.eval_every=2",
        "ppo.ckpt_every=2",
        "ppo.far_steps=40",
        "ppo.refiner_epochs=1",
        "ppo.refiner_batch=16",
        "policy_eval.episodes=2",
        "policy_eval.final_episodes=2",
        "policy_eval.switch_step=20",
        "policy_eval.baseline_refiner_updates=1",
    ),
    # The default: the 16/4/8-scene world, half-width separators, a CPU-sized budget.
    "cpu": (
        "nets.preset=cpu",
        # f_R starts as the identity on M~ (see AcousticMemoryRefiner): at this budget a
        # random-init f_R never catches up with f_M's own estimate.
        "nets.refiner_residual=true",
        # Half of each pretraining batch starts on the target (near-target start): with random
        # placements alone f_M scored ~0 dB there while the raw mixture scores ~9 dB.
        # 10000 steps (320k samples), near the val plateau: at 3000 f_M was 1.4 dB below the raw
        # mixture within 1 m of the source; at 10000 it beats the mixture at every distance,
        # +0.9 to +3.8 dB (docs/calibration.md, E8; val SI-SDR -2.05 to -2.39 dB over the last
        # 2000 steps).
        "pretrain.steps=10000",
        "pretrain.batch_size=32",
        "pretrain.near_fraction=0.5",
        "ppo.num_envs=16",
        "ppo.updates=360",
        "ppo.eval_every=36",
        "ppo.ckpt_every=12",
        "ppo.refiner_epochs=1",
        "ppo.refiner_batch=512",
        "policy_eval.episodes=64",
        "policy_eval.final_episodes=128",
        "policy_eval.baseline_refiner_updates=12",
    ),
    # The task and the models of the paper, scaled to a 2-core CPU so that a policy's 1 M env
    # steps train in under 30 min (issue 40; MinAtar and Craftax-Classic do the same for their
    # fields): the cpu preset's world, sounds, rules, PPO coefficients and departures, with
    # quarter-width U-Nets (16-128), encoders 8/16/8 -> 128, GRU 128, 64 x 64 views and 32
    # envs. Each choice with its measured effect: docs/training.md, "Presets".
    "mini": (
        "nets.preset=mini",
        "nets.refiner_residual=true",
        # The encoders' fast convs pick their form by intermediate size too: E_B / E_M's first
        # conv 4x faster (the same function; the other presets keep their recorded numbers).
        "nets.conv_taps=smallest",
        "render.width=64",
        "render.height=64",
        # 15000 steps (480k samples): at 10000 f_M beat the mixture by +0.40 dB within 1 m of
        # the source, under target 4's 0.5; at 15000 by +0.97 dB and by >= +2.45 dB beyond,
        # the other targets unchanged within noise (docs/calibration.md, M0 against M2).
        "pretrain.steps=15000",
        "pretrain.batch_size=32",
        "pretrain.near_fraction=0.5",
        "ppo.num_envs=32",
        "ppo.updates=1566",  # 1,002,240 env steps (20 x 32 per update)
        "ppo.eval_every=174",
        "ppo.ckpt_every=54",
        "ppo.refiner_epochs=1",
        "ppo.refiner_batch=512",
        "policy_eval.episodes=64",
        "policy_eval.final_episodes=128",
        "policy_eval.baseline_refiner_updates=12",
    ),
    # The paper's widths and scale (24/8/15 scenes; the default ~23.7k clips); a GPU-sized budget.
    "paper": (
        "nets.preset=paper",
        "world.num_scenes.train=24",
        "world.num_scenes.val=8",
        "world.num_scenes.test=15",
        "pretrain.steps=40000",
        "ppo.num_envs=64",
        "ppo.updates=29700",  # 38M steps / (20 x 64)
        "ppo.chunk_cycles=5",
        "ppo.eval_every=990",
        "ppo.ckpt_every=330",
        "policy_eval.episodes=128",
        "policy_eval.final_episodes=1024",
        "policy_eval.baseline_refiner_updates=120",
    ),
}


# What each preset is for: the command lines' --preset help.
PRESET_NOTES: dict[str, str] = {
    "smoke": "a tiny world and nets, a few updates (minutes: CI and trying out)",
    "cpu": "the default world, half-width separators, a CPU budget",
    "mini": "the paper's task at quarter width, 1 M env steps per policy on 2 cores",
    "paper": "the paper's widths and scale, a GPU budget",
}


def preset_help() -> str:
    """The presets and what each is for, as one line of a --preset help."""
    return "; ".join(f"{k}: {PRESET_NOTES[k]}" for k in PRESETS)


# Net options the separators f_B, f_M do not read (left out of their run's name and record).
POLICY_NET_KEYS = ("refiner_residual", "conv_taps")


def task_config_path(env: str) -> Path | None:
    """configs/<env>.yaml of a source checkout (the task's documented defaults), if present."""
    path = Path(__file__).resolve().parent.parent / "configs" / f"{env}.yaml"
    return path if path.is_file() else None


def resolve_config(
    preset: str, env: str | None, config: Path | None = None, overrides: list[str] | tuple = ()
) -> Config:
    """The config a command line runs: the preset, then `config` (default with `env`:
    configs/<env>.yaml), then the --set `overrides` (ConfigError on a bad value)."""
    if config is None and env is not None:
        config = task_config_path(env)
    return load_config(config, list(overrides), base_overrides=PRESETS[preset])


def separator_run_dir(cfg: Config, preset: str) -> Path:
    """The separator pretraining run: hashes only what f_B / f_M depend on."""
    # f_R's and the policy encoders' options are not the separators'
    nets = {k: v for k, v in hash_view(cfg.nets).items() if k not in POLICY_NET_KEYS}
    h = config_hash(cfg.world, cfg.render, cfg.acoustics, cfg.sounds, nets, cfg.pretrain)
    return Path("runs") / f"separators-{preset}-{h[:8]}"


class Learner(Protocol):
    """What a run folder reads of the learner it trains (an m2h_jax.rl.learners.Recipe)."""

    def run_name(self, env: str) -> str: ...

    def hash_extra(self, env: str) -> str: ...

    def reads_nav(self, env: str) -> bool: ...


def policy_run_dir(cfg: Config, preset: str, env: str, learner: Learner) -> Path:
    """A policy run (or a heuristic baseline's f_R run) of `learner`: hashes everything it
    reads. The research options of the far learners (the nav section) count only for the runs
    that read them (NavConfig.for_run), so a far run that sets one finds the same near run."""
    nav = cfg.nav.for_run(env, learner.reads_nav(env))
    ppo = hash_view(dataclasses.replace(cfg, nav=nav))["ppo"]
    h = config_hash(
        cfg.world, cfg.render, cfg.acoustics, cfg.sounds, cfg.nets, cfg.pretrain, ppo,
        cfg.policy_eval, extra=learner.hash_extra(env),
    )  # fmt: skip
    return Path("runs") / f"{learner.run_name(env)}-{preset}-{h[:8]}"


def run_config(cfg: Config, env: str | None = None, learner: Learner | None = None) -> dict:
    """The config a run reads, flattened to dotted keys: every section for a policy run of
    `learner` (the nav options it reads, NavConfig.for_run), the separators' sections for a
    pretraining run (`env` None)."""
    if env is None:
        keep = ("world", "render", "acoustics", "sounds", "nets", "pretrain", "soundspaces")
        flat = flatten({k: v for k, v in to_dict(cfg).items() if k in keep})
        for k in POLICY_NET_KEYS:  # f_R and the policy encoders only
            flat.pop(f"nets.{k}", None)
        return flat
    nav = cfg.nav.for_run(env, learner.reads_nav(env))
    return flatten(to_dict(dataclasses.replace(cfg, nav=nav)))


def flatten(d: dict, prefix: str = "") -> dict:
    """A nested config dict as {dotted key: value}."""
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = v
    return out
