"""Rollouts with the separators in the loop: the carried env batch, one env step, the policy's
acting step, and `spec.rollout` steps in a `lax.scan`.

Per step of a rollout (paper §3.1-3.3), for every env:
  B~_t, M~_t = f_B, f_M(mixture_t)         frozen, pretrained, eval mode
  M''_t      = f_R(M~_t, M''_{t-1})        current f_R, eval-mode BN; M''_{-1} = M~_0
  a_t ~ pi(inputs_t, h_{t-1})              what the learner observes (m2h_jax.rl.learners)
and the learner's reward. Everything is vmapped over envs; the frozen separators and the
banks are arguments, never closed over.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

import chex
import jax
import jax.numpy as jnp
from flax import struct

from m2h_jax import dsp
from m2h_jax.env import core
from m2h_jax.env.types import Banks
from m2h_jax.nets import NetConfig
from m2h_jax.rl import ppo
from m2h_jax.rl.learners import Learner, LearnerSpec, StepContext
from m2h_jax.rl.pretrain import SeparatorState, separate
from m2h_jax.rl.refiner import RefinerState, apply_refiner, refiner_loss

Constrain = Callable[[Any, int], Any]  # (tree, env axis) -> tree with the env axis sharded


def no_constraint(tree: Any, axis: int) -> Any:
    return tree


@struct.dataclass
class PolicyState:
    """The policy's parameters (encoders + GRU actor-critic) and its Adam state."""

    params: Any
    opt_state: Any


@struct.dataclass
class SepOut:
    """Separator outputs on the current observation of every env ([N, ...])."""

    bin_sep: chex.Array  # B~_t [N, 512, 32, 2]
    mono: chex.Array  # M~_t [N, 512, 32]
    refined: chex.Array  # M''_t [N, 512, 32]
    prev_refined: chex.Array  # the M''_{t-1} f_R was given (M~_0 at t = 0)
    loss_r: chex.Array  # L^R_t [N]


@struct.dataclass
class EnvCarry:
    """Everything a rollout carries across steps (and across rollouts of a far episode)."""

    env_state: Any  # EnvState [N]
    rgb: chex.Array  # V_t [N, H, W, 3] uint8
    sep: SepOut
    h: chex.Array  # GRU state h_{t-1} [N, H]
    episode_start: chex.Array  # [N] bool: the current observation is an episode's first
    ep_return: chex.Array  # [N] return so far in the episode
    t: chex.Array  # [] int32 steps taken in the current (lock-step) episode
    # A learner's memory (m2h_jax.rl.learners; None for the others):
    mix: chex.Array | None = None  # avnav: the observed log1p mixture [N, 512, 32, 2]
    stopped: chex.Array | None = None  # avnav: [N] bool, Stop was taken
    visits: chex.Array | None = None  # novelty: [N, max_nodes] int32 visit counts

    @property
    def memory(self) -> dict:
        return {k: v for k in ("mix", "stopped", "visits") if (v := getattr(self, k)) is not None}


@struct.dataclass
class SepTrace:
    """What f_R's examples need of each stored step ([T, N, ...])."""

    mono: chex.Array
    prev_refined: chex.Array
    loss_r: chex.Array  # L^R_t


# --------------------------------------------------------------------------------------------
# Networks in the loop
# --------------------------------------------------------------------------------------------


def observe_separators(
    net: NetConfig,
    seps: SeparatorState,
    refiner: RefinerState,
    mix_log1p: chex.Array,
    target_class: chex.Array,
    prev_refined: chex.Array | None,
    target_mono: chex.Array,
    reward: str,
) -> SepOut:
    """f_B, f_M (frozen), then f_R on the previous M'' (None: an episode's first step)."""
    bin_sep, mono, _ = separate(
        net, seps.params, seps.batch_stats, mix_log1p, target_class, train=False
    )
    bin_sep, mono = jax.lax.stop_gradient((bin_sep, mono))
    prev = mono if prev_refined is None else prev_refined
    refined = apply_refiner(net, refiner.params, refiner.batch_stats, mono, prev)
    return SepOut(
        bin_sep=bin_sep,
        mono=mono,
        refined=refined,
        prev_refined=prev,
        loss_r=refiner_loss(refined, target_mono, reward),
    )


