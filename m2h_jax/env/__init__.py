"""The jitted environment (run half): `reset`, `step`, named state/params, gymnax wrapper."""

from m2h_jax.env.core import observe, reset, reset_with_info, step, transition
from m2h_jax.env.types import (
    NUM_ACTIONS,
    Banks,
    EnvParams,
    EnvState,
    Observation,
    far_params,
    make_banks,
    near_params,
)

__all__ = [
    "NUM_ACTIONS",
    "Banks",
    "EnvParams",
    "EnvState",
    "Observation",
    "far_params",
    "make_banks",
    "near_params",
    "observe",
    "reset",
    "reset_with_info",
    "step",
    "transition",
]
