"""Cyclic policy training as jitted chunks, PureJaxRL-style: `make_train(spec)` returns
`(init, chunk)`; the driver (m2h_jax.training) loops over chunks, checkpointing between them.

Cyclic training (paper §3.3, orig): a cycle is U rollouts, each followed by one PPO update of the
policy, then U refiner updates on the cycle's stored rollouts: L1(M''_t, M^G) with f_R
teacher-forced on the stored (M~_t, M''_{t-1}). Episodes are lock-step and their length is a
multiple of the rollout, so envs reset only at rollout starts (near: every rollout is one
episode; far: T = 100 spans 5 rollouts and the env state, GRU state and M''_{t-1} are carried
across them). A chunk runs `ppo.chunk_cycles` cycles.

`chunk(state, key, seps, banks) -> (state, metrics)`; the frozen separators and the banks are
arguments, never closed over. Update i draws its randomness from fold_in(key, i), so a run
resumed from a checkpoint repeats an uninterrupted one exactly.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import chex
import jax
import jax.numpy as jnp
import optax
from flax import struct

from m2h_jax.env.types import Banks
from m2h_jax.rl import ppo, refiner
from m2h_jax.rl.learners import LearnerSpec, policy_optimizer
from m2h_jax.rl.pretrain import SeparatorState
from m2h_jax.rl.refiner import RefinerState
from m2h_jax.rl.rollout import (
    Constrain,
    EnvCarry,
    PolicyState,
    final_metrics,
    init_policy,
    no_constraint,
    policy_apply,
    policy_apply_aux,
    policy_step,
    reset_carry,
    rollout,
)


@struct.dataclass
class TrainState:
    policy: PolicyState
    refiner: RefinerState
    carry: EnvCarry
    update: chex.Array  # [] int32 PPO updates (rollouts) done


def init_train_state(
    key: chex.PRNGKey,
    spec: LearnerSpec,
    seps: SeparatorState,
    banks: Banks,
    refiner_init: RefinerState | None = None,
) -> TrainState:
    k_pol, k_ref, k_env = jax.random.split(key, 3)
    rgb_shape = tuple(banks.scenes.rgb.shape[-3:-1])
    params = init_policy(k_pol, spec.learner, spec.policy_net, rgb_shape)
    ropt = refiner.refiner_optimizer(spec)
    r = refiner.init_refiner(k_ref, spec.net, ropt) if refiner_init is None else refiner_init
    return TrainState(
        policy=PolicyState(params=params, opt_state=policy_optimizer(spec).init(params)),
        refiner=r,
        # (op by op: jitted, XLA's fusion would move the last bit of the first observation)
        carry=reset_carry(k_env, spec, seps, r, banks),
        update=jnp.int32(0),
    )


def ppo_policy_update(
    key: chex.PRNGKey,
    spec: LearnerSpec,
    policy: PolicyState,
    opt: optax.GradientTransformation,
    trs: ppo.Transition,
    h0: chex.Array,
    bootstrap_value: chex.Array,
    update: chex.Array,
) -> tuple[PolicyState, dict]:
    """GAE (episode ends are terminations; nothing is truncated) and the PPO update; the clip
    decays with the lr (**orig**)."""
    p = spec.ppo
    adv, ret = ppo.compute_gae(trs.reward, trs.value, bootstrap_value, trs.done,
                               jnp.zeros_like(trs.done), p.gamma, p.gae_lambda)  # fmt: skip
    frac = 1.0 - update / p.updates if p.linear_decay else 1.0
    learner, net = spec.learner, spec.policy_net
    # The encoders' parameter-free input transforms (log1p, slicing) once, not once per epoch:
    # on the rollout's [T, N, 512, 32, 2] spectrograms they are memory-bound relayouts.
    trs = trs.replace(inputs=learner.prepare(trs.inputs))

    def apply_fn(params, h, inputs, start):
        if spec.aux_dim:
            return policy_apply_aux(learner, net, params, h, inputs, start, True)[1:]
        return policy_apply(learner, net, params, h, inputs, start, True)[1:]

    params, opt_state, m = ppo.ppo_update(
        key, policy.params, policy.opt_state, opt, apply_fn, trs, h0, adv, ret, p,
        p.clip * frac, spec.entropy_coef, spec.aux_coef,
    )  # fmt: skip
    return PolicyState(params=params, opt_state=opt_state), m


def _rollout_metrics(spec, trs, trace, carry: EnvCarry, banks: Banks) -> dict:
    """The update's scalars: the ended episode's final metrics (zeros if none ended), the
    rollout's reward, value, L^R and the distance to the target."""
    ended = carry.t >= spec.env.max_steps
    fin = jax.lax.cond(
        ended, lambda: final_metrics(spec, carry),
        lambda: jax.tree.map(jnp.zeros_like, final_metrics(spec, carry)),
    )  # fmt: skip
    es = carry.env_state
    return {
        **{f"episode_{k}": v for k, v in fin.items()},
        "episodes_ended": ended.astype(jnp.float32),
        "reward": jnp.mean(trs.reward),
        "value": jnp.mean(trs.value),
        "L_R_rollout": jnp.mean(trace.loss_r),
        "distance_to_target": jnp.mean(
            banks.scenes.geodesic[es.scene, es.node, es.src_nodes[:, 0]]
        ),
    }


