"""Our jitted env and the NumPy/SciPy reference env agree on the same episode."""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from m2h_jax.env import core
from m2h_jax.env.types import far_params

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.reference_env import RefBanks, ReferenceEnv, VectorReferenceEnv  # noqa: E402


def test_reference_env_matches_jitted_env(banks):
    params = far_params(num_sources=3)
    ref = ReferenceEnv(RefBanks.from_banks(banks), task="far", k=3, max_steps=100)
    reset = jax.jit(core.reset_with_info, static_argnums=1)
    step = jax.jit(core.step, static_argnums=3)
    obs, state, info = reset(jax.random.PRNGKey(7), params, banks)
    r = ref.set_episode(
        state.scene, state.node, state.heading, state.src_nodes, state.src_classes, state.src_clips
    )
    actions = [0, 0, 1, 0, 2, 2, 0, 0]
    for t in range(len(actions) + 1):
        np.testing.assert_allclose(np.asarray(obs.mix_mag), r["mix_mag"], rtol=1e-4, atol=2e-4)
        np.testing.assert_allclose(
            np.asarray(info["target_bin_mag"]), r["target_bin_mag"], rtol=1e-3, atol=2e-3
        )
        np.testing.assert_allclose(
            np.asarray(info["target_mono_mag"]), r["target_mono_mag"], rtol=1e-3, atol=1e-3
        )
        np.testing.assert_array_equal(np.asarray(obs.rgb), r["rgb"])
        assert int(obs.target_class) == r["target_class"]
        if t == len(actions):
            break
        obs, state, _, _, info = step(
            jax.random.PRNGKey(t), state, jnp.int32(actions[t]), params, banks
        )
        r, _ = ref.step(actions[t])
        assert (int(state.node), int(state.heading)) == (ref.state["node"], ref.state["heading"])


def test_reference_episode_rules_and_vector_runner(banks):
    rb = RefBanks.from_banks(banks)
    env = ReferenceEnv(rb, task="far", k=2, max_steps=5, seed=1)
    for _ in range(20):
        env.reset()
        s = env.state
        geo = rb.geodesic[s["scene"]]
        assert geo[s["src"][0], s["src"][1]] >= 8
        assert np.all((geo[s["node"], s["src"]] >= 4) & (geo[s["node"], s["src"]] <= 12))
    vec = VectorReferenceEnv(rb, batch=3, workers=2, task="near", k=2, max_steps=4)
    try:
        assert vec.run(2) == 6
    finally:
        vec.close()
