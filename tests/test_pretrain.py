"""Passive pretraining of f_B / f_M: learning on a fixed batch, chunking = resumability."""

from __future__ import annotations

import jax
import numpy as np

from m2h_jax.env.types import EnvParams
from m2h_jax.nets import preset
from m2h_jax.rl import pretrain as pt

CFG = preset("smoke")
ENV = EnvParams(task="passive")


def test_updates_reduce_loss_on_a_fixed_batch(banks):
    opt = pt.make_optimizer(5e-4, 1e-5)
    state = pt.init_separators(jax.random.PRNGKey(0), CFG, opt)
    batch = jax.jit(pt.passive_batch, static_argnums=(1, 3))(jax.random.PRNGKey(1), ENV, banks, 4)
    assert batch.mix_log1p.shape == (4, 512, 32, 2)
    step = jax.jit(lambda s, b: pt.update(CFG, opt, s, b))
    loss = jax.jit(lambda s, b: pt.losses(CFG, s.params, s.batch_stats, b, True)[0])
    before = float(loss(state, batch))
    state, _ = step(state, batch)
    assert float(loss(state, batch)) < before  # one step already helps
    for _ in range(9):
        state, _ = step(state, batch)
    assert int(state.step) == 10
    assert float(loss(state, batch)) < 0.95 * before


def test_chunks_compose_like_one_long_chunk(banks):
    opt = pt.make_optimizer(5e-4, 1e-5)
    s0 = pt.init_separators(jax.random.PRNGKey(0), CFG, opt)
    key = jax.random.PRNGKey(3)
    two = pt.make_pretrain_chunk(CFG, opt, ENV, batch=2, n_updates=2)
    four = pt.make_pretrain_chunk(CFG, opt, ENV, batch=2, n_updates=4)
    a, _ = two(s0, key, banks)
    a, _ = two(a, key, banks)  # resumed from a checkpoint after 2 updates
    b, _ = four(s0, key, banks)
    assert int(a.step) == int(b.step) == 4
    for x, y in zip(jax.tree.leaves(a.params), jax.tree.leaves(b.params)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)


def test_checkpoint_restores_identical_state(tmp_path):
    from m2h_jax.runlog import Checkpoints

    opt = pt.make_optimizer(5e-4, 1e-5)
    state = pt.init_separators(jax.random.PRNGKey(0), CFG, opt).replace(step=np.int32(7))
    ck = Checkpoints(tmp_path / "ckpt")
    ck.save(7, state)
    fresh = pt.init_separators(jax.random.PRNGKey(1), CFG, opt)
    back = Checkpoints(tmp_path / "ckpt").restore(fresh)
    assert int(back.step) == 7 and ck.latest_step() == 7
    for x, y in zip(jax.tree.leaves(back), jax.tree.leaves(state)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_mixture_baseline_is_scaled_like_the_target():
    import jax.numpy as jnp

    m = jnp.ones((2, 512, 32)) * jnp.array([3.0, 0.1])[:, None, None]
    out = pt.scale_to_rms(m)
    np.testing.assert_allclose(np.sqrt(np.mean(np.asarray(out) ** 2, axis=(1, 2))), 1.2, rtol=1e-6)


def test_near_fraction_puts_that_share_of_the_batch_on_the_target(banks):
    """pretrain_batch(near_fraction): the first round(f * B) samples are near-target starts
    (agent on the target's node: its binaural ground truth is as loud as the env gets), the
    rest the passive draw; f = 0 and f = 1 are the two pure draws."""
    from m2h_jax.env import core

    fn = jax.jit(pt.pretrain_batch, static_argnums=(1, 3, 4))
    key = jax.random.PRNGKey(4)
    near_env = ENV.replace(task="near")

    def same(a, b):  # jitted vs eager: equal draws, float rounding apart
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-5)

    same(fn(key, ENV, banks, 4, 0.0), pt.passive_batch(key, ENV, banks, 4))
    same(fn(key, ENV, banks, 4, 1.0), pt.passive_batch(key, near_env, banks, 4))
    mixed = fn(key, ENV, banks, 4, 0.6)  # round(2.4) = 2 near-target samples
    k_near, k_rest = jax.random.split(key)
    same(jax.tree.map(lambda x: x[:2], mixed), pt.passive_batch(k_near, near_env, banks, 2))
    same(jax.tree.map(lambda x: x[2:], mixed), pt.passive_batch(k_rest, ENV, banks, 2))

    keys = jax.random.split(k_near, 2)  # what the near half drew: the agent on the target
    _, states, _ = jax.vmap(core.reset_with_info, in_axes=(0, None, None))(keys, near_env, banks)
    np.testing.assert_array_equal(np.asarray(states.node), np.asarray(states.src_nodes[:, 0]))


