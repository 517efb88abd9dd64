"""Training entry point: `python -m m2h_jax.train --env near|far [--preset cpu] ...` and
`python -m m2h_jax.train --stage pretrain`.

`--env near` trains the quality policy pi_Q (near-target episodes, quality reward) with its
acoustic memory refiner f_R (cyclic PPO / refiner training, m2h_jax.rl.cyclic); `--env far`
trains the navigation policy pi_N on far-target episodes, then (waiting for a near run that
another process is training, or training pi_Q itself if there is none) evaluates the composite
(pi_N for T_N steps, then pi_Q). Both first pretrain the
separators f_B, f_M when no finished pretraining run exists in their default location
(`runs/separators-<preset>-<hash>`, shared by near and far runs), then freeze them. The policy
run directory holds orbax checkpoints (`ckpt/`, `--resume`), TensorBoard scalars (`tb/`),
`history.json` and `curve.png` (val separation over training) and `final_eval.json`, whose
table against Stand In-Place and Random is printed at the end.

Multi-device: the env batch (and each pretraining batch) is sharded over all local devices
(`--devices N` to use fewer). Several hosts (m2h_jax.distributed, docs/multihost.md): start
the same command on every host with `--coordinator HOST:PORT --num-processes N --process-id I`
(or `--distributed`, or M2H_DISTRIBUTED=1, for the cluster auto-detection of
`jax.distributed.initialize()`, e.g. under SLURM); the mesh then spans every process's
devices, each process steps its share of the envs, and process 0 alone writes the run
directory.

Stage `pretrain` trains the separators f_B and f_M passively (paper supplement) on data the
jitted env samples from the train scenes, validates on the val scenes, and writes into the run
directory: orbax checkpoints (`ckpt/`, resumable with --resume), TensorBoard scalars (`tb/`),
`pretrain_metrics.json`, a PNG of predicted vs true spectrograms and WAVs of the separated
target (GT phase) next to the mixture and the true target (`samples/`).

On first use the world, acoustics and sound bank are baked and cached (see m2h_jax.bake).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path

import jax

from m2h_jax import distributed, published
from m2h_jax.config import Config, ConfigError, add_config_args
from m2h_jax.errors import M2HError, exit_process, guard, one_line
from m2h_jax.paths import enable_compile_cache
from m2h_jax.records import check_resume
from m2h_jax.report.names import name as display_name
from m2h_jax.rl.learners import LEARNERS, MOVE2HEAR
from m2h_jax.runlog import run_lock
from m2h_jax.runs import (
    PRESETS,
    policy_run_dir,
    preset_help,
    resolve_config,
    run_config,
    separator_run_dir,
)
from m2h_jax.training import warm_start
from m2h_jax.training.baseline_refiner import (
    check_baseline,
    publish_baseline,
    train_baseline_refiner,
)
from m2h_jax.training.driver import check_divisible
from m2h_jax.training.orchestrate import run_policy
from m2h_jax.training.policy import publish_policy
from m2h_jax.training.separators import publish_separators, run_pretrain, val_summary


def _learner_help() -> str:
    """--learner's help: every registry entry and what it trains (rl.learners.LEARNERS)."""
    return ("which policy to train with --env (or, for a heuristic baseline, its own f_R, "
            "trained on its own episodes with Move2Hear's refiner budget: ppo.updates refiner "
            "updates): " + "; ".join(f"{n} ({display_name(n)}): {r.note}"
                                     for n, r in LEARNERS.items()))  # fmt: skip


def _run_args(p: argparse.ArgumentParser) -> None:
    """What to train: the task, the stage, the learner, the preset and config."""
    p.add_argument("--env", choices=["near", "far"], default=None,
                   help="near: pi_Q on near-target episodes; far: pi_N on far-target episodes "
                   "and the composite pi_N -> pi_Q (pi_N first, then pi_Q if no near run "
                   "exists). Implies --stage all.")  # fmt: skip
    p.add_argument("--stage", choices=["pretrain", "policy", "all"], default=None,
                   help="pretrain: f_B, f_M only; policy / all: the policy (pretraining first "
                   "if no separator checkpoint exists). Default: all with --env, else pretrain")
    p.add_argument("--learner", choices=list(LEARNERS), default=MOVE2HEAR.name,
                   help=_learner_help())
    p.add_argument("--preset", choices=sorted(PRESETS), default="cpu", help=preset_help())
    add_config_args(p, "YAML config applied over the preset (default with --env: "
                    "configs/<env>.yaml)", "pretrain.steps=500")


