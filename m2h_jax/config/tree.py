"""The whole configuration tree: one frozen dataclass per section."""

from __future__ import annotations

from dataclasses import dataclass, field

from m2h_jax.config.acoustics import AcousticsConfig
from m2h_jax.config.nets import NetConfig
from m2h_jax.config.sounds import SoundsConfig
from m2h_jax.config.training import (
    NavConfig,
    PolicyEvalConfig,
    PPOConfig,
    PretrainConfig,
)
from m2h_jax.config.world import RenderConfig, WorldConfig
from m2h_jax.errors import require as _require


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
    nets: NetConfig = field(default_factory=NetConfig)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    # Hashed inside the ppo section as ppo.nav_<name> (where these options were first kept),
    # only when they differ from their defaults: the hashes of every existing run stay.
    nav: NavConfig = field(default_factory=NavConfig,
                           metadata={"hash": "fold", "into": "ppo", "prefix": "nav_"})
    policy_eval: PolicyEvalConfig = field(default_factory=PolicyEvalConfig)
    soundspaces: SoundSpacesConfig = field(default_factory=SoundSpacesConfig)

    def __post_init__(self) -> None:
        _require(
            self.render.camera_height < self.world.wall_height,
            "render.camera_height",
            f"must be below the ceiling (world.wall_height={self.world.wall_height})",
        )
