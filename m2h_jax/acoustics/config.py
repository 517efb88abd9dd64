"""Config section for the acoustics bake and run-time binaural synthesis (DESIGN §3)."""

from __future__ import annotations

from dataclasses import dataclass

from m2h_jax.errors import require as _require


@dataclass(frozen=True)
class AcousticsConfig:
    """Geometric-acoustics bake and binaural rendering settings."""

    sample_rate: int = 16000
    max_order: int = 2

    def __post_init__(self) -> None:
        _require(self.sample_rate == 16000, "sample_rate", "only 16000 Hz is supported")
        _require(0 <= self.max_order <= 6, "max_order", "must be in [0, 6]")