def _device_args(p: argparse.ArgumentParser) -> None:
    """Devices, and several processes (hosts) on jax.distributed."""
    p.add_argument("--devices", type=int, default=None,
                   help="shard the env batch (and pretraining batches) over this many devices "
                   "(default all; with several processes: of all processes together, a "
                   "multiple of their count)")  # fmt: skip
    dist = p.add_argument_group(
        "several processes (hosts), on jax.distributed; see docs/multihost.md")
    dist.add_argument("--coordinator", metavar="HOST:PORT", default=None,
                      help="address of process 0's coordinator (the same on every host; process "
                      "0 listens on PORT). With --num-processes and --process-id: one run over "
                      "N processes")  # fmt: skip
    dist.add_argument("--num-processes", type=int, default=None, metavar="N",
                      help="how many processes take part (one per host, typically)")
    dist.add_argument("--process-id", type=int, default=None, metavar="I",
                      help="this process's index in [0, N); process 0 writes the run directory")
    dist.add_argument("--distributed", action="store_true",
                      help="start jax.distributed from the cluster's own environment (SLURM, "
                      "...: jax.distributed.initialize() auto-detection; also "
                      "M2H_DISTRIBUTED=1)")  # fmt: skip


def _folder_args(p: argparse.ArgumentParser) -> None:
    """The run folder: where, resumed or not, and what a finished run leaves."""
    p.add_argument("--run-dir", type=Path, default=None,
                   help="where checkpoints, logs and samples go (default: "
                   "runs/separators-<preset>-<hash> or runs/<env>-<preset>-<hash>)")
    p.add_argument("--resume", action="store_true",
                   help="continue from the run directory's latest checkpoint")
    p.add_argument("--allow-change", dest="allow_changes", action="append", default=[],
                   metavar="KEY",
                   help="with --resume: accept this key's change from the config the run "
                   "recorded (config.yaml; repeatable; recorded in run.json). Without it a "
                   "resume under a config that changes the math is refused")  # fmt: skip
    p.add_argument("--no-final-table", action="store_true",
                   help="end a finished policy run without its final val table (and a far run "
                   "without waiting for or training pi_Q): for a budget that only seeds a warm "
                   "start (nav.init_from); final_eval.json then holds the training history "
                   "only")  # fmt: skip
    p.add_argument("--publish", action="store_true",
                   help="once the run is finished, copy its final weights (no optimizer state) "
                   "and its record (config.yaml, run.json, history.json, final_eval.json) into "
                   "published/<run-name>/ with a manifest of checksums, to commit to git; a "
                   "policy run publishes the separators it read too. Every command that looks "
                   "the run up then finds it on a fresh clone (m2h_jax.published)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m m2h_jax.train",
        description="Train Move2Hear: separators f_B, f_M (passive pretraining), then the "
        "policy and its refiner f_R (PPO with cyclic refiner training). The world, acoustics "
        "and sound banks are baked on first use and cached under $M2H_DATA (default "
        "~/.cache/m2h_jax); runs go under runs/ unless --run-dir.",
    )
    _run_args(p)
    _device_args(p)
    _folder_args(p)
    return p


def publish_finished(args: argparse.Namespace, stage: str, cfg: Config, run_dir: Path,
                     out: dict) -> None:  # fmt: skip
    """--publish: the finished run `run_dir` (and, for a policy, its separators) into
    published/. An unfinished run is left alone with a note."""
    if not distributed.is_primary():
        return
    if stage == "pretrain":
        publish_separators(cfg, run_dir)
        return
    if "env_steps" not in out and "refiner_env_steps" not in out:
        print(f"--publish: {run_dir} is not finished ({out.get('table')}); nothing published")
        return
    sep_dir = separator_run_dir(cfg, args.preset)
    if (sep_dir / "ckpt").is_dir():
        publish_separators(cfg, sep_dir)
    learner = LEARNERS[args.learner]
    if not learner.trains_policy:
        publish_baseline(cfg, args.env, run_dir)
        return
    publish_policy(cfg, args.preset, args.env, run_dir, learner)
    near_dir = policy_run_dir(cfg, args.preset, "near", learner)
    if (args.env == "far" and learner.final_table and (near_dir / "ckpt").is_dir()
            and (near_dir / "final_eval.json").is_file()):  # the pi_Q its table composed with
        publish_policy(cfg, args.preset, "near", near_dir, learner)


