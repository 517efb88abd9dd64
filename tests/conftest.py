"""Shared fixtures: a tiny baked world, a tiny synthetic sound bank, sparse dense RIRs
(m2h_jax.data.synthetic_banks, which the benchmarks use too)."""

from __future__ import annotations

import jax
import pytest

from m2h_jax.data import SYNTHETIC_WORLD, synthetic_banks

TINY = list(SYNTHETIC_WORLD)


@pytest.fixture(scope="module")
def banks():
    """Env banks: 2 tiny scenes, sparse random binaural RIRs, 108 tonal+noise clips."""
    return jax.device_put(synthetic_banks())
