"""Calibration statistics (m2h_jax.diagnostics.calibrate): the oracle gain, its cross-validated
form and the distance bands by hand; both cue probes' rows, `enough` and the targets on
synthetic walks; on the tiny world, the jitted collectors against the env's own observation
scored by the evaluation code."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from test_train_policy import NET, SMOKE, world  # noqa: F401  (module fixture)

from m2h_jax import dsp
from m2h_jax.agents import episodes as ev
from m2h_jax.config import load_config
from m2h_jax.diagnostics import calibrate as cal
from m2h_jax.diagnostics import collectors as col
from m2h_jax.diagnostics import cue_probe, interaural, oracle
from m2h_jax.env import core
from m2h_jax.env.types import EnvParams
from m2h_jax.rl import learners
from m2h_jax.rl import pretrain as pt

jax.config.update("jax_compilation_cache_dir", "/tmp/m2h_jax_test_cache")
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def _oracle_case():
    # One episode, three nodes at 0, 1.5 and 2.5 m; the agent starts facing heading 2.
    s = np.zeros((1, 3, 4))
    s[0, 0] = [1.0, 2.0, 3.0, 0.5]  # start node; start pose (heading 2) scores 3 dB
    s[0, 1, 3] = 5.0  # the best pose within 2 m: node 1, heading 3
    s[0, 2, 0] = 9.0  # better still, but 2.5 m away
    dist = np.array([[0.0, 1.5, 2.5]])
    valid = np.ones((1, 3), bool)
    return s, dist, valid, np.array([2])


def test_oracle_gain_one_pose_by_hand():
    s, dist, valid, head = _oracle_case()
    assert cal.best_pose(s, dist, valid, 2.0)[0] == 1 * 4 + 3
    assert cal.oracle_gain(s, s, dist, valid, head, 2.0) == 5.0 - 3.0
    assert cal.oracle_gain(s, s, dist, valid, head, 3.0) == 9.0 - 3.0
    # An invalid node is never chosen, however well it scores.
    assert cal.oracle_gain(s, s, dist, np.array([[True, False, True]]), head, 2.0) == 0.0
    # Cross-validated: the pose chosen on draw a, scored on draw b (start 2, chosen pose 1).
    b = np.zeros_like(s)
    b[0, 0, 2], b[0, 1, 3] = 2.0, 1.0
    assert cal.oracle_gain(s, b, dist, valid, head, 2.0) == 1.0 - 2.0


def test_bands():
    d = np.array([0.0, 0.5, 0.99, 1.0, 3.9, 11.0, 12.0])
    v = np.array([1.0, 2.0, 3.0, -1.0, 4.0, 6.0, 100.0])
    rows = cal.by_band(d, v, cal.DISTANCE_BANDS)
    assert [r["n"] for r in rows] == [3, 1, 1, 0, 1]  # 12.0 is outside [8, 12)
    assert rows[0]["mean_db"] == 2.0 and rows[1]["mean_db"] == -1.0
    assert rows[3]["mean_db"] is None


def _walk_records(rng, walk_distance: list[float], steps: int) -> dict:
    """Walks (rows as make_walk_collector flattens them) at fixed distances, whose frame says
    the best direction (+3 in band `best_dir` of both ears)."""
    n = len(walk_distance)
    best = rng.integers(0, 4, steps * n)
    f = rng.normal(size=(steps * n, 16, 2))
    f[:, :4] += 3.0 * np.eye(4)[best][:, :, None]
    return {"b_sep": f, "best_dir": best, "action": rng.integers(0, 3, steps * n),
            "walk": np.tile(np.arange(n), steps), "t": np.repeat(np.arange(steps), n),
            "distance": np.tile(walk_distance, steps)}  # fmt: skip


def test_cue_rows_enough_and_the_reported_delta_entry(tmp_path):
    # 30 walks of 30 steps at 5 m, 10 at 7 m (300 steps: enough steps, too few walks), none
    # farther.
    rng = np.random.default_rng(0)
    d = [5.0] * 30 + [7.0] * 10
    train, val = _walk_records(rng, d, 30), _walk_records(rng, d, 30)
    frame, delta = cal.cue_accuracy(train, val), cal.cue_accuracy(train, val, "delta")
    keys = {"lo", "hi", "n", "walks", "accuracy", "chance", "lower_95", "margin_lower_95",
            "above_chance", "enough", "interval"}  # fmt: skip
    assert set(frame[0]) == set(delta[0]) == keys
    assert [(r["n"], r["walks"]) for r in frame] == [(900, 30), (300, 10), (0, 0), (0, 0)]
    assert [(r["n"], r["walks"]) for r in delta] == [(870, 30), (290, 10), (0, 0), (0, 0)]
    for rows in (frame, delta):
        assert rows[0]["enough"] and not rows[1]["enough"] and "accuracy" not in rows[2]
        assert rows[0]["above_chance"] and rows[1]["above_chance"]
        assert rows[0]["lower_95"] > 0.9 and rows[0]["margin_lower_95"] > 0.5
    s = {"oracle_gain_2m_db": {"f_M_cross_validated": 1.2}, "near_minus_far_stand_db": 3.0,
         "far_stand_db": 0.0, "far_cue_accuracy_by_distance": frame,
         "far_cue_delta_accuracy_by_distance": delta,
         "separator_minus_mixture_db_by_band": [{"lo": 0.0, "hi": 1.0, "n": 5, "mean_db": 1.0}]}
    t = cal.check_targets(s)
    assert t["far_cue_above_chance"] == {"value": [True, True, False, False],
                                         "target": cal.TARGETS["far_cue_above_chance"],
                                         "met": False}  # fmt: skip
    assert t[cal.DELTA_ENTRY]["value"] == [True, True, False, False]
    assert t[cal.DELTA_ENTRY]["met"] is None and set(t) == {*cal.TARGETS, cal.DELTA_ENTRY}
    assert t["oracle_gain_2m_db (cross-validated f_M)"]["met"]
    assert cal.plot(tmp_path / "cal.png", s).stat().st_size > 0


def _fm_at(states, banks, seps, net):
    """f_M's SI-SDR at each state's pose from the env's own observation (predict_batch)."""
    keys = jax.random.split(jax.random.PRNGKey(0), states.node.shape[0])
    obs, info = jax.vmap(core.observe, in_axes=(0, 0, None, None))(
        keys, states, EnvParams(), banks)  # fmt: skip
    batch = pt.PassiveBatch(mix_log1p=obs.mix_mag, target_class=obs.target_class,
                            target_bin_mag=info["target_bin_mag"],
                            target_mono_mag=info["target_mono_mag"],
                            target_mono_phase=info["target_mono_phase"],
                            mix_bin_mag=info["mix_bin_mag"])  # fmt: skip
    _, mono = pt.predict_batch(net, seps, batch)
    return np.asarray(dsp.separation_metrics(mono, info["target_mono_mag"],
                                             info["target_mono_phase"], stft_kind="orig")
                      ["si_sdr"])  # fmt: skip