def resolve(args: argparse.Namespace) -> tuple[str, Config]:
    """(stage, config) of parsed arguments: pretrain unless --env or --stage says otherwise,
    --env near for a policy stage without one (set on `args`), then configs/<env>.yaml unless
    --config, the preset and --set. Raises ConfigError on a bad config."""
    stage = args.stage or ("all" if args.env else "pretrain")
    if stage != "pretrain" and args.env is None:
        args.env = "near"
    return stage, resolve_config(args.preset, args.env, args.config, args.overrides)


def preflight(args: argparse.Namespace, stage: str, cfg: Config, run_dir: Path) -> None:
    """What can be refused before any bake, compile or run-directory creation: the device
    count, files the config names, the warm-start source, a resume under another config."""
    n, procs = jax.device_count(), jax.process_count()
    where = "this machine has" if procs == 1 else f"the {procs} processes have"
    if args.devices is not None and not 1 <= args.devices <= n:
        raise ConfigError(f"--devices: {args.devices} requested, {where} {n} device(s)")
    if args.devices is not None and args.devices % procs:
        raise ConfigError(f"--devices: {args.devices} is not a multiple of the {procs} processes")
    devices = args.devices or n
    learner = LEARNERS[args.learner]
    heuristic = stage != "pretrain" and not learner.trains_policy
    if heuristic:
        check_baseline(args.env, learner)
        if procs > 1:
            raise ConfigError(f"--learner {args.learner}: a baseline's f_R run is one process "
                              "(start it without --coordinator / --distributed)")  # fmt: skip
        for flag, given in (("--devices", args.devices is not None),
                            ("--no-final-table", args.no_final_table)):  # fmt: skip
            if given:
                raise ConfigError(f"{flag}: not for --learner {args.learner} (a baseline's f_R "
                                  "run is one device and has no final table)")  # fmt: skip
    if stage != "pretrain" and not heuristic:
        check_divisible("ppo.num_envs", cfg.ppo.num_envs, devices)
    if stage == "pretrain":
        check_divisible("pretrain.batch_size", cfg.pretrain.batch_size, devices)
    if cfg.sounds.bank and not Path(cfg.sounds.bank).is_file():
        raise ConfigError(f"sounds.bank: {cfg.sounds.bank} is not a file")
    if cfg.soundspaces.root and not Path(cfg.soundspaces.root).is_dir():
        raise ConfigError(f"soundspaces.root: {cfg.soundspaces.root} is not a folder")
    if args.allow_changes and not args.resume:
        raise ConfigError("--allow-change: only applies with --resume")
    resuming = args.resume and (run_dir / "ckpt").is_dir()
    if stage != "pretrain":
        source = warm_start.source(cfg.nav, args.env, learner)
        if source is not None and not resuming:
            warm_start.check_source(source)
        current = run_config(cfg, args.env, learner)
    else:
        current = run_config(cfg)
    if resuming:
        check_resume(run_dir, current, tuple(args.allow_changes))


def already_published(args: argparse.Namespace, stage: str, cfg: Config, run_dir: Path) -> bool:
    """A run with no checkpoint here whose finished publication (published/<name>) matches
    this config is done, as a finished local run would be: say so and train nothing."""
    if (run_dir / "ckpt").is_dir():
        return False
    current = (run_config(cfg) if stage == "pretrain"
               else run_config(cfg, args.env, LEARNERS[args.learner]))  # fmt: skip
    pub = published.open_published(run_dir, current)
    if pub is None:
        return False
    print(f"{run_dir}: finished and published in {pub} (weights, record, evaluations); "
          f"nothing to train. Evaluate it with python -m m2h_jax.eval, or move {pub} away "
          "to train it again")  # fmt: skip
    return True


def saved_steps(run_dir: Path) -> list[int]:
    """The checkpoint steps under `run_dir/ckpt` (orbax names each step's folder by it)."""
    ckpt = run_dir / "ckpt"
    return sorted(int(p.name) for p in ckpt.iterdir() if p.name.isdigit()) if ckpt.is_dir() else []


def check_something_to_resume(args: argparse.Namespace, stage: str, cfg: Config,
                              run_dir: Path) -> None:  # fmt: skip
    """--resume continues a run that has begun: refused where `run_dir` holds no checkpoint
    (a mistyped --run-dir would train from scratch), unless a policy command's separators
    are part-way through their pretraining, which it continues first."""
    if saved_steps(run_dir):
        return
    if stage != "pretrain":
        sep = saved_steps(separator_run_dir(cfg, args.preset))
        if sep and sep[-1] < cfg.pretrain.steps:
            return
    raise ConfigError(f"--resume: {run_dir} holds no checkpoint, so there is nothing to "
                      "resume; check --run-dir, or drop --resume to start the run")  # fmt: skip


