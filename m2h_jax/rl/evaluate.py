"""Evaluation episodes of any agent (m2h_jax.agents.policies) with the separators in the loop,
and the on-policy adaptation of a baseline's own f_R (paper §4: every agent trains its own f_R).

Metrics are at the episode's last observation (T), with the GT mono phase (DESIGN §8):
SI-SDR and STFT distance of M''_T (the agent's output) and of M~_T (f_M alone), plus the mean
L^R per step (the paper's per-step curves).
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import optax

from m2h_jax.agents.policies import Agent, act, init_memory
from m2h_jax.env.types import Banks
from m2h_jax.rl import ppo
from m2h_jax.rl.move2hear import (
    LearnerSpec,
    RefinerBatch,
    RefinerState,
    env_step,
    final_metrics,
    flatten_refiner_data,
    refiner_update,
    reset_carry,
)
from m2h_jax.rl.pretrain import SeparatorState


def agent_episode(
    key: chex.PRNGKey,
    spec: LearnerSpec,
    agent: Agent,
    params: dict,
    refiner: RefinerState,
    seps: SeparatorState,
    banks: Banks,
    n_envs: int,
) -> tuple[dict, RefinerBatch]:
    """One lock-step batch of `n_envs` episodes of `spec.env.max_steps` steps.

    Returns (metrics, the teacher-forced f_R examples of the episodes [T + 1, N, ...])."""
    k_reset, k_run = jax.random.split(key)
    carry = reset_carry(k_reset, spec, seps, refiner, banks, n_envs)
    memory = init_memory(agent, n_envs)

    def one(c, xs):
        k, t = xs
        carry, memory = c
        k_act, k_env = jax.random.split(k)
        action, memory = act(agent, k_act, params, memory, carry, t, banks)
        prev = carry.sep
        carry, _, _ = env_step(k_env, spec, seps, refiner, banks, carry, action)
        return (carry, memory), (prev.mono, prev.prev_refined, prev.loss_r)

    steps = spec.env.max_steps
    (carry, _), (mono, prev, loss_r) = jax.lax.scan(
        one, (carry, memory), (jax.random.split(k_run, steps), jnp.arange(steps))
    )
    m = final_metrics(carry)
    loss_r = jnp.concatenate([loss_r, carry.sep.loss_r[None]], axis=0)  # [T + 1, N]
    m["L_R_per_step"] = jnp.mean(loss_r, axis=1)
    es = carry.env_state
    m["distance_to_target"] = jnp.mean(banks.scenes.geodesic[es.scene, es.node, es.src_nodes[:, 0]])
    data = RefinerBatch(
        mono=jnp.concatenate([mono, carry.sep.mono[None]], 0),
        prev_refined=jnp.concatenate([prev, carry.sep.prev_refined[None]], 0),
        target=jnp.broadcast_to(es.target_mono_mag, (steps + 1, *es.target_mono_mag.shape)),
    )
    return m, data


def make_evaluator(spec: LearnerSpec, agent: Agent, n_envs: int):
    """`evaluate(key, params, refiner, seps, banks) -> metrics` over one batch of episodes."""

    def evaluate(key, params, refiner, seps, banks):
        m, _ = agent_episode(key, spec, agent, params, refiner, seps, banks, n_envs)
        return m

    return jax.jit(evaluate)


def evaluate_many(evaluate, key, n_batches: int, *args) -> dict:
    """Mean of `evaluate` over deterministic batches fold_in(key, i)."""
    import numpy as np

    ms = [jax.device_get(evaluate(jax.random.fold_in(key, i), *args)) for i in range(n_batches)]
    return {k: np.mean([np.asarray(m[k]) for m in ms], axis=0) for k in ms[0]}


def adapter_optimizer(spec: LearnerSpec) -> optax.GradientTransformation:
    return ppo.make_optimizer(spec.refiner_lr, spec.adam_eps, spec.max_grad_norm, None)


def fresh_refiner_opt(spec: LearnerSpec, refiner: RefinerState) -> RefinerState:
    """The same f_R with a new (constant-lr) Adam state, for a baseline's adaptation."""
    return refiner.replace(opt_state=adapter_optimizer(spec).init(refiner.params))


def make_refiner_adapter(spec: LearnerSpec, agent: Agent):
    """`adapt(key, params, refiner, seps, banks) -> (refiner, metrics)`: one refiner update of
    an agent's own f_R on a fresh batch of its own training episodes (`spec.num_envs` envs).
    Constant lr: start it from `fresh_refiner_opt`."""
    ropt = adapter_optimizer(spec)

    def adapt(key, params, refiner: RefinerState, seps, banks):
        k_ep, k_up = jax.random.split(key)
        _, data = agent_episode(k_ep, spec, agent, params, refiner, seps, banks, spec.num_envs)
        return refiner_update(k_up, spec, refiner, ropt, flatten_refiner_data(data))

    return jax.jit(adapt)
