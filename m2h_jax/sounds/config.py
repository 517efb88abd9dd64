"""Config section for the sound bank (DESIGN §4). Owned by the sounds package."""

from __future__ import annotations

from dataclasses import dataclass

from m2h_jax.errors import require as _require


@dataclass(frozen=True)
class SoundsConfig:
    """The default synthesized sound bank: 10 speakers, music, background."""

    seed: int = 0
    clips_per_class: int = 300

    def __post_init__(self) -> None:
        _require(self.clips_per_class >= 3, "clips_per_class", "must be >= 3")
