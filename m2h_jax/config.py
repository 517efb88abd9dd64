"""Typed configuration: YAML files -> frozen dataclasses, with dotted command-line overrides.

A config is a tree of frozen dataclasses. `load_config(path, overrides)` reads a YAML file,
applies `key.sub=value` overrides (values parsed as YAML scalars/lists), and builds the tree,
refusing unknown keys, wrong types and impossible values *before any work starts* with a
one-line `ConfigError` that names the dotted key.

Sections register themselves by being fields of `Config`; each section validates its own
values in `__post_init__` through `_require`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from m2h_jax.acoustics.config import AcousticsConfig
from m2h_jax.errors import ConfigError
from m2h_jax.errors import require as _require
from m2h_jax.sounds.config import SoundsConfig

__all__ = [
    "AcousticsConfig",
    "Config",
    "ConfigError",
    "RenderConfig",
    "SoundsConfig",
    "WorldConfig",
    "load_config",
]


# --------------------------------------------------------------------------------------------
# Sections
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SplitCounts:
    """Number of distinct scenes per split (train / val / test are disjoint scene sets)."""

    train: int = 16
    val: int = 4
    test: int = 8

    def __post_init__(self) -> None:
        for name in ("train", "val", "test"):
            _require(getattr(self, name) >= 1, name, "must be >= 1")


@dataclass(frozen=True)
class WorldConfig:
    """Procedural apartments and their navigability graph (DESIGN §2)."""

    seed: int = 0
    num_scenes: SplitCounts = field(default_factory=SplitCounts)
    # Footprint (metres, integers so walls fall on the integer grid and nodes on half-integers).
    min_footprint: tuple[int, int] = (10, 12)
    max_footprint: tuple[int, int] = (16, 20)
    min_rooms: int = 4
    max_rooms: int = 10
    min_room_side: int = 3
    wall_height: float = 2.7
    wall_thickness: float = 0.12
    exterior_wall_thickness: float = 0.25
    door_width: tuple[float, float] = (0.9, 1.2)
    door_height: float = 2.1
    window_prob: float = 0.5
    furniture_per_room: tuple[int, int] = (1, 4)
    column_prob: float = 0.3
    # Navigability (SoundSpaces semantics: 1 m grid, 4-neighbour edges).
    grid_spacing: float = 1.0
    agent_radius: float = 0.2
    min_component_nodes: int = 10
    # Episode hosting (paper §5): sources >= 8 m apart, far starts 4-12 m from the sources.
    min_source_separation: float = 8.0
    far_start_range: tuple[float, float] = (4.0, 12.0)
    min_far_episodes: int = 500
    max_redraws: int = 50

    def __post_init__(self) -> None:
        _require(self.seed >= 0, "seed", "must be >= 0")
        for i in range(2):
            _require(self.min_footprint[i] >= 4, f"min_footprint[{i}]", "must be >= 4 m")
            _require(
                self.max_footprint[i] >= self.min_footprint[i],
                f"max_footprint[{i}]",
                f"must be >= min_footprint[{i}] ({self.min_footprint[i]})",
            )
        _require(self.min_rooms >= 1, "min_rooms", "must be >= 1")
        _require(self.max_rooms >= self.min_rooms, "max_rooms", "must be >= min_rooms")
        _require(self.min_room_side >= 2, "min_room_side", "must be >= 2 m")
        _require(0.5 < self.wall_height <= 10, "wall_height", "must be in (0.5, 10] m")
        _require(0 < self.wall_thickness < 0.5, "wall_thickness", "must be in (0, 0.5) m")
        _require(
            0 < self.exterior_wall_thickness < 0.9,
            "exterior_wall_thickness",
            "must be in (0, 0.9) m",
        )
        lo, hi = self.door_width
        _require(0.5 <= lo <= hi < 2.0, "door_width", "must satisfy 0.5 <= lo <= hi < 2 m")
        _require(
            2 * self.agent_radius < lo,
            "door_width",
            f"narrowest door ({lo} m) must be wider than the agent (2 x {self.agent_radius} m)",
        )
        _require(
            0.5 < self.door_height <= self.wall_height,
            "door_height",
            "must be in (0.5, wall_height]",
        )
        _require(0 <= self.window_prob <= 1, "window_prob", "must be a probability")
        _require(0 <= self.column_prob <= 1, "column_prob", "must be a probability")
        a, b = self.furniture_per_room
        _require(0 <= a <= b, "furniture_per_room", "must satisfy 0 <= lo <= hi")
        _require(
            self.grid_spacing == 1.0, "grid_spacing", "only the 1 m SoundSpaces grid is supported"
        )
        _require(0 < self.agent_radius < 0.5, "agent_radius", "must be in (0, 0.5) m")
        _require(self.min_component_nodes >= 2, "min_component_nodes", "must be >= 2")
        _require(self.min_source_separation > 0, "min_source_separation", "must be > 0")
        lo, hi = self.far_start_range
        _require(0 <= lo <= hi, "far_start_range", "must satisfy 0 <= lo <= hi")
        _require(self.min_far_episodes >= 1, "min_far_episodes", "must be >= 1")
        _require(self.max_redraws >= 1, "max_redraws", "must be >= 1")


@dataclass(frozen=True)
class RenderConfig:
    """Egocentric views pre-rendered for every (node, heading) (DESIGN §2)."""

    width: int = 128
    height: int = 128
    hfov_deg: float = 90.0
    camera_height: float = 1.5
    max_depth: float = 20.0
    store_depth: bool = True

    def __post_init__(self) -> None:
        _require(8 <= self.width <= 1024, "width", "must be in [8, 1024] pixels")
        _require(8 <= self.height <= 1024, "height", "must be in [8, 1024] pixels")
        _require(10 <= self.hfov_deg < 170, "hfov_deg", "must be in [10, 170) degrees")
        _require(0 < self.camera_height, "camera_height", "must be > 0 m")
        _require(self.max_depth > 0, "max_depth", "must be > 0 m")


@dataclass(frozen=True)
class NetsConfig:
    """Which network widths (m2h_jax.nets presets) and conv formulation to use, and whether f_R
    starts as the identity on M~ (``refiner_residual``; **orig** False, the cpu and smoke
    training presets set it)."""

    preset: Literal["paper", "cpu", "smoke"] = "cpu"
    impl: Literal["fast", "plain"] = "fast"
    refiner_residual: bool = False

    def separator_key(self) -> dict:
        """The fields f_B / f_M depend on (f_R is not pretrained): what a separator run hashes."""
        return {k: v for k, v in dataclasses.asdict(self).items() if k != "refiner_residual"}


@dataclass(frozen=True)
class PretrainConfig:
    """Passive pretraining of f_B and f_M (paper supplement; Adam 5e-4, eps 1e-5, batch 64)."""

    steps: int = 3000
    batch_size: int = 64
    lr: float = 5e-4
    adam_eps: float = 1e-5
    chunk: int = 25  # updates per jitted call (one progress-bar tick)
    eval_every: int = 250
    eval_batches: int = 4
    ckpt_every: int = 500
    num_sources: int = 2
    # Share of each batch with the agent on the target's node, the near-target start (ours;
    # paper: 0, agent and sources placed at random). The rest are placed at random.
    near_fraction: float = 0.0
    seed: int = 0
    samples: int = 4  # val examples drawn as PNG and written as WAV at the end

    def __post_init__(self) -> None:
        _require(self.steps >= 1, "steps", "must be >= 1")
        _require(self.batch_size >= 2, "batch_size", "must be >= 2 (BatchNorm statistics)")
        _require(self.lr > 0, "lr", "must be > 0")
        _require(self.adam_eps > 0, "adam_eps", "must be > 0")
        _require(self.chunk >= 1, "chunk", "must be >= 1")
        _require(0.0 <= self.near_fraction <= 1.0, "near_fraction", "must be in [0, 1]")
        for name in ("steps", "eval_every", "ckpt_every"):
            _require(
                getattr(self, name) % self.chunk == 0,
                name,
                f"must be a multiple of chunk ({self.chunk})",
            )
        _require(self.eval_every >= 1, "eval_every", "must be >= 1")
        _require(self.eval_batches >= 1, "eval_batches", "must be >= 1")
        _require(self.ckpt_every >= 1, "ckpt_every", "must be >= 1")
        _require(self.num_sources in (2, 3), "num_sources", "must be 2 or 3")
        _require(0 <= self.samples <= 16, "samples", "must be in [0, 16]")


@dataclass(frozen=True)
class PPOConfig:
    """Policy training: PPO with cyclic f_R training (paper §3.3, supplement; DESIGN §7).

    Units: an *update* is one rollout of `rollout` steps over `num_envs` envs followed by one
    PPO update of the policy; a *cycle* is `cycle` (U) updates followed by U refiner updates on
    the cycle's stored rollouts (**orig**). A jitted chunk runs `chunk_cycles` cycles.
    """

    num_envs: int = 16
    rollout: int = 20  # paper: trajectory rollouts of 20 steps
    near_steps: int = 20  # T, near-target (paper)
    far_steps: int = 100  # T, far-target (paper)
    num_sources: int = 2
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.1  # orig clip_param
    clip_value_loss: bool = True  # orig (habitat PPO)
    normalize_advantage: bool = True  # orig
    epochs: int = 4
    minibatches: int = 1  # orig num_mini_batch; splits the env axis (GRU sequences kept whole)
    value_coef: float = 0.5
    # None: 0.01 for pi_Q, 0.2 for pi_N (paper supplement); a value applies to every policy
    entropy_coef: float | None = None
    # pi_N's (and the far/nav learners') own coefficient; wins over entropy_coef for them.
    # "nav_only": pi_Q never reads it, so a near run's folder does not depend on it
    # (policy_run_dir); "omit_default": at its default it is left out of every hash (runs
    # trained before it existed keep their folders).
    nav_entropy_coef: float | None = field(
        default=None, metadata={"hash": "omit_default", "nav_only": True}
    )
    # Far-target training starts within this range (m) of every source; unset: the world's
    # far_start_range. Validation and evaluation always use the world's range, so a run
    # trained on closer starts (a curriculum where the direction cue exists) is judged on the
    # task itself. omit_default as above; "far_only": no near-target run reads it (of any
    # learner), so no near run's folder depends on it.
    nav_start_range: tuple[float, float] | None = field(
        default=None, metadata={"hash": "omit_default", "nav_only": True, "far_only": True}
    )
    # > 0: pi_N (and the AV Navigator) also learn to predict the target's egocentric
    # direction (cos, sin) from their GRU state, weighted by this in the PPO loss: a
    # training-only goal descriptor (privileged: the simulator's geometry), never an input.
    # 0: the paper. omit_default, nav_only, far_only as above.
    nav_aux_coef: float = field(
        default=0.0, metadata={"hash": "omit_default", "nav_only": True, "far_only": True}
    )
    # A far-target run directory: pi_N (or the far learner) and its f_R start from that
    # run's latest checkpoint instead of random weights; Adam, the update count and the
    # linear lr decay start afresh (a warm start: a curriculum's next stage, or more updates
    # for a finished run). The path is part of this run's hash. nav_only, far_only and
    # omit_default as above.
    nav_init_from: str | None = field(
        default=None, metadata={"hash": "omit_default", "nav_only": True, "far_only": True}
    )
    lr: float = 1e-4
    # pi_N's (and the far/nav learners') own policy learning rate; unset: lr (the paper's
    # 1e-4 for every policy). nav_only and omit_default as nav_entropy_coef.
    nav_lr: float | None = field(default=None, metadata={"hash": "omit_default", "nav_only": True})
    refiner_lr: float = 5e-4
    adam_eps: float = 1e-5
    max_grad_norm: float = 0.5
    linear_decay: bool = True  # orig: lr and clip decay linearly to 0 over `updates`
    cycle: int = 6  # U
    refiner_epochs: int = 4  # orig (ppo_epoch): passes over the cycle's rollouts per update
    refiner_minibatches: int = 1  # orig num_mini_batch
    # 0: every stored step (orig); n > 0: each pass uses a random n of them (CPU budgets)
    refiner_batch: int = 0
    reward: Literal["l1", "nmse"] = "l1"  # L^R: paper L1, or orig normalized MSE
    terminal_coef: float = 10.0  # the -10 L^R_T term
    updates: int = 600  # PPO updates in total (env steps = updates * rollout * num_envs)
    chunk_cycles: int = 1  # cycles per jitted call
    eval_every: int = 60  # updates between val evaluations (multiple of the chunk)
    ckpt_every: int = 60  # updates between checkpoints (multiple of the chunk)
    seed: int = 0

    @property
    def chunk_updates(self) -> int:
        return self.cycle * self.chunk_cycles

    def __post_init__(self) -> None:
        _require(self.num_envs >= 2, "num_envs", "must be >= 2 (BatchNorm statistics of f_R)")
        _require(self.rollout >= 1, "rollout", "must be >= 1")
        for name in ("near_steps", "far_steps"):
            _require(
                getattr(self, name) % self.rollout == 0,
                name,
                f"must be a multiple of rollout ({self.rollout}): episodes end at rollout ends",
            )
        _require(self.num_sources in (2, 3), "num_sources", "must be 2 or 3")
        _require(0 < self.gamma <= 1, "gamma", "must be in (0, 1]")
        _require(0 <= self.gae_lambda <= 1, "gae_lambda", "must be in [0, 1]")
        _require(0 < self.clip < 1, "clip", "must be in (0, 1)")
        _require(self.epochs >= 1, "epochs", "must be >= 1")
        _require(self.minibatches >= 1, "minibatches", "must be >= 1")
        _require(
            self.num_envs % self.minibatches == 0,
            "minibatches",
            f"must divide num_envs ({self.num_envs})",
        )
        _require(self.value_coef >= 0, "value_coef", "must be >= 0")
        _require(self.nav_aux_coef >= 0, "nav_aux_coef", "must be >= 0 (0: no auxiliary head)")
        for name in ("entropy_coef", "nav_entropy_coef"):
            v = getattr(self, name)
            _require(v is None or v >= 0, name, "must be >= 0 (or null: the paper's value)")
        if self.nav_start_range is not None:
            lo, hi = self.nav_start_range
            _require(0 <= lo <= hi, "nav_start_range", "must satisfy 0 <= lo <= hi (or null)")
        for name in ("lr", "refiner_lr", "adam_eps", "max_grad_norm"):
            _require(getattr(self, name) > 0, name, "must be > 0")
        _require(self.nav_lr is None or self.nav_lr > 0, "nav_lr", "must be > 0 (or null: lr)")
        _require(self.cycle >= 1, "cycle", "must be >= 1")
        _require(self.refiner_epochs >= 1, "refiner_epochs", "must be >= 1")
        _require(self.refiner_minibatches >= 1, "refiner_minibatches", "must be >= 1")
        _require(self.refiner_batch >= 0, "refiner_batch", "must be >= 0")
        _require(self.terminal_coef >= 0, "terminal_coef", "must be >= 0")
        _require(self.chunk_cycles >= 1, "chunk_cycles", "must be >= 1")
        for name in ("updates", "eval_every", "ckpt_every"):
            v = getattr(self, name)
            _require(
                v >= 1 and v % self.chunk_updates == 0,
                name,
                f"must be a positive multiple of cycle * chunk_cycles ({self.chunk_updates})",
            )


@dataclass(frozen=True)
class PolicyEvalConfig:
    """Evaluation of the policies on the val split (curves during training, the final table)."""

    episodes: int = 64  # val episodes per evaluation (a multiple of ppo.num_envs)
    final_episodes: int = 128  # val episodes of the final table
    deterministic: bool = False  # argmax actions instead of sampling (orig samples)
    switch_step: int = 80  # T_N of the far-target composite policy (paper)
    # Refiner updates that adapt each baseline's own f_R (initialised from Move2Hear's) on its
    # own trajectories before the final table (paper: every agent trains its own f_R).
    baseline_refiner_updates: int = 24
    seed: int = 12345

    def __post_init__(self) -> None:
        _require(self.episodes >= 1, "episodes", "must be >= 1")
        _require(self.final_episodes >= 1, "final_episodes", "must be >= 1")
        _require(self.switch_step >= 0, "switch_step", "must be >= 0")
        _require(self.baseline_refiner_updates >= 0, "baseline_refiner_updates", "must be >= 0")


@dataclass(frozen=True)
class SoundSpacesConfig:
    """Train/evaluate on imported SoundSpaces 1.0 scenes instead of the procedural world.

    `root` is the folder `python -m m2h_jax.bake soundspaces --out` wrote (empty: use the
    procedural world); each split lists the imported scene names it uses.
    """

    root: str = ""
    train: tuple[str, ...] = ()
    val: tuple[str, ...] = ()
    test: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.root:
            for split in ("train", "val", "test"):
                _require(
                    len(getattr(self, split)) > 0,
                    split,
                    "list the imported scenes of this split (root is set)",
                )


@dataclass(frozen=True)
class Config:
    """The whole configuration tree. Sections are added here as the project grows."""

    world: WorldConfig = field(default_factory=WorldConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    sounds: SoundsConfig = field(default_factory=SoundsConfig)
    acoustics: AcousticsConfig = field(default_factory=AcousticsConfig)
    nets: NetsConfig = field(default_factory=NetsConfig)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    policy_eval: PolicyEvalConfig = field(default_factory=PolicyEvalConfig)
    soundspaces: SoundSpacesConfig = field(default_factory=SoundSpacesConfig)

    def __post_init__(self) -> None:
        _require(
            self.render.camera_height < self.world.wall_height,
            "render.camera_height",
            f"must be below the ceiling (world.wall_height={self.world.wall_height})",
        )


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
    key = key.strip()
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


def config_from_dict(data: dict | None, overrides: list[str] | tuple[str, ...] = ()) -> Config:
    data = json.loads(json.dumps(data or {}))  # deep copy of plain data
    for ov in overrides:
        apply_override(data, ov)
    return _build(Config, data)


def _merge(base: dict, top: dict) -> dict:
    """Deep-merge plain dicts: `top` wins."""
    out = dict(base)
    for k, v in top.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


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
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"{path}: config file not found")
        try:
            file_data = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as e:
            raise ConfigError(f"{path}: not valid YAML ({e})") from None
        if not isinstance(file_data, dict):
            raise ConfigError(f"{path}: top level must be a mapping of sections")
        data = _merge(data, file_data)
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


def _hash_view(obj: Any) -> Any:
    """to_dict, less the fields marked ``metadata={"hash": "omit_default"}`` that hold their
    default: a field added later then leaves the hashes of existing runs and banks as they were."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out = {}
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if f.metadata.get("hash") == "omit_default" and v == f.default:
                continue
            out[f.name] = _hash_view(v)
        return out
    if isinstance(obj, dict):
        return {k: _hash_view(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_hash_view(v) for v in obj]
    return json.loads(json.dumps(obj))


def config_hash(*sections: Any, extra: str = "") -> str:
    """A short stable hash of config sections (what a cached bank was baked from)."""
    blob = json.dumps([_hash_view(s) for s in sections], sort_keys=True) + extra
    return hashlib.sha256(blob.encode()).hexdigest()[:16]
