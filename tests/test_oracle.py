"""The near-target listening-pose oracle (m2h_jax.diagnostics.oracle): its start-pose scores
equal the env's own observation scored by the evaluation code, and its summary is checked by
hand."""

from __future__ import annotations

import jax
import numpy as np
from test_train_policy import NET, SMOKE, world  # noqa: F401  (module fixture)

from m2h_jax import dsp
from m2h_jax.agents import episodes as ev
from m2h_jax.config import load_config
from m2h_jax.diagnostics import oracle
from m2h_jax.env import core
from m2h_jax.rl import learners
from m2h_jax.rl import pretrain as pt

jax.config.update("jax_compilation_cache_dir", "/tmp/m2h_jax_test_cache")
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def test_start_pose_scores_match_the_observation(world):  # noqa: F811
    banks, seps = world
    env = learners.spec_from_config(load_config(None, SMOKE), "near", NET).env
    keys = jax.random.split(jax.random.PRNGKey(11), 3)
    k = 6
    res = jax.device_get(oracle.make_scorer(NET, env, k)(keys, seps, banks))
    obs, states, info = jax.vmap(core.reset_with_info, in_axes=(0, None, None))(keys, env, banks)
    assert res["mixture"].shape == (3, k, 4) and res["distance"].shape == (3, k)
    # Slot 0 is the start node; distances ascend and are the bank's geodesics.
    geo = np.asarray(banks.scenes.geodesic)
    for i in range(3):
        assert res["distance"][i, 0] == 0.0
        assert np.all(np.diff(res["distance"][i][res["valid"][i]]) >= 0)
        row = geo[int(states.scene[i]), int(states.node[i])]
        mask = np.asarray(banks.scenes.node_mask)[int(states.scene[i])]
        finite = np.sort(row[np.isfinite(row) & mask])
        np.testing.assert_allclose(res["distance"][i][res["valid"][i]], finite[:k])
    h = np.asarray(states.heading)
    at_start = lambda name: res[name][np.arange(3), 0, h]  # noqa: E731
    mix = jax.device_get(ev.mixture_metrics(states, banks))["si_sdr"]
    np.testing.assert_allclose(at_start("mixture"), mix, rtol=1e-4, atol=1e-3)
    # f_M on the env's own observation at the start pose.
    batch = pt.PassiveBatch(mix_log1p=obs.mix_mag, target_class=obs.target_class,
                            target_bin_mag=info["target_bin_mag"],
                            target_mono_mag=info["target_mono_mag"],
                            target_mono_phase=info["target_mono_phase"],
                            mix_bin_mag=info["mix_bin_mag"])  # fmt: skip
    _, mono = pt.predict_batch(NET, seps, batch)
    want = dsp.separation_metrics(mono, info["target_mono_mag"], info["target_mono_phase"],
                                  stft_kind="orig")["si_sdr"]  # fmt: skip
    np.testing.assert_allclose(at_start("f_M"), np.asarray(want), rtol=1e-3, atol=1e-2)


def test_summary_by_hand():
    # Two episodes, three nodes at 0, 1 and 2 m, four headings.
    s = np.full((2, 3, 4), 0.0)
    s[0, 0] = [1, 2, 3, 4]  # ep 0: best heading on the start node is 3 (4 dB)
    s[0, 1, 0] = 6  # a node 1 m away is better still
    s[1, 0] = [5, 0, 0, 0]  # ep 1: the start pose itself is best everywhere...
    s[1, 2, 2] = 9  # ...except a node 2 m away, which is invalid
    r = {"mixture": s, "f_M": s - 1, "distance": np.array([[0.0, 1, 2], [0.0, 1, 2]]),
         "valid": np.array([[True, True, True], [True, True, False]]),
         "start_heading": np.array([1, 0])}  # fmt: skip
    out = oracle.summarize(r, radii=(0.0, 1.0, 2.0))
    m = out["mixture"]
    assert out["episodes"] == 2
    assert m["start"] == (2 + 5) / 2
    assert m["best_within_0m"] == (4 + 5) / 2 and m["moved_within_0m"] == 0
    assert m["best_within_1m"] == (6 + 5) / 2 and m["moved_within_1m"] == 0.5
    assert m["best_within_2m"] == (6 + 5) / 2 and m["gain_within_2m"] == (4 + 0) / 2
    assert out["f_M"]["start"] == m["start"] - 1
    assert "best ≤ 1 m" in oracle.to_markdown(out, radii=(0.0, 1.0, 2.0))
