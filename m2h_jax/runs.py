"""What a run is called and what it is configured from, for every command line alike: the
presets, a task's documented config file, one config resolved from (preset, file, --set), and
the run directories (`runs/separators-<preset>-<hash>`, `runs/<env>-<preset>-<hash>`,
`runs/<learner>-<env>-<preset>-<hash>`).

train, eval and reproduce derive folders only through `separator_run_dir` and
`policy_run_dir`, so a run is found by the flags that made it.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from m2h_jax.config import Config, config_hash, hash_view, load_config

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
        "pretrain.steps=3000",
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
    # The paper's widths and scale (24/8/15 scenes, ~23.7k clips); a GPU-sized budget.
    "paper": (
        "nets.preset=paper",
        "world.num_scenes.train=24",
        "world.num_scenes.val=8",
        "world.num_scenes.test=15",
        "sounds.clips_per_class=1973",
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
    nets = {k: v for k, v in hash_view(cfg.nets).items() if k != "refiner_residual"}  # not f_R
    h = config_hash(cfg.world, cfg.render, cfg.acoustics, cfg.sounds, nets, cfg.pretrain)
    return Path("runs") / f"separators-{preset}-{h[:8]}"


def policy_run_dir(cfg: Config, preset: str, env: str, learner: str = "move2hear") -> Path:
    """A policy run: hashes everything it reads. The research options of the far learners
    (the nav section) count only for the runs that read them (NavConfig.for_run), so a far run
    that sets one finds the same near run."""
    ppo = hash_view(dataclasses.replace(cfg, nav=cfg.nav.for_run(env, learner)))["ppo"]
    h = config_hash(
        cfg.world, cfg.render, cfg.acoustics, cfg.sounds, cfg.nets, cfg.pretrain, ppo,
        cfg.policy_eval, extra=env if learner == "move2hear" else f"{env}/{learner}",
    )  # fmt: skip
    name = env if learner == "move2hear" else f"{learner}-{env}"
    return Path("runs") / f"{name}-{preset}-{h[:8]}"