def policy_apply(learner: Learner, net: NetConfig, params, h0, inputs: dict, episode_start,
                 prepared: bool = False):  # fmt: skip
    """Time-major policy on the learner's inputs stacked [T, N, ...] -> (h_T, logits
    [T, N, A], values [T, N]). `net` is the policy's NetConfig (LearnerSpec.policy_net).
    An auxiliary head in `params` (training only) is ignored. `prepared`: `inputs` went
    through `learner.prepare` already."""
    return learner.call(net, {"params": params}, h0, inputs, episode_start, prepared)


def policy_apply_aux(learner: Learner, net: NetConfig, params, h0, inputs: dict, episode_start,
                     prepared: bool = False):  # fmt: skip
    """`policy_apply` plus the auxiliary head's prediction [T, N, aux_dim]."""
    out, state = learner.call(net, {"params": params}, h0, inputs, episode_start, prepared,
                              mutable=["intermediates"])  # fmt: skip
    (aux,) = state["intermediates"]["actor_critic"]["aux"]
    return (*out, aux)


def policy_step(learner: Learner, net: NetConfig, params, carry: EnvCarry):
    """One acting step of the GRU policy on the carried observation: (h_t, logits, value)."""
    inputs = jax.tree.map(lambda x: x[None], learner.inputs(carry))
    h, logits, value = policy_apply(learner, net, params, carry.h, inputs,
                                    carry.episode_start[None])  # fmt: skip
    return h, logits[0], value[0]


def initial_gru_state(net: NetConfig, n: int) -> chex.Array:
    """h_{-1}: the GRU state before an episode's first step, zero (paper / orig) [n, H]."""
    return jnp.zeros((n, net.gru_hidden), jnp.float32)


@partial(jax.jit, static_argnums=(1, 2, 3))
def init_policy(key: chex.PRNGKey, learner: Learner, net: NetConfig, rgb_shape: tuple[int, int]):
    """The policy's parameters (`net`: LearnerSpec.policy_net). Jitted as the separators' init."""
    ex = learner.example_inputs(rgb_shape)
    args = [ex[k] for k in learner.input_names]
    h0 = initial_gru_state(net, 1)
    return learner.module(net).init(key, h0, *args, jnp.ones((1, 1), bool))["params"]


# --------------------------------------------------------------------------------------------
# Env batch
# --------------------------------------------------------------------------------------------


def _views(spec: LearnerSpec, rgb: chex.Array) -> chex.Array:
    return rgb if spec.learner.vision else jnp.zeros_like(rgb)


def reset_carry(
    key: chex.PRNGKey,
    spec: LearnerSpec,
    seps: SeparatorState,
    refiner: RefinerState,
    banks: Banks,
    n_envs: int | None = None,
) -> EnvCarry:
    """Fresh lock-step episodes: observation 0, M''_0 = f_R(M~_0, M~_0), zero GRU state."""
    n = n_envs or spec.num_envs
    obs, env_state = jax.vmap(core.reset, in_axes=(0, None, None))(
        jax.random.split(key, n), spec.env, banks
    )
    sep = observe_separators(
        spec.net, seps, refiner, obs.mix_mag, obs.target_class, None,
        env_state.target_mono_mag, spec.ppo.reward,
    )  # fmt: skip
    return EnvCarry(
        env_state=env_state,
        rgb=_views(spec, obs.rgb),
        sep=sep,
        h=initial_gru_state(spec.net, n),
        episode_start=jnp.ones((n,), bool),
        ep_return=jnp.zeros((n,), jnp.float32),
        t=jnp.int32(0),
        **spec.learner.init_memory(obs, env_state, banks),
    )