def make_cycle(spec: LearnerSpec, constrain: Constrain = no_constraint):
    """`cycle(state, key, seps, banks) -> (state, metrics)`: U rollouts + PPO updates, then U
    refiner updates on the cycle's stored rollouts."""
    popt, ropt = policy_optimizer(spec), refiner.refiner_optimizer(spec)
    T, U = spec.env.max_steps, spec.ppo.cycle
    learner, net = spec.learner, spec.policy_net

    def policy_phase(state: TrainState, key, seps, banks):
        k = jax.random.fold_in(key, state.update)
        k_reset, k_roll, k_ppo = jax.random.split(k, 3)
        carry = jax.lax.cond(
            state.carry.t >= T,
            lambda: constrain(reset_carry(k_reset, spec, seps, state.refiner, banks), 0),
            lambda: state.carry,
        )
        h0 = carry.h
        carry, trs, trace = rollout(k_roll, spec, state.policy.params, state.refiner, seps,
                                    banks, carry, constrain)  # fmt: skip
        _, _, boot = policy_step(learner, net, state.policy.params, carry)
        policy, m = ppo_policy_update(k_ppo, spec, state.policy, popt, trs, h0, boot, state.update)
        m = {**m, **_rollout_metrics(spec, trs, trace, carry, banks)}
        data = refiner.examples(trace.mono, trace.prev_refined, carry.sep,
                                carry.env_state.target_mono_mag)  # fmt: skip
        return state.replace(policy=policy, carry=carry, update=state.update + 1), (data, m)

    def cycle(state: TrainState, key, seps, banks):
        def body(s, _):
            return policy_phase(s, key, seps, banks)

        state, (data, m) = jax.lax.scan(body, state, None, length=U)
        data = refiner.flatten(data)
        # Episode metrics averaged over the rollouts where an episode ended.
        n_end = jnp.maximum(jnp.sum(m["episodes_ended"]), 1.0)
        m = {
            k: (jnp.sum(v) / n_end if k.startswith("episode_") else jnp.mean(v))
            for k, v in m.items()
        }

        def ref_body(r, i):
            kr = jax.random.fold_in(jax.random.fold_in(key, state.update), 1000 + i)
            return refiner.refiner_update(kr, spec, r, ropt, data)

        r, mr = jax.lax.scan(ref_body, state.refiner, jnp.arange(U))
        m.update(jax.tree.map(jnp.mean, mr))
        return state.replace(refiner=r), m

    return cycle


def all_finite(tree) -> chex.Array:
    """1.0 when every leaf of `tree` is finite, else 0.0 (a chunk's `all_finite` metric)."""
    leaves = jax.tree.leaves(tree)
    return jnp.all(jnp.array([jnp.all(jnp.isfinite(x)) for x in leaves])).astype(jnp.float32)


@functools.lru_cache(maxsize=8)
def make_chunk(spec: LearnerSpec, constrain: Constrain = no_constraint, jit: bool = True):
    """`chunk(state, key, seps, banks) -> (state, metrics)`: `ppo.chunk_cycles` cycles.
    Memoized: a driver called again in one process (a resume, the next suite) reuses the
    compiled chunk instead of compiling it again."""
    cycle = make_cycle(spec, constrain)

    def chunk(state: TrainState, key, seps: SeparatorState, banks: Banks):
        def body(s, _):
            return cycle(s, key, seps, banks)

        state, m = jax.lax.scan(body, state, None, length=spec.ppo.chunk_cycles)
        m = jax.tree.map(jnp.mean, m)
        m["all_finite"] = all_finite((state.policy.params, state.refiner.params))
        return state, m

    return jax.jit(chunk) if jit else chunk


def make_train(
    spec: LearnerSpec, constrain: Constrain = no_constraint
) -> tuple[Callable[..., TrainState], Callable[..., tuple[TrainState, dict]]]:
    """PureJaxRL-style `(init, chunk)`: `init(key, seps, banks) -> TrainState` and the jitted
    `chunk(state, key, seps, banks) -> (state, metrics)`. The driver runs `init` once (or
    restores a checkpoint of its shape) and `chunk` until `ppo.updates` are done."""

    def init(key: chex.PRNGKey, seps: SeparatorState, banks: Banks) -> TrainState:
        return init_train_state(key, spec, seps, banks)

    return init, make_chunk(spec, constrain)
