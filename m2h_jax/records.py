"""What a run directory records (config.yaml: the config it trains with; run.json: one entry
per session with package versions, git revision, the banks read and the config changes
accepted) and the resume check that reads it back: a resume under a config that changes the
math is refused unless --allow-change names the key."""

from __future__ import annotations

import dataclasses
import importlib.metadata
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from m2h_jax.config import Config, ConfigError, to_dict
from m2h_jax.files import atomic_write_text
from m2h_jax.runs import flatten

RUN_CONFIG = "config.yaml"  # the resolved config the run trains with (latest session's)
RUN_INFO = "run.json"  # one entry per session: versions, git revision, banks, config changes
_PACKAGES = ("m2h_jax", "jax", "jaxlib", "flax", "optax", "orbax-checkpoint", "numpy", "scipy")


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
    return flatten(data)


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
