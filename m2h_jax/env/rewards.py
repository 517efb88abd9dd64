"""Every reward of the project, as pure functions on arrays (inside jit, vmapped over envs).

* navigation (pi_N, paper §3.2): +1 per metre of geodesic distance gained toward the target,
  -1 per metre lost; the env returns it when `EnvParams.reward == "nav"`;
* quality (pi_Q, paper §3.2): r_t = L^R_t - L^R_{t+1}, plus -terminal_coef * L^R_T after the
  episode's last action (see m2h_jax.rl.learners for the index convention);
* novelty (Novelty baseline, paper §4): 1 / sqrt(n(s_{t+1})), n the visit count of the node
  within the episode, counted after the visit;
* AV Navigator (supplement): +10 for Stop on the target's node, +-0.25 per metre of geodesic
  progress, -0.01 per executed action; nothing after Stop.

The learners (m2h_jax.rl.learners) pick theirs; nothing else computes a reward.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp

AVNAV_SUCCESS, AVNAV_PER_METRE, AVNAV_PER_STEP = 10.0, 0.25, 0.01  # supplement


def navigation(prev_distance: chex.Array, distance: chex.Array) -> chex.Array:
    """Metres of geodesic distance to the target gained by the step."""
    return (prev_distance - distance).astype(jnp.float32)


def quality(
    loss_before: chex.Array, loss_after: chex.Array, done: chex.Array, terminal_coef: float
) -> chex.Array:
    """L^R_t - L^R_{t+1}, and -terminal_coef L^R_T when the episode ends with this step."""
    return loss_before - loss_after - terminal_coef * loss_after * done


def novelty(visit_count: chex.Array) -> chex.Array:
    """1 / sqrt(n(s_{t+1})) for integer visit counts >= 1."""
    return jax.lax.rsqrt(visit_count.astype(jnp.float32))


def av_navigator(
    progress: chex.Array, active: chex.Array, stop_now: chex.Array, at_target: chex.Array
) -> chex.Array:
    """The AV Navigator's reward: `progress` is the navigation reward (metres gained), `active`
    not yet stopped before this step, `stop_now` Stop taken at this step."""
    step_reward = AVNAV_PER_METRE * progress - AVNAV_PER_STEP
    return jnp.where(active, step_reward, 0.0) + AVNAV_SUCCESS * (stop_now & at_target)