def discard_if_empty(run_dir: Path) -> None:
    """Remove a run directory this process created when it holds no checkpoint: a refused
    run leaves nothing behind (its lock, config record, empty log folders)."""
    if saved_steps(run_dir):
        return
    shutil.rmtree(run_dir, ignore_errors=True)


def start_processes(args: argparse.Namespace) -> None:
    """jax.distributed for a multi-process run (before any other JAX call): explicit with
    --coordinator / --num-processes / --process-id, auto-detected with --distributed or
    M2H_DISTRIBUTED=1; nothing otherwise."""
    explicit = (args.coordinator, args.num_processes, args.process_id)
    flags = dict(zip(("--coordinator", "--num-processes", "--process-id"), explicit))
    auto = args.distributed or os.environ.get("M2H_DISTRIBUTED") == "1"
    given = [f for f, v in flags.items() if v is not None]
    if not given and not auto:
        return
    if given and len(given) < 3 and not auto:
        missing = next(f for f, v in flags.items() if v is None)
        raise ConfigError(f"{missing}: needed with {given[0]} (or add --distributed to take "
                          "the rest from the cluster's environment)")  # fmt: skip
    distributed.initialize(*explicit)


INTERRUPTED = ("the run keeps its latest checkpoint (a checkpoint is written whole or not at "
               "all); continue it with the same command and --resume")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    made: list[Path] = []  # the run directory this process created
    rc = guard(lambda: train(args, made), INTERRUPTED)
    if rc != 0 and made:
        discard_if_empty(made[0])  # a refused or interrupted run leaves nothing behind
    return rc


def train(args: argparse.Namespace, made: list[Path]) -> int:
    """The command line's work (main: its faults); appends a run directory it creates to
    `made`."""
    start_processes(args)
    try:
        stage, cfg = resolve(args)
        if stage != "pretrain":
            run_dir = args.run_dir or policy_run_dir(cfg, args.preset, args.env,
                                                     LEARNERS[args.learner])  # fmt: skip
        else:
            run_dir = args.run_dir or separator_run_dir(cfg, args.preset)
        preflight(args, stage, cfg, run_dir)
        refused = None
    except M2HError as e:
        refused = e
    distributed.agree(refused)  # one process refuses: every process stops with its line
    if already_published(args, stage, cfg, run_dir):
        return 0
    if args.resume and distributed.is_primary():
        check_something_to_resume(args, stage, cfg, run_dir)
    if distributed.is_primary() and not run_dir.exists():
        made.append(run_dir)
    try:
        out = train_stage(args, stage, cfg, run_dir)
    except FloatingPointError as e:
        print(f"error: {one_line(e)}", file=sys.stderr)
        return 3
    if args.publish:
        publish_finished(args, stage, cfg, run_dir, out)
    if stage != "pretrain":
        return 0
    v = out["val"]
    print(f"pretraining done at step {out['step']} -> {run_dir}")
    if v:  # (none with pretrain.eval_batches=0)
        print(f"  {val_summary(v)}")
    return 0


def train_stage(args: argparse.Namespace, stage: str, cfg: Config, run_dir: Path) -> dict:
    """Train what `stage` and --learner name into `run_dir`; returns the run's outcome."""
    progress, allow = not args.no_progress, tuple(args.allow_changes)
    learner = LEARNERS[args.learner]
    if stage != "pretrain" and not learner.trains_policy:
        out = train_baseline_refiner(cfg, args.preset, args.env, learner, run_dir,
                                     args.resume, progress=progress,
                                     allow_changes=allow)  # fmt: skip
        print(out["table"])
        print(f"f_R training done -> {run_dir}")
        return out
    if stage != "pretrain":
        out = run_policy(
            cfg, args.preset, args.env, run_dir, args.resume, progress=progress,
            devices=args.devices, learner=learner, with_table=not args.no_final_table,
            allow_changes=allow,
        )  # fmt: skip
        print(out["table"])
        print(f"policy training done -> {run_dir}")
        return out
    with run_lock(run_dir):  # not beside a policy run's own pretraining of the same dir
        return run_pretrain(cfg, run_dir, args.resume, progress=progress, allow_changes=allow,
                            devices=args.devices)  # fmt: skip


if __name__ == "__main__":
    enable_compile_cache()  # the command line only: tests that call main() leave JAX as it is
    exit_process(main())
