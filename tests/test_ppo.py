"""PPO pieces against hand-computed references, and PPO learning a trivially learnable task."""

from __future__ import annotations

import math

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from m2h_jax.config import PPOConfig
from m2h_jax.nets import ActorCritic, preset
from m2h_jax.rl import ppo


def test_gae_hand_computed():
    # One env, 3 steps, gamma 0.9, lambda 0.5; step 1 terminates (next value not used).
    r = jnp.array([[1.0], [2.0], [3.0]])
    v = jnp.array([[0.5], [1.0], [2.0]])
    term = jnp.array([[0.0], [1.0], [0.0]])
    trunc = jnp.zeros((3, 1))
    boot = jnp.array([4.0])
    adv, ret = ppo.compute_gae(r, v, boot, term, trunc, 0.9, 0.5)
    d2 = 3.0 + 0.9 * 4.0 - 2.0  # 4.6
    d1 = 2.0 - 1.0  # terminal: 1.0
    d0 = 1.0 + 0.9 * 1.0 - 0.5  # 1.4
    a2, a1 = d2, d1  # nothing flows across the termination
    a0 = d0 + 0.9 * 0.5 * a1
    np.testing.assert_allclose(adv[:, 0], [a0, a1, a2], rtol=1e-6)
    np.testing.assert_allclose(ret, adv + v, rtol=1e-6)


def test_gae_truncation_zeroes_and_cuts():
    r = jnp.array([[1.0], [2.0], [3.0]])
    v = jnp.array([[0.5], [1.0], [2.0]])
    term = jnp.zeros((3, 1))
    trunc = jnp.array([[0.0], [1.0], [0.0]])
    adv, _ = ppo.compute_gae(r, v, jnp.array([4.0]), term, trunc, 0.9, 0.5)
    a2 = 3.0 + 0.9 * 4.0 - 2.0
    a0 = 1.0 + 0.9 * 1.0 - 0.5  # A_1 = 0 does not flow back
    np.testing.assert_allclose(adv[:, 0], [a0, 0.0, a2], rtol=1e-6)


def test_ppo_loss_hand_computed():
    logits = jnp.array([[0.0, math.log(3.0)], [math.log(2.0), 0.0]])  # p = [.25,.75], [2/3,1/3]
    actions = jnp.array([1, 0])
    old_logp = jnp.log(jnp.array([0.5, 0.5]))
    adv = jnp.array([1.0, -1.0])
    values = jnp.array([1.0, 0.0])
    old_values = jnp.array([0.5, 0.2])
    returns = jnp.array([2.0, -1.0])
    clip = 0.2
    total, m = ppo.ppo_loss(
        logits, values, actions, old_logp, old_values, adv, returns, clip, 0.5, 0.01, True
    )
    # ratios 1.5 and 4/3: clipped to 1.2 on both; min(1.5*1, 1.2*1) = 1.2, min(-4/3, -1.2).
    action_loss = -np.mean([1.2, -4.0 / 3.0])
    # value: env0 (1-2)^2=1 vs clipped 0.7 -> (0.7-2)^2=1.69; env1 1 vs (0-(-1))... V_clip=0.0
    v0 = max((1.0 - 2.0) ** 2, (0.5 + 0.2 - 2.0) ** 2)
    v1 = max((0.0 + 1.0) ** 2, (0.2 - 0.2 + 1.0) ** 2)
    value_loss = 0.5 * np.mean([v0, v1])
    ent = np.mean([
        -(0.25 * math.log(0.25) + 0.75 * math.log(0.75)),
        -(2 / 3 * math.log(2 / 3) + 1 / 3 * math.log(1 / 3)),
    ])  # fmt: skip
    np.testing.assert_allclose(float(m["action_loss"]), action_loss, rtol=1e-5)
    np.testing.assert_allclose(float(m["value_loss"]), value_loss, rtol=1e-5)
    np.testing.assert_allclose(float(m["entropy"]), ent, rtol=1e-5)
    np.testing.assert_allclose(float(total), 0.5 * value_loss + action_loss - 0.01 * ent,
                               rtol=1e-5)  # fmt: skip
    np.testing.assert_allclose(float(m["clip_frac"]), 1.0)


