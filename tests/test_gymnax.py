"""The gymnax face (m2h_jax.rl.gymnax_env): a real gymnax Environment with gymnax's own
spaces, which match what reset / step / an auto-reset return; the self-contained quality reward
with frozen separators; and the example PPO (examples/gymnax_ppo.py) trains on it."""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

gymnax = pytest.importorskip("gymnax")
from gymnax.environments import environment, spaces  # noqa: E402

from m2h_jax.env.types import EnvParams  # noqa: E402
from m2h_jax.nets import preset  # noqa: E402
from m2h_jax.rl import pretrain as pt  # noqa: E402
from m2h_jax.rl.gymnax_env import GymnaxState, Move2HearGymnax  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
NET = preset("smoke", impl="plain")


@pytest.fixture(scope="module")
def seps():
    st = pt.init_separators(jax.random.PRNGKey(0), NET, pt.make_optimizer(1e-3, 1e-5))
    return pt.SeparatorState(params=st.params, batch_stats=st.batch_stats, opt_state=None,
                             step=st.step)  # fmt: skip


def _check(space, obs) -> None:
    """Shape, dtype and `contains` of a real observation, leaf by leaf and as a whole."""
    assert bool(space.contains(obs))
    for k, sub in space.spaces.items():
        x = getattr(obs, k)
        assert x.shape == tuple(sub.shape), (k, x.shape, sub.shape)
        assert x.dtype == jnp.dtype(sub.dtype), (k, x.dtype, sub.dtype)
        assert bool(sub.contains(x)), k


def test_spaces_are_gymnax_and_match_reset_step_and_autoreset(banks):
    env = Move2HearGymnax(EnvParams(max_steps=2), banks)
    params = env.default_params
    assert isinstance(env, environment.Environment)
    assert isinstance(env.action_space(params), spaces.Discrete)
    assert env.action_space(params).n == env.num_actions == 3
    space = env.observation_space(params)
    assert isinstance(space, spaces.Dict)
    assert isinstance(space.spaces["rgb"], spaces.Box)
    assert isinstance(space.spaces["target_class"], spaces.Discrete)
    obs, state = env.reset(jax.random.PRNGKey(0), params)
    assert isinstance(state, GymnaxState) and isinstance(state, environment.EnvState)
    _check(space, obs)
    for t in range(3):  # step, step (episode ends: auto-reset), step
        action = env.action_space(params).sample(jax.random.PRNGKey(10 + t))
        obs, state, r, term, trunc, info = env.step(jax.random.PRNGKey(t), state, action, params)
        _check(space, obs)
        _check(space, info["final_observation"])
        assert bool(trunc) == (t == 1) and not bool(term)
        assert float(r) == 0.0  # near-target without separators: the learner's reward
    assert int(state.time) == 1  # the auto-reset episode has taken one step
    assert not bool(space.contains(obs.replace(target_class=jnp.int32(12))))


def test_self_contained_quality_reward_telescopes(banks, seps):
    """With frozen f_B, f_M: r_t = L_t - L_{t+1} (-10 L_T at the end), L from f_M's M~_t;
    the return of an episode is L_0 - 11 L_T; far-target keeps the navigation reward."""
    T = 4
    env = Move2HearGymnax(EnvParams(max_steps=T), banks, net=NET)
    params = env.default_params.replace(seps=seps)
    obs, state = env.reset(jax.random.PRNGKey(1), params)
    l0 = float(state.loss)
    total, rs = 0.0, []
    for t in range(T):
        obs, state, r, _, trunc, info = env.step(jax.random.PRNGKey(t), state, t % 3, params)
        rs.append(float(r))
        total += float(r)
    lT = float(info["separation_loss"])
    assert bool(trunc)
    np.testing.assert_allclose(total, l0 - 11.0 * lT, rtol=1e-4, atol=1e-6)
    assert any(r != 0.0 for r in rs)
    far = Move2HearGymnax(EnvParams(task="far", max_steps=T, reward="nav",
                                    min_source_separation=3.0, far_start_range=(1.0, 6.0)),
                          banks, net=NET)  # fmt: skip
    fp = far.default_params.replace(seps=seps)
    obs, st = far.reset(jax.random.PRNGKey(2), fp)
    d0 = banks.scenes.geodesic[st.env.scene, st.env.node, st.env.src_nodes[0]]
    obs, st2, r, *_ = far.step(jax.random.PRNGKey(3), st, 0, fp)
    d1 = banks.scenes.geodesic[st2.env.scene, st2.env.node, st2.env.src_nodes[0]]
    np.testing.assert_allclose(float(r), float(d0 - d1), atol=1e-6)


def test_example_ppo_collects_a_nonzero_near_target_reward(banks, seps):
    sys.path.insert(0, str(ROOT / "examples"))
    import gymnax_ppo

    env = Move2HearGymnax(EnvParams(max_steps=4), banks, net=NET)
    params = env.default_params.replace(seps=seps)
    cfg = gymnax_ppo.PPOConfig(num_envs=2, num_steps=4, updates=2, epochs=1, minibatches=1)
    train = jax.jit(gymnax_ppo.make_train(cfg, env))
    out = jax.block_until_ready(train(jax.random.PRNGKey(0), params))
    rewards = np.asarray(out["reward"])  # [updates, steps, envs]
    assert rewards.shape == (2, 4, 2)
    assert np.isfinite(rewards).all() and np.any(rewards != 0.0)
    assert np.isfinite(np.asarray(out["loss"])).all()


def test_example_scores_whole_episodes_against_a_random_policy(banks):
    """The example's closing summary: returns of whole episodes (all envs start together and
    end by the time limit), tenths per seed, and the random policy over the same steps."""
    sys.path.insert(0, str(ROOT / "examples"))
    import gymnax_ppo

    r = np.zeros((2, 3, 4, 5))  # [seeds, updates, steps, envs]
    r[:, :, -1, :] = 1.0  # steps 3, 7, 11: one in the first episode of 6 steps, two in the next
    np.testing.assert_array_equal(gymnax_ppo.episode_returns(r, 6), [[1, 2], [1, 2]])
    rows = gymnax_ppo.tenths(np.array([[0.0, 1.0], [0.0, 3.0]]), np.array([[0.5], [0.5]]))
    np.testing.assert_array_equal(rows["last tenth"], [1.0, 3.0])
    assert "last tenth - random policy: +1.500" in "\n".join(gymnax_ppo.margin_lines(rows))
    far = Move2HearGymnax(EnvParams(task="far", max_steps=4, reward="nav",
                                    min_source_separation=3.0, far_start_range=(1.0, 6.0)),
                          banks)  # fmt: skip
    cfg = gymnax_ppo.PPOConfig(num_envs=2, num_steps=4, updates=2)
    rnd = jax.jit(gymnax_ppo.make_random(cfg, far))(jax.random.PRNGKey(0), far.default_params)
    assert rnd.shape == (2, 4, 2) and np.isfinite(np.asarray(rnd)).all()
