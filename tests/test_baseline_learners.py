"""The learned baselines' rewards and training (paper supplement "Baselines"): Novelty's count
reward 1/sqrt(n(s)) against counts kept by hand, the AV Navigator's Stop / success / progress
reward against geodesic distances read from the bank, and one jitted training chunk of each."""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_train_policy import NET, SMOKE, world  # noqa: F401  (module fixture)

from m2h_jax.config import load_config
from m2h_jax.env.types import MOVE_FORWARD, NUM_ACTIONS
from m2h_jax.rl import cyclic, learners, rollout

jax.config.update("jax_compilation_cache_dir", "/tmp/m2h_jax_test_cache")
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def _spec(learner: str, task: str = "near", **env):
    spec = learners.spec_from_config(load_config(None, SMOKE), "near", NET,
                                     learners.LEARNERS[learner])
    return dataclasses.replace(spec, env=spec.env.replace(task=task, **env))


def _drive(spec, banks, seps, actions: np.ndarray, seed: int = 0):
    """Reset + env_step over `actions [T, N]`; returns (carries, rewards [T, N])."""
    init = cyclic.init_train_state(jax.random.PRNGKey(seed), spec, seps, banks)
    step = jax.jit(partial(rollout.env_step, spec=spec, seps=seps, refiner=init.refiner,
                           banks=banks))  # fmt: skip
    carry = rollout.reset_carry(jax.random.PRNGKey(seed + 1), spec, seps, init.refiner, banks,
                                actions.shape[1])  # fmt: skip
    carries, rewards = [carry], []
    for t, a in enumerate(actions):
        carry, r, _ = step(jax.random.PRNGKey(100 + t), carry=carry, action=jnp.asarray(a))
        carries.append(carry)
        rewards.append(np.asarray(r))
    return carries, np.stack(rewards)


def test_novelty_reward_is_inverse_sqrt_visit_count(world):  # noqa: F811
    banks, seps = world
    spec = _spec("novelty")
    rng = np.random.default_rng(0)
    actions = rng.integers(0, NUM_ACTIONS, size=(20, 6)).astype(np.int32)
    carries, rewards = _drive(spec, banks, seps, actions)
    nodes = np.stack([np.asarray(c.env_state.node) for c in carries])  # [T + 1, N]
    for e in range(nodes.shape[1]):
        counts: dict[int, int] = {int(nodes[0, e]): 1}  # the start node is visited at reset
        for t in range(actions.shape[0]):
            s = int(nodes[t + 1, e])
            counts[s] = counts.get(s, 0) + 1
            np.testing.assert_allclose(rewards[t, e], 1.0 / np.sqrt(counts[s]), rtol=1e-6)
    assert rewards.min() < 1.0  # revisits (turns stay on a node) are rewarded less
    assert np.all(np.asarray(carries[-1].visits).sum(1) == actions.shape[0] + 1)


def test_avnav_stop_success_progress_and_hold(world):  # noqa: F811
    banks, seps = world
    geo = np.asarray(banks.scenes.geodesic)
    # Near-target episodes start on the target: Stop at once succeeds (+10), later actions are
    # ignored (the pose holds) and earn nothing.
    spec = _spec("avnav")
    acts = np.array([[learners.STOP] * 4, [MOVE_FORWARD] * 4, [1] * 4], np.int32)
    carries, rewards = _drive(spec, banks, seps, acts)
    np.testing.assert_allclose(rewards[0], 10.0 - 0.01, rtol=1e-6)
    np.testing.assert_array_equal(rewards[1:], 0.0)
    for c in carries[1:]:
        np.testing.assert_array_equal(c.env_state.node, carries[0].env_state.node)
        np.testing.assert_array_equal(c.env_state.heading, carries[0].env_state.heading)
    assert float(rollout.final_metrics(spec, carries[-1])["success"]) == 1.0

    # Passive starts (anywhere): +-0.25 per metre of geodesic progress, -0.01 per action, and a
    # Stop away from the target earns no bonus and fails.
    spec = _spec("avnav", task="passive")
    acts = np.array([[MOVE_FORWARD] * 8, [MOVE_FORWARD] * 8, [learners.STOP] * 8], np.int32)
    carries, rewards = _drive(spec, banks, seps, acts, seed=3)
    for t in range(2):
        a, b = carries[t].env_state, carries[t + 1].env_state
        s, tgt = np.asarray(a.scene), np.asarray(a.src_nodes)[:, 0]
        d0 = geo[s, np.asarray(a.node), tgt]
        d1 = geo[s, np.asarray(b.node), tgt]
        np.testing.assert_allclose(rewards[t], 0.25 * (d0 - d1) - 0.01, rtol=1e-5, atol=1e-6)
    es = carries[-1].env_state
    away = np.asarray(es.node) != np.asarray(es.src_nodes)[:, 0]
    assert away.any()
    np.testing.assert_allclose(rewards[2][away], -0.01, rtol=1e-6)
    success = float(rollout.final_metrics(spec, carries[-1])["success"])
    assert success == pytest.approx(1.0 - away.mean())


@pytest.mark.parametrize("learner", ["novelty", "avnav", "novision"])
def test_baseline_chunk_trains(world, learner):  # noqa: F811
    banks, seps = world
    spec = _spec(learner)
    state = cyclic.init_train_state(jax.random.PRNGKey(1), spec, seps, banks)
    chunk = cyclic.make_chunk(spec)
    new, m = chunk(state, jax.random.PRNGKey(2), seps, banks)
    assert int(new.update) == spec.ppo.cycle
    assert float(m["all_finite"]) == 1.0 and all(np.isfinite(float(v)) for v in m.values())
    moved = [float(jnp.max(jnp.abs(a - b))) for a, b in
             zip(jax.tree.leaves(new.policy.params), jax.tree.leaves(state.policy.params),
                 strict=True)]  # fmt: skip
    assert max(moved) > 0
    assert max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(
        jax.tree.leaves(new.refiner.params), jax.tree.leaves(state.refiner.params), strict=True
    )) > 0  # fmt: skip
    if learner == "novision":  # w/o vision: the policy only ever sees blank views
        assert not spec.learner.vision and not np.asarray(new.carry.rgb).any()
    if learner == "avnav":
        logits_dim = jax.tree.leaves(new.policy.params["actor_critic"]["actor"])[-1].shape[-1]
        assert logits_dim == NUM_ACTIONS + 1