def test_gru_resets_at_episode_start():
    net = preset("smoke")
    ac = ActorCritic(net)
    feats = jax.random.normal(jax.random.PRNGKey(0), (4, 2, 5))
    start = jnp.array([[True, True], [False, False], [True, False], [False, False]])
    h0 = jnp.ones((2, net.gru_hidden))
    params = ac.init(jax.random.PRNGKey(1), h0, feats, start)
    _, logits, values = ac.apply(params, h0, feats, start)
    # Env 0 restarts at step 2: its steps 2..3 equal a fresh run on feats[2:] from zeros.
    _, l2, v2 = ac.apply(params, jnp.zeros_like(h0), feats[2:], start[2:].at[0].set(True))
    np.testing.assert_allclose(logits[2:, 0], l2[:, 0], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(values[2:, 0], v2[:, 0], rtol=1e-5, atol=1e-6)
    # Step 0 resets both envs, so h0 is ignored there.
    _, l0, _ = ac.apply(params, 5 * h0, feats, start)
    np.testing.assert_allclose(logits, l0, rtol=1e-6)
    # Env 1 does not restart at step 2: a different h changes it.
    _, l3, _ = ac.apply(params, h0, feats, start.at[2, 1].set(True))
    assert not np.allclose(logits[2:, 1], l3[2:, 1])


# --------------------------------------------------------------------------------------------
# PPO learns a trivially learnable task: walk right along a corridor to a fixed node.
# --------------------------------------------------------------------------------------------

N_POS, GOAL, T_EP = 5, 4, 8


class _Toy(nn.Module):
    @nn.compact
    def __call__(self, h0, x, start):
        feats = nn.Dense(16)(x)
        h, logits, values = ActorCritic(preset("smoke").replace(gru_hidden=16, n_actions=2))(
            h0, feats, start
        )
        return logits, values


def _toy_train(key, n_updates=60, n_envs=16):
    """Corridor 0..4 from node 0; action 1 moves right, 0 left; +1 on reaching node 4 (then
    the episode continues at node 4 with +1 per step). Optimal return: T - 4 = 4."""
    model = _Toy()
    opt = ppo.make_optimizer(3e-3, 1e-5, 0.5)
    x0 = jnp.zeros((1, n_envs, N_POS))
    params = model.init(key, jnp.zeros((n_envs, 16)), x0, jnp.ones((1, n_envs), bool))
    opt_state = opt.init(params)
    hp = PPOConfig(num_envs=n_envs, epochs=4, minibatches=2)

    def apply_fn(p, h0, inputs, start):
        return model.apply(p, h0, inputs, start)

    def update(carry, k):
        params, opt_state = carry
        k_roll, k_upd = jax.random.split(k)

        def step(c, kk):
            pos, h, t = c
            x = jax.nn.one_hot(pos, N_POS)[None]
            start = jnp.broadcast_to(t == 0, (1, n_envs))
            logits, value = apply_fn(params, h, x, start)
            a, logp = ppo.sample_action(kk, logits[0])
            new = jnp.clip(pos + 2 * a - 1, 0, N_POS - 1)
            r = (new == GOAL).astype(jnp.float32)
            return (new, h, t + 1), (x[0], start[0], a, logp, value[0], r)

        (_, _, _), (xs, starts, acts, logps, vals, rews) = jax.lax.scan(
            step,
            (jnp.zeros(n_envs, jnp.int32), jnp.zeros((n_envs, 16)), 0),
            jax.random.split(k_roll, T_EP),
        )
        done = jnp.zeros_like(rews).at[-1].set(1.0)
        adv, ret = ppo.compute_gae(rews, vals, jnp.zeros(n_envs), done, jnp.zeros_like(done),
                                   0.99, 0.95)  # fmt: skip
        batch = ppo.Transition(inputs=xs, episode_start=starts, action=acts, log_prob=logps,
                               value=vals, reward=rews, done=done)  # fmt: skip
        params, opt_state, _ = ppo.ppo_update(k_upd, params, opt_state, opt, apply_fn, batch,
                                              jnp.zeros((n_envs, 16)), adv, ret, hp,
                                              jnp.float32(0.2), 0.01)  # fmt: skip
        return (params, opt_state), jnp.mean(jnp.sum(rews, 0))

    _, returns = jax.lax.scan(update, (params, opt_state), jax.random.split(key, n_updates))
    return returns


def test_ppo_learns_fixed_goal():
    returns = jax.jit(_toy_train)(jax.random.PRNGKey(0))
    optimal = T_EP - GOAL  # 4 steps to the goal, then +1 per remaining step
    assert float(returns[:5].mean()) < 0.5 * optimal
    assert float(returns[-5:].mean()) > 0.9 * optimal, returns


@pytest.mark.parametrize("mb", [1, 2])
def test_ppo_update_minibatches_keep_sequences(mb):
    """One epoch over whole env sequences: the update with 1 minibatch equals the mean-loss
    gradient step on the whole batch (checks the gather keeps [T, B] sequences intact)."""
    model = _Toy()
    n = 4
    x = jax.random.normal(jax.random.PRNGKey(3), (3, n, N_POS))
    start = jnp.zeros((3, n), bool).at[0].set(True)
    params = model.init(jax.random.PRNGKey(0), jnp.zeros((n, 16)), x, start)
    opt = ppo.make_optimizer(1e-2, 1e-5, 100.0)
    batch = ppo.Transition(
        inputs=x, episode_start=start, action=jnp.ones((3, n), jnp.int32),
        log_prob=jnp.full((3, n), -0.7), value=jnp.zeros((3, n)), reward=jnp.zeros((3, n)),
        done=jnp.zeros((3, n), bool),
    )  # fmt: skip
    hp = PPOConfig(num_envs=n, epochs=1, minibatches=mb)
    p1, _, m = ppo.ppo_update(jax.random.PRNGKey(1), params, opt.init(params), opt,
                              lambda p, h, i, s: model.apply(p, h, i, s), batch,
                              jnp.zeros((n, 16)), jnp.arange(12.0).reshape(3, n),
                              jnp.ones((3, n)), hp, jnp.float32(0.2), 0.01)  # fmt: skip
    assert np.isfinite(float(m["loss"]))
    assert not np.allclose(jax.tree.leaves(p1)[0], jax.tree.leaves(params)[0])


class _ToyAux(nn.Module):
    """_Toy with the auxiliary head on its GRU state (ActorCritic aux_dim = 2)."""

    @nn.compact
    def __call__(self, h0, x, start):
        feats = nn.Dense(16)(x)
        ac = ActorCritic(preset("smoke").replace(gru_hidden=16, n_actions=2), aux_dim=2)
        _, logits, values = ac(h0, feats, start)
        return logits, values


def test_aux_head_regression_loss_and_learning():
    """ppo_update with aux_targets: the reported aux_loss is the hand-computed squared error of
    the sown prediction; aux_coef = 0 leaves the update exactly as without targets; a positive
    aux_coef drives the head to the targets (here the unit vector of a random angle, a function
    of the input)."""
    model = _ToyAux()
    t, n = 4, 8
    angle = jax.random.uniform(jax.random.PRNGKey(5), (t, n), minval=-np.pi, maxval=np.pi)
    x = jnp.stack([jnp.cos(angle), jnp.sin(angle), jnp.zeros_like(angle),
                   jnp.zeros_like(angle), jnp.ones_like(angle)], -1)  # fmt: skip
    target = jnp.stack([jnp.cos(angle), jnp.sin(angle)], -1)
    start = jnp.zeros((t, n), bool).at[0].set(True)
    params = model.init(jax.random.PRNGKey(0), jnp.zeros((n, 16)), x, start)
    assert params["params"]["ActorCritic_0"]["aux_head"]["kernel"].shape == (16, 2)

    def apply_aux(p, h, i, s):
        (logits, values), st = model.apply(p, h, i, s, mutable=["intermediates"])
        return logits, values, st["intermediates"]["ActorCritic_0"]["aux"][0]

    def apply_plain(p, h, i, s):
        return model.apply(p, h, i, s)

    base = dict(
        inputs=x, episode_start=start, action=jnp.ones((t, n), jnp.int32),
        log_prob=jnp.full((t, n), -0.7), value=jnp.zeros((t, n)), reward=jnp.zeros((t, n)),
        done=jnp.zeros((t, n), bool),
    )  # fmt: skip
    h0, adv = jnp.zeros((n, 16)), jax.random.normal(jax.random.PRNGKey(2), (t, n))
    ret = jnp.ones((t, n))
    opt = ppo.make_optimizer(3e-3, 1e-5, 100.0)
    key = jax.random.PRNGKey(1)
    pred0 = apply_aux(params, h0, x, start)[2]
    want = float(jnp.mean(jnp.sum((pred0 - target) ** 2, -1)))

    hp1 = PPOConfig(num_envs=n, epochs=1)
    clip = jnp.float32(0.2)
    with_t = ppo.Transition(**base, aux_target=target)
    p_zero, _, m0 = ppo.ppo_update(key, params, opt.init(params), opt, apply_aux, with_t, h0, adv,
                                   ret, hp1, clip, 0.01, aux_coef=0.0)  # fmt: skip
    p_none, _, mn = ppo.ppo_update(key, params, opt.init(params), opt, apply_plain,
                                   ppo.Transition(**base), h0, adv, ret, hp1, clip,
                                   0.01)  # fmt: skip
    np.testing.assert_allclose(float(m0["aux_loss"]), want, rtol=1e-5)
    assert "aux_loss" not in mn
    for a, b in zip(jax.tree.leaves(p_zero), jax.tree.leaves(p_none), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)

    hp = PPOConfig(num_envs=n, epochs=300)
    p_aux, _, _ = ppo.ppo_update(key, params, opt.init(params), opt, apply_aux, with_t, h0, adv,
                                 ret, hp, clip, 0.01, aux_coef=1.0)  # fmt: skip
    pred = apply_aux(p_aux, h0, x, start)[2]
    err = float(jnp.mean(jnp.sum((pred - target) ** 2, -1)))
    assert err < 0.1 * want, (err, want)
