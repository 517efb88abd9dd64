"""What a run is called and what it is configured from, for every command line alike: the
presets, a task's documented config file, one config resolved from (preset, file, --set), and
the run directories (`runs/separators-<preset>-<hash>`, `runs/<env>-<preset>-<hash>`,
`runs/<learner>-<env>-<preset>-<hash>`).

train, eval and reproduce derive folders only through `separator_run_dir` and
`policy_run_dir`, so a run is found by the flags that made it.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Protocol

import yaml

from m2h_jax.config import (
    Config,
    ConfigError,
    add_config_args,
    config_hash,
    hash_view,
    load_config,
    to_dict,
)
from m2h_jax.files import atomic_write_text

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
        "pretrain.steps=10000",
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


# --------------------------------------------------------------------------------------------
# What a run directory records (config.yaml, run.json) and the resume check
# --------------------------------------------------------------------------------------------

RUN_CONFIG = "config.yaml"  # the resolved config the run trains with (latest session's)
RUN_INFO = "run.json"  # one entry per session: versions, git revision, banks, config changes
_PACKAGES = ("m2h_jax", "jax", "jaxlib", "flax", "optax", "orbax-checkpoint", "numpy", "scipy")


def run_config(cfg: Config, env: str | None = None, learner: Learner | None = None) -> dict:
    """The config a run reads, flattened to dotted keys: every section for a policy run of
    `learner` (the nav options it reads, NavConfig.for_run), the separators' sections for a
    pretraining run (`env` None)."""
    if env is None:
        keep = ("world", "render", "acoustics", "sounds", "nets", "pretrain", "soundspaces")
        flat = _flatten({k: v for k, v in to_dict(cfg).items() if k in keep})
        for k in POLICY_NET_KEYS:  # f_R and the policy encoders only
            flat.pop(f"nets.{k}", None)
        return flat
    nav = cfg.nav.for_run(env, learner.reads_nav(env))
    return _flatten(to_dict(dataclasses.replace(cfg, nav=nav)))


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = v
    return out


def free_keys(obj: Any = None, prefix: str = "") -> set[str]:
    """Dotted keys whose fields say they leave the training math alone (metadata
    ``{"math": False}``: cadences, sample counts, evaluation settings)."""
    obj = Config() if obj is None else obj
    out = set()
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if f.metadata.get("math") is False:
            out.add(prefix + f.name)
        elif dataclasses.is_dataclass(v):
            out |= {prefix + k for k in free_keys(v, f"{f.name}.")}
    return out


def later_defaults(obj: Any = None, prefix: str = "") -> dict[str, Any]:
    """{dotted key: value} of the fields added after runs were recorded, with the value a run
    that recorded none ran with: the default of those hashed only off their default (metadata
    ``{"hash": "omit_default"}``), the legacy value of those hashed only off it
    (``{"hash": "omit_legacy", "legacy": v}``, whose default has changed since)."""
    obj = Config() if obj is None else obj
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if f.metadata.get("hash") == "omit_default":
            out[prefix + f.name] = to_dict({"v": f.default})["v"]
        elif f.metadata.get("hash") == "omit_legacy":
            out[prefix + f.name] = to_dict({"v": f.metadata["legacy"]})["v"]
        elif dataclasses.is_dataclass(v):
            out.update(later_defaults(v, f"{prefix}{f.name}."))
    return out


def _is_free(key: str, free: set[str]) -> bool:
    return any(key == k or key.startswith(k + ".") for k in free)


def config_changes(old: dict, new: dict) -> dict[str, tuple[Any, Any]]:
    """{key: (old, new)} of the flattened keys that differ (absent: None)."""
    keys = sorted(set(old) | set(new))
    return {k: (old.get(k), new.get(k)) for k in keys if old.get(k) != new.get(k)}


def check_resume(run_dir: Path, current: dict, allow: tuple[str, ...] = ()) -> dict:
    """Refuse (ConfigError, one line) to continue `run_dir` under a config that differs from
    the one it recorded in a key that changes the math, unless `allow` (--allow-change)
    names every such key. Returns the changes; {} where the run records no config."""
    bad_allow = [k for k in allow if k not in current]
    if bad_allow:
        raise ConfigError(f"--allow-change: {', '.join(bad_allow)} is not a key this run reads")
    recorded = recorded_config(run_dir)
    if recorded is None:
        return {}
    later = later_defaults()
    changes = {k: c for k, c in config_changes(recorded, current).items()
               if not (k not in recorded and k in later and c[1] == later[k])}  # fmt: skip
    free = free_keys()
    refused = [k for k in changes if not _is_free(k, free) and k not in allow]
    if refused:
        shown = ", ".join(f"{k} ({changes[k][0]!r} -> {changes[k][1]!r})" for k in refused)
        flags = " ".join(f"--allow-change {k}" for k in refused)
        raise ConfigError(
            f"--resume: {run_dir} was trained with another config: {shown}; resume with its "
            f"config ({run_dir / RUN_CONFIG}) or pass {flags} (recorded in {run_dir / RUN_INFO})"
        )
    return changes


def recorded_config(run_dir: Path) -> dict | None:
    """The flattened config `run_dir` recorded, None if it records none (an older run)."""
    path = Path(run_dir) / RUN_CONFIG
    if not path.is_file():
        return None
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML ({e.__class__.__name__})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of config sections")
    return _flatten(data)


def record_run(run_dir: Path, current: dict, banks: dict, allow: tuple[str, ...] = (),
               changes: dict | None = None) -> None:  # fmt: skip
    """Write the config this session trains with (config.yaml) and append the session to
    run.json: package versions, git revision, the bank hashes read, config changes
    accepted on resume (free keys and --allow-change). Both written atomically."""
    run_dir = Path(run_dir)
    info_path = run_dir / RUN_INFO
    info = json.loads(info_path.read_text()) if info_path.is_file() else {"sessions": []}
    info["sessions"].append({
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "argv": sys.argv,
        "versions": package_versions(),
        "git": git_revision(),
        "banks": banks,
        "config_changes": {k: list(v) for k, v in (changes or {}).items()},
        "allowed_changes": sorted(allow),
    })  # fmt: skip
    atomic_write_text(run_dir / RUN_CONFIG, yaml.safe_dump(_nest(current), sort_keys=True))
    atomic_write_text(info_path, json.dumps(info, indent=2, default=str) + "\n")


def _nest(flat: dict) -> dict:
    out: dict = {}
    for k, v in flat.items():
        node = out
        *parents, leaf = k.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = v
    return out


def package_versions() -> dict[str, str | None]:
    out = {}
    for name in _PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    out["python"] = sys.version.split()[0]
    return out


def git_revision() -> dict | None:
    """HEAD of the source checkout this package runs from, and whether tracked files differ
    from it; None outside a git checkout."""
    root = Path(__file__).resolve().parent.parent
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                             text=True, timeout=10)  # fmt: skip
        if rev.returncode != 0:
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=root, capture_output=True, text=True, timeout=30)  # fmt: skip
    except (OSError, subprocess.TimeoutExpired):
        return None
    return {"revision": rev.stdout.strip(), "dirty": bool(dirty.stdout.strip())}


# --------------------------------------------------------------------------------------------
# Flags every bake command shares, in any position
# --------------------------------------------------------------------------------------------

GLOBAL_FLAGS = ("--config", "--set", "--preset")


def add_global_args(parser: Any) -> None:
    """--preset, --config and --set on a command line's top parser (hoist_global_flags lets
    them stand anywhere, also after a subcommand)."""
    parser.add_argument("--preset", choices=sorted(PRESETS), default=None,
                        help="config preset applied below --config and --set, as in train "
                        "(default: cpu, whose world and sounds are the defaults)")  # fmt: skip
    add_config_args(parser)


def hoist_global_flags(argv: list[str]) -> list[str]:
    """`argv` with every GLOBAL_FLAGS flag (and its value) moved in front: argparse reads a
    flag only at the level it is defined, so `bake acoustics --set K=V show S` would
    otherwise hand it to the wrong parser (or drop it)."""
    front, rest, i = [], [], 0
    while i < len(argv):
        arg = argv[i]
        if arg == "--":
            rest += argv[i:]
            break
        if arg.split("=", 1)[0] in GLOBAL_FLAGS:
            take = 1 if "=" in arg else 2
            front += argv[i : i + take]
            i += take
        else:
            rest.append(arg)
            i += 1
    return front + rest


def global_config(args: Any, reads_config: bool, command: str) -> Config | None:
    """The config of a bake command (preset, --config, --set); a command that reads none is
    refused (ConfigError naming the flag) when one of them is given."""
    given = [f for f, v in (("--preset", args.preset), ("--config", args.config),
                            ("--set", args.overrides)) if v]  # fmt: skip
    if not reads_config:
        if given:
            raise ConfigError(f"{given[0]}: {command} reads no config (its options are its "
                              "own flags, see --help)")  # fmt: skip
        return None
    return resolve_config(args.preset or "cpu", None, args.config, args.overrides)