def test_oracle_pose_and_clip_redraw_on_the_tiny_world(world):  # noqa: F811
    banks, seps = world
    env = learners.spec_from_config(load_config(None, SMOKE), "near", NET).env
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    k = 6
    res = jax.device_get(col.make_oracle_scorer(NET, env, k)(keys, seps, banks))
    assert res["f_M_b"].shape == (2, k, 4)
    pick = cal.best_pose(res["f_M"], res["distance"], res["valid"], 2.0)
    # Rebuild each episode and score the chosen pose through the env's observation.
    k_ep = jax.vmap(lambda kk: jax.random.split(kk)[0])(keys)
    _, states, _ = jax.vmap(core.reset_with_info, in_axes=(0, None, None))(k_ep, env, banks)
    nodes = jax.vmap(lambda st: oracle.nearest_nodes(banks, st.scene, st.node, k)[0])(states)
    chosen = states.replace(node=nodes[jnp.arange(2), pick // 4].astype(jnp.int32),
                            heading=jnp.asarray(pick % 4, jnp.int32))  # fmt: skip
    want = _fm_at(chosen, banks, seps, NET)
    got = res["f_M"].reshape(2, -1)[np.arange(2), pick]
    np.testing.assert_allclose(got, want, rtol=1e-3, atol=1e-2)
    # The target alone at that pose: the env's mixture with the distractor's clip silenced.
    silent = chosen.replace(src_spec=chosen.src_spec.at[:, 1:].set(0.0))
    alone = jax.device_get(ev.mixture_metrics(silent, banks))["si_sdr"]
    got = res["target_alone"].reshape(2, -1)[np.arange(2), pick]
    np.testing.assert_allclose(got, alone, rtol=1e-4, atol=1e-3)
    # The second draw keeps scene, sources, classes and pose and changes the clips.
    k_clip = jax.vmap(lambda kk: jax.random.split(kk)[1])(keys)
    redrawn = jax.vmap(col.redraw_clips, in_axes=(0, 0, None, None))(k_clip, states, env, banks)
    np.testing.assert_array_equal(redrawn.src_classes, states.src_classes)
    np.testing.assert_array_equal(redrawn.src_nodes, states.src_nodes)
    assert np.any(np.asarray(redrawn.src_clips) != np.asarray(states.src_clips))
    labels = np.asarray(banks.sounds.label)[np.asarray(redrawn.src_clips)]
    np.testing.assert_array_equal(labels, states.src_classes)


def test_stand_and_walk_records_on_the_tiny_world(world):  # noqa: F811
    banks, seps = world
    env = learners.spec_from_config(load_config(None, SMOKE), "far", NET).env.replace(
        max_steps=3)  # fmt: skip
    n = 2
    key = jax.random.PRNGKey(5)
    out = jax.device_get(col.make_agent_runner(NET, env, ("stand", "random"), n)(key, seps, banks))
    k_reset = jax.random.split(key)[0]
    _, states = jax.vmap(core.reset, in_axes=(0, None, None))(
        jax.random.split(k_reset, n), env, banks)  # fmt: skip
    # Stand In-Place ends where it started: f_M at the last step is f_M at the start pose.
    np.testing.assert_allclose(out["stand"], _fm_at(states, banks, seps, NET), rtol=1e-3,
                               atol=1e-2)  # fmt: skip
    assert out["random"].shape == (n,)

    # Sources 0.3 m east of their nodes, at 1.2 m: the distance is from there, not the node.
    xy = np.asarray(banks.scenes.node_xy)
    src_xyz = np.concatenate([xy + [0.3, 0.0], np.full(xy.shape[:2] + (1,), 1.2)], -1)
    recs = jax.device_get(col.make_walk_collector(NET, env, n, 2, 1.5)(
        key, seps, banks, jnp.asarray(src_xyz, jnp.float32)))  # fmt: skip
    assert recs["f_M_db"].shape == (2, n)
    np.testing.assert_array_equal(recs["walk"], [[0, 1], [0, 1]])
    np.testing.assert_array_equal(recs["t"], [[0, 0], [1, 1]])
    assert recs["action"].shape == (2, n) and np.all((recs["action"] >= 0) & (recs["action"] < 3))
    k0 = jax.random.split(key)[0]
    _, states = jax.vmap(core.reset, in_axes=(0, None, None))(
        jax.random.split(k0, n), env, banks)  # fmt: skip
    for i in range(n):  # step 0 by hand: the 3-D distance from the target source to the ears
        sc, node, src = int(states.scene[i]), int(states.node[i]), int(states.src_nodes[i, 0])
        d = np.hypot(np.linalg.norm(xy[sc, src] + [0.3, 0.0] - xy[sc, node]), 1.2 - 1.5)
        assert abs(recs["distance_3d"][0, i] - d) < 1e-5
    np.testing.assert_allclose(recs["f_M_db"][0], _fm_at(states, banks, seps, NET), rtol=1e-3,
                               atol=1e-2)  # fmt: skip
    mix = jax.device_get(ev.mixture_metrics(states, banks))["si_sdr"]
    np.testing.assert_allclose(recs["mixture_db"][0], mix, rtol=1e-4, atol=1e-3)
    # The target alone is the env's mixture with the distractor's clip silenced (SI-SDR is
    # scale-invariant, so the mean of target and silence scores as the target itself).
    silent = states.replace(src_spec=states.src_spec.at[:, 1:].set(0.0))
    alone = jax.device_get(ev.mixture_metrics(silent, banks))["si_sdr"]
    np.testing.assert_allclose(recs["target_alone_db"][0], alone, rtol=1e-4, atol=1e-3)
    assert np.all(recs["target_alone_db"][0] > recs["mixture_db"][0])
    # The interaural features of the env's own binaural mixture and of the target alone.
    waves = jax.vmap(lambda s: core.binaural_sources(s, banks))(states)  # [n, k, 2, L]
    for key, wave in (("mixture", waves.mean(1)), ("target_alone", waves[:, 0])):
        spec = dsp.stft(wave)
        np.testing.assert_allclose(recs[f"{key}_interaural"][0],
                                   interaural.interaural_features(spec), rtol=1e-3, atol=1e-4)
    np.testing.assert_allclose(recs["target_alone"][0], cue_probe.band_log_power(
        dsp.to_channels_last(jnp.abs(dsp.stft(waves[:, 0])))), rtol=1e-4, atol=1e-4)


def test_cue_rows_by_features_read_their_own_records():
    """The by-features probe reads each record it names: a direction coded in the target
    alone's interaural features only is found there and nowhere else."""
    rng = np.random.default_rng(4)
    d = [5.0] * 30
    train, val = _walk_records(rng, d, 30), _walk_records(rng, d, 30)
    for r in (train, val):
        m = len(r["distance"])
        for key in ("mixture", "target_alone"):
            r[key] = rng.normal(size=(m, 16, 2))
            r[f"{key}_interaural"] = rng.normal(size=(m, interaural.N_FEATURES))
        r["b_sep"] = rng.normal(size=(m, 16, 2))
        r["target_alone_interaural"][:, 40:44] += 3.0 * np.eye(4)[r["best_dir"]]  # the cue
    acc = {(k, kind): cal.cue_accuracy(train, val, kind, key=k)[0]["accuracy"]
           for k in ("mixture", "target_alone") for kind in ("frame", "interaural")}
    assert acc[("target_alone", "interaural")] > 0.8  # chance: about 0.25
    assert max(v for k, v in acc.items() if k != ("target_alone", "interaural")) < 0.5