def test_near_radius_spreads_the_near_share_over_the_targets_neighbourhood(banks):
    """pretrain.near_radius r > 0: the near share stands at nodes within r m geodesic of the
    target (its node included, others too), never farther; r = 0 is the near-target start."""
    from m2h_jax.env import core

    assert pt.near_placements(ENV, 0.0) == ENV.replace(task="near")
    env = pt.near_placements(ENV, 2.0)
    keys = jax.random.split(jax.random.PRNGKey(5), 256)
    _, st, info = jax.vmap(core.reset_with_info, in_axes=(0, None, None))(keys, env, banks)
    geo = np.asarray(banks.scenes.geodesic)[np.asarray(st.scene), np.asarray(st.node),
                                            np.asarray(st.src_nodes[:, 0])]  # fmt: skip
    assert np.all(np.asarray(info["episode_valid"]))
    assert np.all(geo <= 2.0 + 1e-6)
    on_target = np.mean(geo == 0.0)
    assert 0.0 < on_target < 0.5 and len(np.unique(geo)) >= 3  # 0, 1 and 2 m on a 1 m grid
    fn = jax.jit(pt.pretrain_batch, static_argnums=(1, 3, 4, 5))
    key = jax.random.PRNGKey(4)
    k_near, _ = jax.random.split(key)
    got = fn(key, ENV, banks, 4, 0.5, 2.0)
    want = pt.passive_batch(k_near, env, banks, 2)
    np.testing.assert_allclose(np.asarray(got.target_mono_mag[:2]),
                               np.asarray(want.target_mono_mag), rtol=1e-5, atol=1e-5)


def test_detach_stops_l_m_at_f_b(banks):
    """pretrain.detach_binaural (**orig**: f_M reads f_B's masks through ``.detach()``): with
    it, f_B's gradient of L_B + L_M is L_B's alone and f_M's is unchanged; without it, L_M
    reaches f_B too."""
    opt = pt.make_optimizer(5e-4, 1e-5)
    state = pt.init_separators(jax.random.PRNGKey(0), CFG, opt)
    batch = jax.jit(pt.passive_batch, static_argnums=(1, 3))(jax.random.PRNGKey(1), ENV, banks, 4)

    def grads(term, detach):
        def f(p):
            _, (l_b, l_m, _, _) = pt.losses(CFG, p, state.batch_stats, batch, True, detach)
            return {"both": l_b + l_m, "L_B": l_b}[term]

        return jax.jit(jax.grad(f))(state.params)

    def flat(tree):
        return np.concatenate([np.ravel(x) for x in jax.tree.leaves(tree)])

    detached, joint, l_b = grads("both", True), grads("both", False), grads("L_B", False)
    np.testing.assert_allclose(flat(detached["f_B"]), flat(l_b["f_B"]), rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(flat(detached["f_M"]), flat(joint["f_M"]), rtol=1e-5, atol=1e-9)
    extra = np.linalg.norm(flat(joint["f_B"]) - flat(l_b["f_B"]))
    assert extra > 1e-3 * np.linalg.norm(flat(l_b["f_B"]))  # L_M does reach f_B when joint