def env_step(
    key: chex.PRNGKey,
    spec: LearnerSpec,
    seps: SeparatorState,
    refiner: RefinerState,
    banks: Banks,
    carry: EnvCarry,
    action: chex.Array,
):
    """Step every env, run the separators on the new observation, and compute the learner's
    reward. Returns (carry with the new observation (h untouched), reward [N], done [])."""
    n = action.shape[0]
    learner = spec.learner
    env_action, memory, ctx = learner.filter_action(carry, action)
    obs, env_state, nav_reward, done, _ = jax.vmap(core.step, in_axes=(0, 0, 0, None, None))(
        jax.random.split(key, n), carry.env_state, env_action, spec.env, banks
    )
    sep = observe_separators(
        spec.net, seps, refiner, obs.mix_mag, obs.target_class, carry.sep.refined,
        env_state.target_mono_mag, spec.ppo.reward,
    )  # fmt: skip
    memory = {**carry.memory, **memory}
    memory.update(learner.update_memory(memory, obs, env_state))
    reward = learner.reward(
        StepContext(loss_before=carry.sep.loss_r, loss_after=sep.loss_r, nav_reward=nav_reward,
                    done=done, env_state=env_state, memory=memory, **ctx),
        spec.ppo.terminal_coef,
    )  # fmt: skip
    new = carry.replace(
        env_state=env_state,
        rgb=_views(spec, obs.rgb),
        sep=sep,
        episode_start=jnp.zeros((n,), bool),
        ep_return=carry.ep_return + reward,
        t=carry.t + 1,
        **memory,
    )
    return new, reward, done[0]


def final_metrics(spec: LearnerSpec, carry: EnvCarry) -> dict:
    """Separation quality of the current (final) observation, GT phase, mean over envs."""
    es = carry.env_state
    pred = dsp.separation_metrics(
        carry.sep.refined, es.target_mono_mag, es.target_mono_phase, stft_kind="orig"
    )
    passive = dsp.separation_metrics(
        carry.sep.mono, es.target_mono_mag, es.target_mono_phase, stft_kind="orig"
    )
    return {
        "si_sdr": jnp.mean(pred["si_sdr"]),
        "stft_distance": jnp.mean(pred["stft_distance"]),
        "si_sdr_passive": jnp.mean(passive["si_sdr"]),
        "L_R": jnp.mean(carry.sep.loss_r),
        "return": jnp.mean(carry.ep_return),
        **spec.learner.episode_metrics(carry),
    }


def rollout(
    key: chex.PRNGKey,
    spec: LearnerSpec,
    policy_params,
    refiner: RefinerState,
    seps: SeparatorState,
    banks: Banks,
    carry: EnvCarry,
    constrain: Constrain = no_constraint,
) -> tuple[EnvCarry, ppo.Transition, SepTrace]:
    """`spec.rollout` steps (lax.scan) of the vmapped env + separators + policy.

    Returns (carry, transitions [T, N], separator trace [T, N])."""
    learner, net = spec.learner, spec.policy_net

    def one(carry: EnvCarry, k):
        k_act, k_env = jax.random.split(k)
        h, logits, value = policy_step(learner, net, policy_params, carry)
        action, logp = ppo.sample_action(k_act, logits)
        new, reward, done = env_step(k_env, spec, seps, refiner, banks, carry, action)
        new = constrain(new.replace(h=h), 0)
        tr = ppo.Transition(
            inputs=learner.inputs(carry),
            episode_start=carry.episode_start,
            action=action,
            log_prob=logp,
            value=value,
            reward=reward,
            done=jnp.broadcast_to(done, reward.shape),
            aux_target=core.target_direction_vector(carry.env_state, banks)
            if spec.aux_dim else None,
        )
        trace = SepTrace(mono=carry.sep.mono, prev_refined=carry.sep.prev_refined,
                         loss_r=carry.sep.loss_r)  # fmt: skip
        return new, (tr, trace)

    carry, (trs, trace) = jax.lax.scan(one, carry, jax.random.split(key, spec.rollout))
    return carry, constrain(trs, 1), constrain(trace, 1)
