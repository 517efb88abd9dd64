"""The far-target direction-cue probe (m2h_jax.diagnostics.cue_probe): labels and the walk
bookkeeping against a hand computation on the fixture world, band powers against numpy, the
probe's logistic regression against scikit-learn's, the summary on synthetic data with a
planted cue; the bootstrap over walks (diagnostics.walks) and the delta features by hand, and
synthetic walks whose label only the change between steps carries."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats as sps
from test_train_policy import NET, SMOKE, world  # noqa: F401  (module fixture)

from m2h_jax.config import load_config
from m2h_jax.diagnostics import cue_probe as cp
from m2h_jax.diagnostics import oracle, walks
from m2h_jax.env import core
from m2h_jax.env.types import NUM_ACTIONS, TURN_RIGHT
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
    # Episodes of 2 steps walked for 3: core.step does not reset at `done`, so env i's records
    # stay one walk (id i) and t counts on.
    collect = cp.make_collector(NET, env.replace(max_steps=2), 4, 3)
    recs = jax.device_get(collect(jax.random.PRNGKey(0), seps, banks))
    np.testing.assert_array_equal(recs["walk"], np.tile(np.arange(4), (3, 1)))
    np.testing.assert_array_equal(recs["t"], np.repeat(np.arange(3)[:, None], 4, 1))
    # The action beside step i's observation is the one drawn in that step of the scan (the
    # collector's key stream), i.e. the one that took the walk from step i to step i + 1.
    scan_keys = jax.random.split(jax.random.split(jax.random.PRNGKey(0))[1], 3)
    for i in range(3):
        drawn = jax.random.randint(jax.random.split(scan_keys[i])[0], (4,), 0, NUM_ACTIONS)
        np.testing.assert_array_equal(recs["action"][i], drawn)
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
                "azimuth": az, "best_dir": best, "onset_share_db": -dist,
                "walk": np.arange(n) // 20}  # fmt: skip

    res = cp.probe(split(4000), split(4000), bins=((0.0, 4.0), (4.0, 99.0)))
    near, far = res["b_sep"]
    assert near["corr_ild_sin_az"] > 0.9 and abs(far["corr_ild_sin_az"]) < 0.1
    assert near["lr_acc"] > 0.9 and far["lr_acc"] < 0.6
    assert near["dir_acc"] > 0.8 and far["dir_acc"] < 0.35
    assert near["dir_margin_lower_95"] > 0.4 and far["dir_margin_lower_95"] < 0
    assert near["lr_margin_lower_95"] > 0.3 and far["lr_margin_lower_95"] < 0
    assert near["walks"] > 150 and near["dir_lower_95"] < near["dir_acc"]
    assert all(r["lr_acc"] < 0.6 for r in res["mixture"])
    lo_share, hi_share = res["onset_share_db"]
    assert -4.0 < lo_share["median"] < -1.0 and hi_share["median"] < -6.0
    md = cp.to_markdown(res)
    assert "B~ (f_B)" in md and ">= 4 m" in md and "Onset share" in md
    assert f"| {near['n']} ({near['walks']}) |" in md and "bootstrap over walks" in md
    few = dict(near, walks=walks.MIN_WALKS - 1)  # a band of too few walks is marked
    assert f"{near['dir_margin_lower_95']:+.3f} |" in md and "*" not in md.split("\n", 3)[3]
    assert f"{near['dir_margin_lower_95']:+.3f}* |" in cp.to_markdown({**res, "b_sep": [few]})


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


# --------------------------------------------------------------------------------------------
# Intervals by walk and the delta probe (diagnostics.walks, cue_probe.delta_features)
# --------------------------------------------------------------------------------------------


def test_bootstrap_of_identical_walks_has_zero_width():
    # Five walks with the same steps: every resample is the sample itself.
    correct = np.tile([True, False, True], 5)
    label = np.tile([0, 1, 1], 5)
    b = walks.bootstrap_over_walks(correct, label, np.repeat(np.arange(5), 3), 4)
    assert b["walks"] == 5
    assert b["accuracy"] == b["lower_95"] == b["upper_95"] == 2 / 3
    assert b["chance"] == 2 / 3 and b["margin_lower_95"] == b["margin_upper_95"] == 0.0


def test_bootstrap_of_two_walks_by_hand():
    # Walk 7: 3 steps of class 0, all right; walk 2: 1 step of class 1, wrong. A resample holds
    # {7, 7} (p 1/4: accuracy 1, chance 1), {7, 2} (p 1/2: 3/4, 3/4) or {2, 2} (p 1/4: 0, 1).
    correct, label, walk = np.array([1, 1, 1, 0]), np.array([0, 0, 0, 1]), np.array([7, 7, 7, 2])
    hits, counts = walks.walk_totals(correct, label, walk, 2)  # walks in sorted order: 2, 7
    np.testing.assert_array_equal(hits, [0, 3])
    np.testing.assert_array_equal(counts, [[0, 1], [3, 0]])
    acc, chance = walks.resampled_rates(hits, counts, np.array([[0, 2], [1, 1], [2, 0]]))
    np.testing.assert_allclose(acc, [1, 0.75, 0])
    np.testing.assert_allclose(chance, [1, 0.75, 1])
    b = walks.bootstrap_over_walks(correct, label, walk, 2)
    assert b["accuracy"] == 0.75  # step-weighted, not the mean of the walks' 1 and 0
    assert b["chance"] == 0.75
    assert (b["lower_95"], b["upper_95"]) == (0.0, 1.0)
    assert (b["margin_lower_95"], b["margin_upper_95"]) == (-1.0, 0.0)


def test_bootstrap_is_wide_when_a_walk_agrees_with_itself_and_binomial_when_not():
    rng = np.random.default_rng(4)
    walk = np.repeat(np.arange(40), 25)
    label = rng.integers(0, 2, 1000)
    cp_width = np.diff(sps.binomtest(500, 1000).proportion_ci(0.95, method="exact"))[0]
    # Every step of a walk right or every step wrong: 40 samples, not 1,000.
    agree = walks.bootstrap_over_walks(np.repeat(rng.random(40) < 0.5, 25), label, walk, 2)
    assert agree["upper_95"] - agree["lower_95"] > 3 * cp_width
    # Independent steps: the walks change nothing and the interval is the binomial one.
    alone = walks.bootstrap_over_walks(rng.random(1000) < 0.5, label, walk, 2)
    assert 0.8 < (alone["upper_95"] - alone["lower_95"]) / cp_width < 1.25


def test_predecessors_on_the_flattened_layout():
    # Records [steps=3, n_envs=2] flattened: row = step * 2 + env.
    walk, t = np.tile([0, 1], 3), np.repeat([0, 1, 2], 2)
    np.testing.assert_array_equal(walks.predecessors(walk, t), [-1, -1, 0, 1, 2, 3])
    perm = np.array([4, 1, 5, 0, 3, 2])  # any order of the rows
    prev = walks.predecessors(walk[perm], t[perm])
    np.testing.assert_array_equal(prev, [5, -1, 4, -1, 1, 3])
    # A gap in t is no predecessor; a (walk, t) twice is a bookkeeping error.
    np.testing.assert_array_equal(walks.predecessors(np.zeros(2, int), np.array([0, 2])),
                                  [-1, -1])  # fmt: skip
    with pytest.raises(ValueError, match="twice"):
        walks.predecessors(np.zeros(2, int), np.zeros(2, int))


def test_delta_features_by_hand():
    # 2 walks x 3 steps as a collector flattens them (row = step * 2 + env). Band b of the left
    # ear holds a + b, the right ear r; the walks' levels differ by far, so a difference taken
    # across walks would show.
    a = np.array([[0.0, 10.0], [1.0, 20.0], [3.0, 40.0]]).ravel()
    r = np.array([[0.0, 100.0], [0.5, 100.0], [0.5, 90.0]]).ravel()
    bands = np.arange(16.0)
    f = np.stack([a[:, None] + bands, np.broadcast_to(r[:, None], (6, 16))], axis=-1)
    action = np.array([[0, 2], [1, 0], [2, 1]]).ravel()  # taken after each step's observation
    x, rows = cp.delta_features(f, action, np.tile([0, 1], 3), np.repeat([0, 1, 2], 2))
    np.testing.assert_array_equal(rows, [2, 3, 4, 5])  # the first steps (rows 0, 1) left out
    # row: (change of a, change of r, the action from the step before)
    by_hand = {2: (1.0, 0.5, 0), 3: (10.0, 0.0, 2), 4: (2.0, 0.0, 1), 5: (20.0, -10.0, 0)}
    assert x.shape == (4, 32 + 3 + 3 * 50)
    for j, row in enumerate(rows):
        da, dr, move = by_hand[row]
        frame = np.concatenate([a[row] + bands - r[row], (a[row] + bands + r[row]) / 2])
        change = np.concatenate([np.tile([da, dr], 16), [da, dr], np.full(16, da - dr)])
        gated = np.zeros((3, 50))
        gated[move] = change
        want = np.concatenate([frame, np.eye(3)[move], gated.ravel()])
        np.testing.assert_allclose(x[j], want, atol=1e-12)


def _change_walks(rng, n_walks: int, steps: int, flip_on_turn_right: bool = False) -> dict:
    """Random walks (rows as a collector flattens them) whose label only the change carries: the
    last frame is noise and each earlier one is the next minus the next step's change, which is
    +2 in band `label` of the left ear (negated after TurnRight if `flip_on_turn_right`). A
    frame thus depends on later labels only: identically distributed for every class of its
    own label."""
    label = rng.integers(0, 4, (steps, n_walks))
    action = rng.integers(0, NUM_ACTIONS, (steps, n_walks))
    change = 2.0 * np.eye(16)[label] + 0.3 * rng.normal(size=(steps, n_walks, 16))
    if flip_on_turn_right:  # the move into step t is the action recorded at step t - 1
        change[1:] *= np.where(action[:-1] == TURN_RIGHT, -1.0, 1.0)[..., None]
    f = np.zeros((steps, n_walks, 16, 2))
    f[-1] = rng.normal(size=(n_walks, 16, 2))
    for t in range(steps - 1, 0, -1):
        f[t - 1] = f[t]
        f[t - 1, :, :, 0] -= change[t]
    return {"b_sep": f.reshape(-1, 16, 2), "best_dir": label.ravel(), "action": action.ravel(),
            "walk": np.tile(np.arange(n_walks), steps), "t": np.repeat(np.arange(steps), n_walks),
            "distance": rng.uniform(4.0, 6.0, steps * n_walks)}  # fmt: skip


def test_delta_probe_hears_a_change_the_frame_probe_cannot():
    rng = np.random.default_rng(5)
    train, val = _change_walks(rng, 60, 20), _change_walks(rng, 60, 20)
    (frame,) = cp.direction_rows(train, val, ((4.0, 6.0),), cp.probe_features("frame"))
    (delta,) = cp.direction_rows(train, val, ((4.0, 6.0),), cp.probe_features("delta"))
    assert frame["n"] == 1200 and delta["n"] == 60 * 19 and delta["walks"] == 60
    assert frame["accuracy"] < frame["chance"] + 0.03 and not frame["above_chance"]
    assert delta["accuracy"] > 0.9 and delta["margin_lower_95"] > 0.5 and delta["above_chance"]
    assert delta["interval"] == "bootstrap over walks"


def test_delta_probe_weighs_the_change_per_move():
    # The change's sign flips after TurnRight: one weight for every move cannot read it (the
    # plain concatenation of frame, action and change), the change in the move's block can.
    rng = np.random.default_rng(6)
    train, val = _change_walks(rng, 60, 20, True), _change_walks(rng, 60, 20, True)
    (delta,) = cp.direction_rows(train, val, ((4.0, 6.0),), cp.probe_features("delta"))
    assert delta["accuracy"] > 0.9

    def plain(r):
        prev = walks.predecessors(r["walk"], r["t"])
        rows = np.flatnonzero(prev >= 0)
        f = r["b_sep"]
        x = np.concatenate([cp.with_level(f[rows]), np.eye(3)[r["action"][prev[rows]]],
                            cp.change_features(f[rows] - f[prev[rows]])], axis=1)  # fmt: skip
        return x, r["best_dir"][rows]

    (xt, yt), (xv, yv) = plain(train), plain(val)
    assert np.mean(cp.predict(cp.fit_logistic(xt, yt, 4), xv) == yv) < 0.75
