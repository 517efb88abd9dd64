"""Typed configuration: YAML files -> frozen dataclasses, with dotted command-line overrides.

A config is a tree of frozen dataclasses. `load_config(path, overrides)` reads a YAML file,
applies `key.sub=value` overrides (values parsed as YAML scalars/lists), and builds the tree,
refusing unknown keys, wrong types and impossible values *before any work starts* with a
one-line `ConfigError` that names the dotted key.

Sections register themselves by being fields of `Config`; each section validates its own
values in `__post_init__` through `_require`.
"""

from __future__ import annotations

from m2h_jax.config.acoustics import AcousticsConfig
from m2h_jax.config.nets import NetConfig
from m2h_jax.config.schema import (
    add_config_args,
    apply_override,
    canonical_keys,
    config_from_dict,
    config_hash,
    hash_view,
    key_name,
    load_config,
    to_dict,
)
from m2h_jax.config.sounds import SoundsConfig
from m2h_jax.config.training import (
    ALIASES,
    NavConfig,
    PolicyEvalConfig,
    PPOConfig,
    PretrainConfig,
)
from m2h_jax.config.tree import Config, SoundSpacesConfig
from m2h_jax.config.world import RenderConfig, SplitCounts, WorldConfig
from m2h_jax.errors import ConfigError

__all__ = [
    "ALIASES", "AcousticsConfig", "Config", "ConfigError", "NavConfig", "NetConfig",
    "PPOConfig", "PolicyEvalConfig", "PretrainConfig", "RenderConfig", "SoundSpacesConfig",
    "SoundsConfig", "SplitCounts", "WorldConfig", "add_config_args", "apply_override",
    "canonical_keys", "config_from_dict", "config_hash", "hash_view", "key_name", "load_config",
    "to_dict",
]  # fmt: skip
