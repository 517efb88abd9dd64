"""Plain data (YAML, --set) -> the typed tree, with one-line errors naming the dotted key; the
hash views that name cached banks and run folders."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
import types
import typing
from pathlib import Path
from typing import Any

import yaml

from m2h_jax.config.training import ALIASES
from m2h_jax.config.tree import Config
from m2h_jax.errors import ConfigError
from m2h_jax.errors import require as _require

# --------------------------------------------------------------------------------------------
# Building dataclasses from plain data, with key-naming errors
# --------------------------------------------------------------------------------------------


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


_SCI_FLOAT = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+$")


def _coerce(value: Any, tp: Any, key: str) -> Any:
    """Check/convert one value against a type hint; raise ConfigError naming `key`."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        _require(isinstance(value, dict), key, f"expected a mapping for section {_type_name(tp)}")
        return _build(tp, value, key)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, key)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(errors[0] if errors else f"{key}: bad value {value!r}")
    if origin is typing.Literal:
        allowed = typing.get_args(tp)
        _require(value in allowed, key, f"expected one of {list(allowed)}, got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        _require(isinstance(value, list | tuple), key, f"expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        _require(len(value) == len(args), key, f"expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if tp is bool:
        _require(isinstance(value, bool), key, f"expected true/false, got {value!r}")
        return value
    if tp is int:
        _require(
            isinstance(value, int) and not isinstance(value, bool),
            key,
            f"expected an integer, got {value!r}",
        )
        return value
    if tp is float:
        if isinstance(value, str) and _SCI_FLOAT.match(value.strip()):
            value = float(value)  # "5e-4": YAML 1.1 reads exponents without a "." as strings
        _require(
            isinstance(value, int | float) and not isinstance(value, bool),
            key,
            f"expected a number, got {value!r}",
        )
        return float(value)
    if tp is str:
        _require(isinstance(value, str), key, f"expected a string, got {value!r}")
        return value
    raise ConfigError(f"{key}: unsupported config type {tp!r}")


def _build(cls: type, data: dict, prefix: str = "") -> Any:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for k in data:
        if k not in names:
            where = f"{prefix}.{k}" if prefix else str(k)
            raise ConfigError(f"{where}: unknown key (allowed: {', '.join(sorted(names))})")
    kwargs = {}
    for k, v in data.items():
        where = f"{prefix}.{k}" if prefix else k
        kwargs[k] = _coerce(v, hints[k], where)
    try:
        return cls(**kwargs)
    except ConfigError as e:
        # Section validators name their own field; prefix it with the section path.
        raise ConfigError(f"{prefix}.{e}" if prefix else str(e)) from None


def apply_override(data: dict, assignment: str) -> None:
    """Apply one `a.b.c=value` override to a nested dict in place (value parsed as YAML)."""
    if "=" not in assignment:
        raise ConfigError(f"{assignment}: override must look like key.sub=value")
    key, raw = assignment.split("=", 1)
    key = ALIASES.get(key.strip(), key.strip())
    _require(bool(key) and all(key.split(".")), key or assignment, "empty key in override")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError as e:
        raise ConfigError(f"{key}: cannot parse value {raw!r} ({e.__class__.__name__})") from None
    node = data
    parts = key.split(".")
    for p in parts[:-1]:
        child = node.setdefault(p, {})
        _require(isinstance(child, dict), key, f"{p} is a value, not a section")
        node = child
    node[parts[-1]] = value


def canonical_keys(data: dict) -> dict:
    """`data` with the ALIASES' old spellings moved to their keys (ConfigError if both)."""
    for old, new in ALIASES.items():
        sec, name = old.split(".")
        if isinstance(data.get(sec), dict) and name in data[sec]:
            nsec, nname = new.split(".")
            target = data.setdefault(nsec, {})
            _require(isinstance(target, dict) and nname not in target, old,
                     f"given twice (also as {new}, its current name)")  # fmt: skip
            target[nname] = data[sec].pop(name)
    return data


def config_from_dict(data: dict | None, overrides: list[str] | tuple[str, ...] = ()) -> Config:
    data = canonical_keys(json.loads(json.dumps(data or {})))  # deep copy of plain data
    for ov in overrides:
        apply_override(data, ov)
    try:
        return _build(Config, data)
    except ConfigError as e:  # name a renamed key by both spellings
        msg = str(e)
        for new in ALIASES.values():
            if msg.startswith(new):
                raise ConfigError(key_name(new) + msg[len(new):]) from None
        raise


def key_name(key: str) -> str:
    """A dotted key as error messages name it: with its earlier spelling if it was renamed."""
    old = {v: k for k, v in ALIASES.items()}.get(key)
    return f"{key} (formerly {old})" if old else key


def _merge(base: dict, top: dict) -> dict:
    """Deep-merge plain dicts: `top` wins."""
    out = dict(base)
    for k, v in top.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def read_yaml(path: Path) -> Any:
    """The YAML document of a config file; ConfigError naming the file for anything that is
    not one (missing, a folder, unreadable, not UTF-8 text, not YAML)."""
    if path.is_dir():
        raise ConfigError(f"{path}: is a folder; --config takes a YAML file (e.g. "
                          "configs/near.yaml)")  # fmt: skip
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        return yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not UTF-8 text (byte 0x{e.object[e.start]:02x} at offset "
                          f"{e.start}); a config is a YAML text file") from None  # fmt: skip
    except OSError as e:
        raise ConfigError(f"{path}: cannot be read ({e.strerror})") from None
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML ({e})") from None


def load_config(
    path: str | Path | None = None,
    overrides: list[str] | tuple[str, ...] = (),
    base_overrides: list[str] | tuple[str, ...] = (),
) -> Config:
    """Load a YAML config (or the defaults when `path` is None) and apply overrides.

    Precedence, lowest first: built-in defaults, `base_overrides` (e.g. a --preset), the file,
    then `overrides` (--set).
    """
    data: dict = {}
    for ov in base_overrides:
        apply_override(data, ov)
    if path is not None:
        file_data = read_yaml(Path(path))
        if not isinstance(file_data, dict):
            raise ConfigError(f"{path}: top level must be a mapping of sections")
        data = _merge(data, canonical_keys(file_data))
    return config_from_dict(data, overrides)


def add_config_args(
    parser: Any,
    config_help: str = "YAML config file (default: built-in defaults, see configs/default.yaml)",
    example: str = "world.num_scenes.train=4",
) -> None:
    """The `--config FILE` and repeatable `--set KEY=VALUE` flags every command line shares
    (read back with `load_config(args.config, args.overrides)`)."""
    parser.add_argument("--config", type=Path, default=None, help=config_help)
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=f"override one config value, e.g. --set {example} (repeatable)",
    )


def to_dict(cfg: Any) -> dict:
    """Plain-data view of a config (tuples become lists), as written to YAML/JSON."""
    return json.loads(json.dumps(cfg if isinstance(cfg, dict) else dataclasses.asdict(cfg)))


def hash_view(obj: Any) -> Any:
    """to_dict, less the fields marked ``metadata={"hash": "omit_default"}`` that hold their
    default: a field added later then leaves the hashes of existing runs and banks as they were.
    One marked ``{"hash": "omit_legacy", "legacy": v}`` is left out while it holds v, the value
    every config had before the field existed, so that its default may change later without
    a new default's runs taking the old runs' names.
    A section marked ``{"hash": "fold", "into": s, "prefix": p}`` is hashed as its non-default
    fields, named p + field, inside the sibling section s (Config.nav in ppo); a field marked
    ``{"hash": "omit_preset"}`` is left out while it holds its preset's value (NetConfig); one
    marked ``{"hash": "as", "values": {v: w}}`` is hashed as w while it holds v (nets.impl)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out, folds = {}, []
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if f.metadata.get("hash") == "omit_default" and v == f.default:
                continue
            if f.metadata.get("hash") == "omit_legacy" and v == f.metadata["legacy"]:
                continue
            if f.metadata.get("hash") == "omit_preset" and v == obj.preset_value(f.name):
                continue
            if f.metadata.get("hash") == "fold":
                folds.append(f)
                continue
            if f.metadata.get("hash") == "as":  # hashed as another value (an alias of it)
                v = f.metadata["values"].get(v, v)
            out[f.name] = hash_view(v)
        for f in folds:  # a section hashed as non-default fields of a sibling, prefixed
            sub = getattr(obj, f.name)
            out[f.metadata["into"]].update(
                {f.metadata["prefix"] + g.name: hash_view(getattr(sub, g.name))
                 for g in dataclasses.fields(sub) if getattr(sub, g.name) != g.default}
            )  # fmt: skip
        return out
    if isinstance(obj, dict):
        return {k: hash_view(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [hash_view(v) for v in obj]
    return json.loads(json.dumps(obj))


def config_hash(*sections: Any, extra: str = "") -> str:
    """A short stable hash of config sections (what a cached bank was baked from)."""
    blob = json.dumps([hash_view(s) for s in sections], sort_keys=True) + extra
    return hashlib.sha256(blob.encode()).hexdigest()[:16]
