"""The far-target direction-cue probe (m2h_jax.eval.diagnostics.cue_probe): labels against a hand
computation on the fixture world, band powers against numpy, the probe's logistic regression
against scikit-learn's, and the summary on synthetic data with a planted cue."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from test_train_policy import NET, SMOKE, world  # noqa: F401  (module fixture)

from m2h_jax.config import load_config
from m2h_jax.env import core
from m2h_jax.eval.diagnostics import cue_probe as cp
from m2h_jax.eval.diagnostics import oracle
from m2h_jax.rl import learners

jax.config.update("jax_compilation_cache_dir", "/tmp/m2h_jax_test_cache")
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def test_labels_by_hand_and_collector(world):  # noqa: F811
    banks, seps = world
    env = learners.spec_from_config(load_config(None, SMOKE), "far", NET).env
    keys = jax.random.split(jax.random.PRNGKey(3), 6)
    _, st = jax.vmap(core.reset, in_axes=(0, None, None))(keys, env, banks)
    lab = jax.device_get(cp.direction_labels(st, banks))
    sc = jax.device_get(banks.scenes)
    for i in range(6):
        s, node, h, tgt = (int(st.scene[i]), int(st.node[i]), int(st.heading[i]),
                           int(st.src_nodes[i, 0]))  # fmt: skip
        assert lab["distance"][i] == sc.geodesic[s, node, tgt]
        dx, dy = sc.node_xy[s, tgt] - sc.node_xy[s, node]
        # rotate the target's offset into the agent's frame: x forward, y to the left
        c, n = np.cos(h * np.pi / 2), np.sin(h * np.pi / 2)
        fwd, left = c * dx + n * dy, -n * dx + c * dy
        np.testing.assert_allclose(lab["azimuth"][i], np.arctan2(left, fwd), atol=1e-5)
        d = [sc.geodesic[s, sc.next_node[s, node, (h + o) % 4], tgt] for o in range(4)]
        assert lab["best_dir"][i] == int(np.argmin(d))
    recs = jax.device_get(cp.make_collector(NET, env, 4, 3)(jax.random.PRNGKey(0), seps, banks))
    assert recs["b_sep"].shape == (3, 4, cp.N_BANDS, 2)
    assert recs["mixture"].shape == (3, 4, cp.N_BANDS, 2)
    assert recs["best_dir"].shape == (3, 4) and np.all(np.isfinite(recs["b_sep"]))
    share = recs["onset_share_db"]
    assert share.shape == (3, 4) and np.all(share <= 1e-4) and np.all(share > -60)


def test_band_log_power_matches_numpy():
    mag = np.random.default_rng(0).random((2, 512, 32, 2)).astype(np.float32)
    got = np.asarray(cp.band_log_power(jnp.asarray(mag)))
    want = np.log(np.stack([(mag[:, 32 * b : 32 * (b + 1)] ** 2).mean(axis=(1, 2))
                            for b in range(16)], axis=1) + 1e-8)  # fmt: skip
    np.testing.assert_allclose(got, want, rtol=1e-5)


def test_logistic_regression_agrees_with_sklearn():
    from sklearn.linear_model import LogisticRegression
    from sklearn.preprocessing import StandardScaler

    rng = np.random.default_rng(1)
    x = rng.normal(size=(600, 5))
    w = rng.normal(size=(5, 3))
    y = np.argmax(x @ w + rng.gumbel(size=(600, 3)), axis=1)
    model = cp.fit_logistic(x, y, 3, l2=1e-4)
    xs = StandardScaler().fit_transform(x)
    ref = LogisticRegression(C=1e4, max_iter=5000).fit(xs, y)
    agree = np.mean(cp.predict(model, x) == ref.predict(xs))
    assert agree > 0.97, agree
    assert np.mean(cp.predict(model, x) == y) > 0.6


def test_probe_finds_a_planted_cue_only_where_it_is():
    rng = np.random.default_rng(2)

    def split(n):
        dist = rng.uniform(0.5, 12.0, n)
        az = rng.uniform(-np.pi, np.pi, n)
        best = rng.integers(0, 4, n)
        near = dist < 4.0
        f = rng.normal(size=(n, 16, 2))
        # near the target: ILD follows sin(az), and the level says the best direction
        f[:, :, 0] += np.where(near, 3 * np.sin(az), 0)[:, None]
        f[:, :4, :] += np.where(near[:, None], 3 * np.eye(4)[best], 0)[:, :, None]
        return {"b_sep": f, "mixture": rng.normal(size=(n, 16, 2)), "distance": dist,
                "azimuth": az, "best_dir": best, "onset_share_db": -dist}  # fmt: skip

    res = cp.probe(split(4000), split(4000), bins=((0.0, 4.0), (4.0, 99.0)))
    near, far = res["b_sep"]
    assert near["corr_ild_sin_az"] > 0.9 and abs(far["corr_ild_sin_az"]) < 0.1
    assert near["lr_acc"] > 0.9 and far["lr_acc"] < 0.6
    assert near["dir_acc"] > 0.8 and far["dir_acc"] < 0.35
    assert all(r["lr_acc"] < 0.6 for r in res["mixture"])
    lo_share, hi_share = res["onset_share_db"]
    assert -4.0 < lo_share["median"] < -1.0 and hi_share["median"] < -6.0
    md = cp.to_markdown(res)
    assert "B~ (f_B)" in md and ">= 4 m" in md and "Onset share" in md


def test_onset_share_by_hand():
    rir = np.zeros((2, 1000), np.float32)
    rir[0, 50] = 0.05  # below -20 dB of the peak: not the onset
    rir[0, 100], rir[1, 102] = 1.0, 0.5  # the first arrival, both ears
    rir[:, 300:400] = 0.1  # a tail
    early = 1.0 + 0.25
    total = early + 0.05**2 + 2 * 100 * 0.01
    got = float(cp.onset_share_db(jnp.asarray(rir)))
    np.testing.assert_allclose(got, 10 * np.log10(early / total), atol=1e-4)
    # a 1-sample window keeps only the left ear's arrival
    got1 = float(cp.onset_share_db(jnp.asarray(rir), window=1))
    np.testing.assert_allclose(got1, 10 * np.log10(1.0 / total), atol=1e-4)
    # a lone impulse is all onset
    one = np.zeros((2, 64), np.float32)
    one[1, 7] = 2.0
    np.testing.assert_allclose(float(cp.onset_share_db(jnp.asarray(one))), 0.0, atol=1e-5)


def test_command_lines_refuse_bad_counts(capsys):
    assert cp.main(["--steps", "0"]) == 2
    assert "--steps: must be >= 1, got 0" in capsys.readouterr().err
    assert oracle.main(["--batch", "-1"]) == 2
    assert "--batch: must be >= 1, got -1" in capsys.readouterr().err
