"""Training entry point: `python -m m2h_jax.train --env near|far [--preset cpu] ...` and
`python -m m2h_jax.train --stage pretrain`.

`--env near` trains the quality policy pi_Q (near-target episodes, quality reward) with its
acoustic memory refiner f_R (cyclic PPO / refiner training, m2h_jax.rl.move2hear); `--env far`
trains the navigation policy pi_N on far-target episodes, then (waiting for a near run that
another process is training, or training pi_Q itself if there is none) evaluates the composite
(pi_N for T_N steps, then pi_Q). Both first pretrain the
separators f_B, f_M when no finished pretraining run exists in their default location
(`runs/separators-<preset>-<hash>`, shared by near and far runs), then freeze them. The policy
run directory holds orbax checkpoints (`ckpt/`, `--resume`), TensorBoard scalars (`tb/`),
`history.json` and `curve.png` (val separation over training) and `final_eval.json`, whose
table against Stand In-Place and Random is printed at the end.

Multi-device: the env batch is sharded over all local devices (`--devices N` to use fewer);
for several hosts call `jax.distributed.initialize()` first (set M2H_DISTRIBUTED=1): the mesh
then spans every process's devices and each process feeds its share of the envs.

Stage `pretrain` trains the separators f_B and f_M passively (paper supplement) on data the
jitted env samples from the train scenes, validates on the val scenes, and writes into the run
directory: orbax checkpoints (`ckpt/`, resumable with --resume), TensorBoard scalars (`tb/`),
`pretrain_metrics.json`, a PNG of predicted vs true spectrograms and WAVs of the separated
target (GT phase) next to the mixture and the true target (`samples/`).

On first use the world, acoustics and sound bank are baked and cached (see m2h_jax.bake).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import time
from pathlib import Path

from m2h_jax.config import Config, ConfigError, add_config_args, config_hash, load_config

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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m m2h_jax.train",
        description="Train Move2Hear: separators f_B, f_M (passive pretraining), then the "
        "policy and its refiner f_R (PPO with cyclic refiner training).",
    )
    p.add_argument(
        "--env",
        choices=["near", "far"],
        default=None,
        help="near: pi_Q on near-target episodes; far: pi_N on far-target episodes and the "
        "composite pi_N -> pi_Q (pi_N first, then pi_Q if no near run exists). "
        "Implies --stage all.",
    )
    p.add_argument(
        "--stage",
        choices=["pretrain", "policy", "all"],
        default=None,
        help="pretrain: f_B, f_M only; policy / all: the policy (pretraining first if no "
        "separator checkpoint exists). Default: all with --env, else pretrain",
    )
    p.add_argument(
        "--learner",
        choices=["move2hear", "novelty", "avnav", "novision"],
        default="move2hear",
        help="which policy to train with --env: move2hear (pi_Q / pi_N and f_R), or a learned "
        "baseline with its own f_R: novelty (count reward 1/sqrt(n(s)), vision only) or avnav "
        "(AV Navigator: mixture + class, Stop action, navigation reward; far-target), or "
        "novision (Move2Hear with blank views: Table 3's w/o vision ablation)",
    )
    p.add_argument(
        "--devices", type=int, default=None, help="shard the env batch over this many devices"
    )
    p.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default="cpu",
        help="smoke: tiny world and nets (minutes); cpu: the default world, CPU "
        "budget; paper: the paper's widths and scale",
    )
    add_config_args(
        p,
        "YAML config applied over the preset (default with --env: configs/<env>.yaml)",
        "pretrain.steps=500",
    )
    p.add_argument(
        "--run-dir",
        type=Path,
        default=None,
        help="where checkpoints, logs and samples go (default: "
        "runs/separators-<preset>-<hash> or runs/<env>-<preset>-<hash>)",
    )
    p.add_argument(
        "--resume", action="store_true", help="continue from the run directory's latest checkpoint"
    )
    p.add_argument(
        "--no-final-table",
        action="store_true",
        help="end a finished policy run without its final val table (and a far run without "
        "waiting for or training pi_Q): for a budget that only seeds a warm start "
        "(ppo.nav_init_from); final_eval.json then holds the training history only",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def task_config_path(env: str) -> Path | None:
    """configs/<env>.yaml of a source checkout (the task's documented defaults), if present."""
    path = Path(__file__).resolve().parent.parent / "configs" / f"{env}.yaml"
    return path if path.is_file() else None


def default_run_dir(cfg: Config, preset: str) -> Path:
    """The separator pretraining run: hashes only what f_B / f_M depend on."""
    h = config_hash(cfg.world, cfg.render, cfg.acoustics, cfg.sounds, cfg.nets.separator_key(),
                    cfg.pretrain)  # fmt: skip
    return Path("runs") / f"separators-{preset}-{h[:8]}"


def run_pretrain(cfg: Config, run_dir: Path, resume: bool, progress: bool = True) -> dict:
    """Passive pretraining loop around jitted chunks; returns the final validation metrics."""
    import jax
    import numpy as np
    from tqdm import tqdm

    from m2h_jax.bake import load_env_banks
    from m2h_jax.env.types import EnvParams
    from m2h_jax.nets import from_config
    from m2h_jax.rl import pretrain as pt
    from m2h_jax.runlog import Checkpoints, atomic_write_json, tensorboard

    pc = cfg.pretrain
    net_cfg = from_config(cfg.nets)
    ckpts = Checkpoints(run_dir / "ckpt")
    if ckpts.latest_step() is not None and not resume:
        raise ConfigError(
            f"--run-dir: {run_dir} already holds checkpoints (latest step "
            f"{ckpts.latest_step()}); pass --resume to continue or choose another --run-dir"
        )
    train_banks = jax.device_put(load_env_banks(cfg, "train", progress))
    val_banks = jax.device_put(load_env_banks(cfg, "val", progress))
    rules = dict(
        num_sources=pc.num_sources,
        min_source_separation=cfg.world.min_source_separation,
        far_start_range=tuple(cfg.world.far_start_range),
    )
    env_train = EnvParams(task="passive", sound_split=0, **rules)
    env_val = EnvParams(task="passive", sound_split=1, **rules)
    opt = pt.make_optimizer(pc.lr, pc.adam_eps)
    base = jax.random.PRNGKey(pc.seed)
    state = pt.init_separators(jax.random.fold_in(base, 1), net_cfg, opt)
    if resume and ckpts.latest_step() is not None:
        state = ckpts.restore(state)
        print(f"resumed from step {int(state.step)} in {ckpts.folder}")
    chunk = pt.make_pretrain_chunk(net_cfg, opt, env_train, pc.batch_size, pc.chunk,
                                   pc.near_fraction)  # fmt: skip
    evaluate = pt.make_evaluator(net_cfg, env_val, pc.batch_size)
    # Also at the near-target start (agent on the target), where the mixture itself is clean.
    evaluate_near = pt.make_evaluator(net_cfg, env_val.replace(task="near"), pc.batch_size)
    data_key = jax.random.fold_in(base, 2)
    eval_keys = [jax.random.fold_in(base, 1000 + i) for i in range(pc.eval_batches)]
    writer = tensorboard(run_dir / "tb")

    def validate(step: int) -> dict:
        m = {}
        for prefix, ev in (("", evaluate), ("near_", evaluate_near)):
            ms = [jax.device_get(ev(state, k, val_banks)) for k in eval_keys]
            m.update({prefix + k: float(np.mean([x[k] for x in ms])) for k in ms[0]})
        for k, v in m.items():
            writer.add_scalar(f"val/{k}", v, step)
        return m

    step = int(state.step)
    bar = tqdm(
        total=pc.steps,
        initial=step,
        desc="pretrain f_B,f_M",
        unit="upd",
        disable=not progress,
        dynamic_ncols=True,
    )
    t0, n0, val = time.perf_counter(), step, {}
    while step < pc.steps:
        new_state, m = chunk(state, data_key, train_banks)
        m = {k: float(v) for k, v in jax.device_get(m).items()}
        if not all(math.isfinite(v) for v in m.values()):
            bar.close()
            raise FloatingPointError(
                f"non-finite pretraining loss at step {step} ({m}); the last good checkpoint "
                f"is kept in {ckpts.folder} (latest step {ckpts.latest_step()})"
            )
        state, step = new_state, int(new_state.step)
        for k, v in m.items():
            writer.add_scalar(f"train/{k}", v, step)
        rate = (step - n0) / (time.perf_counter() - t0)
        bar.set_postfix(L_B=f"{m['L_B']:.3f}", L_M=f"{m['L_M']:.3f}", upd_s=f"{rate:.2f}")
        bar.update(step - bar.n)
        if step % pc.eval_every == 0 or step == pc.steps:
            val = validate(step)
            bar.write(
                f"step {step}: val SI-SDR {val['si_sdr']:.2f} dB (mixture "
                f"{val['mixture_si_sdr']:.2f}), STFT {val['stft_distance']:.3f} "
                f"(mixture {val['mixture_stft_distance']:.3f}); at the near-target start "
                f"{val['near_si_sdr']:.2f} dB (mixture {val['near_mixture_si_sdr']:.2f})"
            )
        if step % pc.ckpt_every == 0 or step == pc.steps:
            ckpts.save(step, state)
    bar.close()
    if not val:
        val = validate(step)
    writer.close()
    wall = time.perf_counter() - t0
    out = {
        "step": step,
        "val": val,
        "wall_seconds_this_session": wall,
        "net_preset": cfg.nets.preset,
        "batch_size": pc.batch_size,
    }
    if pc.samples:
        from m2h_jax.viz import save_separation_samples

        b = jax.jit(pt.passive_batch, static_argnums=(1, 3))(
            eval_keys[0], env_val, val_banks, pc.batch_size
        )
        _, mono = jax.jit(lambda s, bb: pt.predict_batch(net_cfg, s, bb))(state, b)
        out["samples"] = save_separation_samples(run_dir / "samples", b, mono, pc.samples)
    atomic_write_json(run_dir / "pretrain_metrics.json", out)
    ckpts.close()
    return out


def policy_run_dir(cfg: Config, preset: str, env: str, learner: str = "move2hear") -> Path:
    ppo = cfg.ppo
    if env == "near":
        # No near run reads a "far_only" field, and pi_Q reads no "nav_only" one: a far run
        # that sets one finds the same near run.
        key = "nav_only" if learner in ("move2hear", "novision") else "far_only"
        ppo = dataclasses.replace(ppo, **{f.name: f.default for f in dataclasses.fields(ppo)
                                          if f.metadata.get(key)})  # fmt: skip
    h = config_hash(
        cfg.world,
        cfg.render,
        cfg.acoustics,
        cfg.sounds,
        cfg.nets,
        cfg.pretrain,
        ppo,
        cfg.policy_eval,
        extra=env if learner == "move2hear" else f"{env}/{learner}",
    )
    name = env if learner == "move2hear" else f"{learner}-{env}"
    return Path("runs") / f"{name}-{preset}-{h[:8]}"


def load_separators(cfg: Config, preset: str, sep_dir: Path | None = None):
    """The frozen f_B, f_M of a finished pretraining run (ConfigError naming the command that
    makes one if there is none)."""
    import jax

    from m2h_jax.nets import from_config
    from m2h_jax.rl import pretrain as pt
    from m2h_jax.runlog import Checkpoints

    sep_dir = sep_dir or default_run_dir(cfg, preset)
    ckpts = Checkpoints(sep_dir / "ckpt")
    try:
        latest = ckpts.latest_step()
        if latest is None or latest < cfg.pretrain.steps:
            raise ConfigError(
                f"{sep_dir}: no finished separator pretraining (pretrain.steps="
                f"{cfg.pretrain.steps}); run python -m m2h_jax.train --stage pretrain "
                f"--preset {preset} (or train a policy, which pretrains first)"
            )
        net = from_config(cfg.nets)
        like = pt.init_separators(jax.random.PRNGKey(0), net, pt.make_optimizer(1e-3, 1e-5))
        state = ckpts.restore(like)
    finally:
        ckpts.close()
    print(f"separators f_B, f_M: step {int(state.step)} from {sep_dir}")
    return pt.SeparatorState(params=state.params, batch_stats=state.batch_stats,
                             opt_state=None, step=state.step)  # fmt: skip


def ensure_separators(cfg: Config, preset: str, progress: bool):
    """The frozen f_B, f_M: restored from the default pretraining run, pretrained if needed."""
    from m2h_jax.runlog import Checkpoints, run_lock

    sep_dir = default_run_dir(cfg, preset)
    with run_lock(sep_dir, wait=True):  # policy runs started together pretrain once
        ckpts = Checkpoints(sep_dir / "ckpt")
        latest = ckpts.latest_step()
        ckpts.close()
        if latest is None or latest < cfg.pretrain.steps:
            print(f"pretraining separators f_B, f_M -> {sep_dir}")
            run_pretrain(cfg, sep_dir, resume=latest is not None, progress=progress)
    return load_separators(cfg, preset, sep_dir)


def resolve(args: argparse.Namespace) -> tuple[str, Config]:
    """(stage, config) of parsed arguments: pretrain unless --env or --stage says otherwise,
    --env near for a policy stage without one (set on `args`), then configs/<env>.yaml unless
    --config, the preset and --set. Raises ConfigError on a bad config."""
    stage = args.stage or ("all" if args.env else "pretrain")
    if stage != "pretrain" and args.env is None:
        args.env = "near"
    config = args.config
    if config is None and args.env is not None:
        config = task_config_path(args.env)
    return stage, load_config(config, args.overrides, base_overrides=PRESETS[args.preset])


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        stage, cfg = resolve(args)
        if stage != "pretrain":
            from m2h_jax.train_policy import run_policy

            run_dir = args.run_dir or policy_run_dir(cfg, args.preset, args.env, args.learner)
            out = run_policy(
                cfg, args.preset, args.env, run_dir, args.resume,
                progress=not args.no_progress, devices=args.devices, learner=args.learner,
                with_table=not args.no_final_table,
            )  # fmt: skip
            print(out["table"])
            print(f"policy training done -> {run_dir}")
            return 0
        run_dir = args.run_dir or default_run_dir(cfg, args.preset)
        from m2h_jax.runlog import run_lock

        with run_lock(run_dir):  # not beside a policy run's own pretraining of the same dir
            out = run_pretrain(cfg, run_dir, args.resume, progress=not args.no_progress)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except FloatingPointError as e:
        print(f"error: {e}", file=sys.stderr)
        return 3
    v = out["val"]
    print(f"pretraining done at step {out['step']} -> {run_dir}")
    print(
        f"  val SI-SDR {v['si_sdr']:.2f} dB vs mixture {v['mixture_si_sdr']:.2f} dB; "
        f"STFT distance {v['stft_distance']:.3f} vs mixture {v['mixture_stft_distance']:.3f}; "
        f"at the near-target start {v['near_si_sdr']:.2f} dB vs mixture "
        f"{v['near_mixture_si_sdr']:.2f} dB"
    )
    return 0


if __name__ == "__main__":
    from m2h_jax.paths import enable_compile_cache

    enable_compile_cache()  # the command line only: tests that call main() leave JAX as it is
    if os.environ.get("M2H_DISTRIBUTED") == "1":
        import jax

        jax.distributed.initialize()
    sys.exit(main())
