"""Move2Hear policy training as one jitted chunk: rollouts with the separators in the loop, PPO
for the policy (pi_Q or pi_N), cyclic on-policy training of the acoustic memory refiner f_R.

Per step of a rollout (paper §3.1-3.3), for every env:
  B~_t, M~_t = f_B, f_M(mixture_t)         frozen, pretrained, eval mode
  M''_t      = f_R(M~_t, M''_{t-1})        current f_R, eval-mode BN; M''_{-1} = M~_0
  a_t ~ pi(E_V(V_t), E_B(B~_t), E_M(M~_t, M''_t), h_{t-1})   separator outputs stop_gradient'ed

Quality reward of pi_Q. Our episode has T actions a_0..a_{T-1} and T + 1 observations 0..T
(observation 0 at reset); L^R_t is f_R's loss on observation t against M^G:
  r_t = L^R_t - L^R_{t+1}  (t = 0..T-1),   plus  -10 L^R_T  at t = T - 1,
so the return is L^R_0 - 11 L^R_T. This is the paper's equation with its t = 1..T-1 shifted to
0-based actions; the original code loses its last action to habitat's auto-reset (its final
prediction is on the T-th observation, after T - 1 moves), we keep it, and the final metric is
on observation T. L^R is the paper's L1 (mean over bins) or, with `reward="nmse"`, the original
code's MSE(M'', M^G) / mean(M^G^2). pi_N gets the env's navigation reward (+1 per metre gained).

The learned baselines (paper §4, supplement "Baselines") train here too, each with its own f_R
on its own episodes: kind "novelty" (E_V-only policy, reward 1/sqrt(n(s_{t+1})) with n the visit
count of the grid node within the episode, counted after the visit) and kind "avnav" (AV
Navigator: E_V + an encoder of the mixture (+) target class, a fourth action Stop, reward +10 for
Stop on the target's node, +-0.25 per metre of geodesic progress, -0.01 per executed action;
after Stop the agent holds its pose, gets no reward, and its actions are ignored).

Cyclic training (paper §3.3, orig): a cycle is U rollouts, each followed by one PPO update of the
policy, then U refiner updates on the cycle's stored rollouts: L1(M''_t, M^G) with f_R
teacher-forced on the stored (M~_t, M''_{t-1}), so all steps are independent and train in
parallel. Episodes are lock-step and their length is a multiple of the rollout, so envs reset
only at rollout starts (near: every rollout is one episode; far: T = 100 spans 5 rollouts and
the env state, GRU state and M''_{t-1} are carried across them).

`make_chunk(spec)` returns `chunk(state, key, seps, banks) -> (state, metrics)`; the frozen
separators and the banks are arguments, never closed over. Update i draws its randomness from
fold_in(key, i), so a run resumed from a checkpoint repeats an uninterrupted one exactly.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import chex
import jax
import jax.numpy as jnp
import optax
from flax import struct

from m2h_jax import dsp
from m2h_jax.env import core
from m2h_jax.env.types import NUM_ACTIONS, Banks, EnvParams
from m2h_jax.nets import (
    AcousticMemoryRefiner,
    AVNavigatorPolicy,
    Move2HearPolicy,
    NetConfig,
    NoveltyPolicy,
)
from m2h_jax.rl import ppo
from m2h_jax.rl.pretrain import SeparatorState, separate

Constrain = Callable[[Any, int], Any]  # (tree, env axis) -> tree with the env axis sharded
Kind = Literal["quality", "nav", "novelty", "avnav"]
STOP = NUM_ACTIONS  # the AV Navigator's fourth action
NOOP = -1  # the env's "hold the pose" action
AVNAV_SUCCESS, AVNAV_PER_METRE, AVNAV_PER_STEP = 10.0, 0.25, 0.01  # supplement


def _no_constraint(tree: Any, axis: int) -> Any:
    return tree


# --------------------------------------------------------------------------------------------
# State
# --------------------------------------------------------------------------------------------


@struct.dataclass
class RefinerState:
    """f_R: parameters, BatchNorm statistics, Adam state."""

    params: Any
    batch_stats: Any
    opt_state: Any


@struct.dataclass
class PolicyState:
    """E_V, E_B, E_M + GRU actor-critic (pi_Q or pi_N) and its Adam state."""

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
    # Only for the learned baselines (None otherwise, so Move2Hear's tree is unchanged):
    mix: chex.Array | None = None  # avnav: the observed log1p mixture [N, 512, 32, 2]
    stopped: chex.Array | None = None  # avnav: [N] bool, Stop was taken
    visits: chex.Array | None = None  # novelty: [N, max_nodes] int32 visit counts


@struct.dataclass
class TrainState:
    policy: PolicyState
    refiner: RefinerState
    carry: EnvCarry
    update: chex.Array  # [] int32 PPO updates (rollouts) done


@struct.dataclass
class Transition:
    """One rollout step, stored time-major [T, N, ...]."""

    inputs: dict  # the policy's observation (policy_inputs)
    mono: chex.Array
    prev_refined: chex.Array
    loss_r: chex.Array  # L^R_t
    episode_start: chex.Array
    action: chex.Array
    log_prob: chex.Array
    value: chex.Array
    reward: chex.Array
    done: chex.Array
    aux_target: chex.Array | None = None  # [N, 2] (cos, sin) target azimuth (spec.aux_coef)


@struct.dataclass
class RefinerBatch:
    """Teacher-forced f_R examples: f_R(mono, prev_refined) should give target ([K, 512, 32])."""

    mono: chex.Array
    prev_refined: chex.Array
    target: chex.Array


# --------------------------------------------------------------------------------------------
# Static specification
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LearnerSpec:
    """Static description of one policy's training (hashable: it fixes shapes and loops).

    kind "quality": pi_Q with the quality reward; "nav": pi_N with the navigation reward;
    "novelty" / "avnav": the learned baselines (module docstring).
    """

    net: NetConfig
    env: EnvParams
    kind: Kind = "quality"
    num_envs: int = 16
    rollout: int = 20
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.1
    clip_value_loss: bool = True
    normalize_advantage: bool = True
    epochs: int = 4
    minibatches: int = 1
    value_coef: float = 0.5
    entropy_coef: float = 0.01
    lr: float = 1e-4
    refiner_lr: float = 5e-4
    adam_eps: float = 1e-5
    max_grad_norm: float = 0.5
    linear_decay: bool = True
    cycle: int = 6
    refiner_epochs: int = 4
    refiner_minibatches: int = 1
    refiner_batch: int = 0
    reward: Literal["l1", "nmse"] = "l1"
    terminal_coef: float = 10.0
    total_updates: int = 600
    chunk_cycles: int = 1
    vision: bool = True  # False: the policy sees blank views (Table 3, "w/o vision")
    # > 0: the GRU state also regresses the target's egocentric direction (cos, sin), a
    # privileged training-only signal (ppo.nav_aux_coef; pi_N and the AV Navigator only).
    aux_coef: float = 0.0

    def __post_init__(self) -> None:
        assert self.env.max_steps % self.rollout == 0, "episodes must end at rollout ends"
        assert self.num_envs % self.minibatches == 0
        assert self.total_updates % self.cycle == 0

    @property
    def policy_net(self) -> NetConfig:
        """The policy's NetConfig (the AV Navigator has a fourth action, Stop)."""
        return self.net.replace(n_actions=NUM_ACTIONS + 1) if self.kind == "avnav" else self.net

    @property
    def aux_dim(self) -> int:
        """Outputs of the policy's auxiliary head: 2, (cos, sin) of the target's azimuth."""
        return AUX_DIM if self.aux_coef > 0 else 0

    @property
    def refiner_examples(self) -> int:
        return self.cycle * (self.rollout + 1) * self.num_envs

    @property
    def refiner_pass(self) -> int:
        return self.refiner_batch or self.refiner_examples


LEARNERS = ("move2hear", "novelty", "avnav", "novision")
AUX_DIM = 2
AUX_KINDS = ("nav", "avnav")  # the learners that hear the target and must find it


def training_spec(cfg, spec: LearnerSpec) -> LearnerSpec:
    """The spec that training episodes are drawn with: far-target starts within
    `ppo.nav_start_range` of every source when it is set (a curriculum of closer starts),
    else `spec` itself. Validation and evaluation keep `spec`, the world's range."""
    r = cfg.ppo.nav_start_range
    if spec.env.task != "far" or r is None:
        return spec
    return dataclasses.replace(spec, env=spec.env.replace(far_start_range=tuple(r)))


def spec_from_config(
    cfg, task: Literal["near", "far"], net: NetConfig, learner: str = "move2hear"
) -> LearnerSpec:
    """pi_Q trains on near-target episodes, pi_N on far-target ones (paper §3.2); the learned
    baselines `learner="novelty"` / `"avnav"` on the task's episodes; `"novision"` is Move2Hear
    with blank views (the paper's Table 3 ablation "w/o vision")."""
    if learner not in LEARNERS:
        raise ValueError(f"learner: expected one of {LEARNERS}, got {learner!r}")
    p = cfg.ppo
    m2h = "quality" if task == "near" else "nav"
    kind = {"move2hear": m2h, "novision": m2h}.get(learner, learner)
    # The episode rules come from the world config that the scenes were accepted under.
    rules = dict(
        num_sources=p.num_sources,
        min_source_separation=cfg.world.min_source_separation,
        far_start_range=tuple(cfg.world.far_start_range),
    )
    steps = p.near_steps if task == "near" else p.far_steps
    reward = "nav" if kind in ("nav", "avnav") else "none"
    env = EnvParams(task=task, max_steps=steps, reward=reward, **rules)
    # Paper: 0.01 for pi_Q, 0.2 for pi_N; ppo.entropy_coef sets both, nav_entropy_coef pi_N's.
    ent = p.entropy_coef if p.entropy_coef is not None else (0.01 if kind == "quality" else 0.2)
    if kind != "quality" and p.nav_entropy_coef is not None:
        ent = p.nav_entropy_coef
    aux = p.nav_aux_coef if kind in AUX_KINDS and task == "far" else 0.0  # "far_only"
    lr = p.nav_lr if kind != "quality" and p.nav_lr is not None else p.lr
    return LearnerSpec(
        net=net, env=env, kind=kind, num_envs=p.num_envs, rollout=p.rollout, gamma=p.gamma,
        gae_lambda=p.gae_lambda, clip=p.clip, clip_value_loss=p.clip_value_loss,
        normalize_advantage=p.normalize_advantage, epochs=p.epochs, minibatches=p.minibatches,
        value_coef=p.value_coef, entropy_coef=ent, lr=lr, refiner_lr=p.refiner_lr,
        adam_eps=p.adam_eps, max_grad_norm=p.max_grad_norm, linear_decay=p.linear_decay,
        cycle=p.cycle, refiner_epochs=p.refiner_epochs, refiner_minibatches=p.refiner_minibatches,
        refiner_batch=p.refiner_batch, reward=p.reward, terminal_coef=p.terminal_coef,
        total_updates=p.updates, chunk_cycles=p.chunk_cycles, vision=learner != "novision",
        aux_coef=aux,
    )  # fmt: skip


def policy_optimizer(spec: LearnerSpec) -> optax.GradientTransformation:
    steps = spec.total_updates * spec.epochs * spec.minibatches if spec.linear_decay else None
    return ppo.make_optimizer(spec.lr, spec.adam_eps, spec.max_grad_norm, steps)


def refiner_optimizer(spec: LearnerSpec) -> optax.GradientTransformation:
    per_update = spec.refiner_epochs * spec.refiner_minibatches
    steps = spec.total_updates * per_update if spec.linear_decay else None
    return ppo.make_optimizer(spec.refiner_lr, spec.adam_eps, spec.max_grad_norm, steps)


# --------------------------------------------------------------------------------------------
# Networks in the loop
# --------------------------------------------------------------------------------------------


def refiner_loss(pred: chex.Array, target: chex.Array, kind: str) -> chex.Array:
    """L^R per example [..., 512, 32] -> [...]: paper L1, or orig normalised MSE."""
    if kind == "l1":
        return jnp.mean(jnp.abs(pred - target), axis=(-2, -1))
    mse = jnp.mean((pred - target) ** 2, axis=(-2, -1))
    return mse / jnp.maximum(jnp.mean(target**2, axis=(-2, -1)), 1e-8)


def apply_refiner(net: NetConfig, params, batch_stats, mono, prev_refined) -> chex.Array:
    return AcousticMemoryRefiner(net).apply(
        {"params": params, "batch_stats": batch_stats}, mono, prev_refined, train=False
    )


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


def policy_inputs(kind: Kind, carry: EnvCarry) -> dict:
    """What each kind of policy observes at the carried step ([N, ...] arrays)."""
    if kind == "novelty":
        return {"rgb": carry.rgb}
    if kind == "avnav":
        return {"rgb": carry.rgb, "mix": carry.mix,
                "target_class": carry.env_state.src_classes[:, 0]}  # fmt: skip
    return {"rgb": carry.rgb, "bin_sep": carry.sep.bin_sep, "mono": carry.sep.mono,
            "refined": carry.sep.refined}  # fmt: skip


def _policy_call(net: NetConfig, params, h0, inputs: dict, episode_start, kind: Kind,
                 aux_dim: int = 0, **apply_kw):  # fmt: skip
    sg = jax.lax.stop_gradient
    v = {"params": params}
    if kind == "novelty":
        return NoveltyPolicy(net).apply(v, h0, inputs["rgb"], episode_start, **apply_kw)
    if kind == "avnav":
        return AVNavigatorPolicy(net, aux_dim).apply(
            v, h0, inputs["rgb"], inputs["mix"], inputs["target_class"], episode_start,
            **apply_kw,
        )  # fmt: skip
    return Move2HearPolicy(net, aux_dim).apply(
        v, h0, inputs["rgb"], sg(inputs["bin_sep"]), sg(inputs["mono"]), sg(inputs["refined"]),
        episode_start, **apply_kw,
    )  # fmt: skip


def policy_apply(net: NetConfig, params, h0, inputs: dict, episode_start, kind: Kind = "quality"):
    """Time-major policy of `kind` on `policy_inputs` stacked [T, N, ...] -> (h_T, logits
    [T, N, A], values [T, N]). `net` is the policy's NetConfig (LearnerSpec.policy_net).
    An auxiliary head in `params` (training only) is ignored."""
    return _policy_call(net, params, h0, inputs, episode_start, kind)


def policy_apply_aux(net: NetConfig, params, h0, inputs: dict, episode_start, kind: Kind,
                     aux_dim: int):  # fmt: skip
    """`policy_apply` plus the auxiliary head's prediction [T, N, aux_dim]."""
    out, state = _policy_call(net, params, h0, inputs, episode_start, kind, aux_dim,
                              mutable=["intermediates"])  # fmt: skip
    (aux,) = state["intermediates"]["actor_critic"]["aux"]
    return (*out, aux)


def policy_step(net: NetConfig, params, carry: EnvCarry, kind: Kind = "quality"):
    """One acting step of the GRU policy on the carried observation: (h_t, logits, value)."""
    inputs = jax.tree.map(lambda x: x[None], policy_inputs(kind, carry))
    h, logits, value = policy_apply(
        net, params, carry.h, inputs, carry.episode_start[None], kind
    )
    return h, logits[0], value[0]


def init_policy(
    key: chex.PRNGKey, net: NetConfig, rgb_shape: tuple[int, int], kind: Kind = "quality",
    aux_dim: int = 0,
):
    h, w = rgb_shape
    z = jnp.zeros
    f, t = dsp.N_BINS, dsp.N_FRAMES
    inputs = {"rgb": z((1, 1, h, w, 3), jnp.uint8)}
    if kind == "avnav":
        inputs.update(mix=z((1, 1, f, t, 2)), target_class=z((1, 1), jnp.int32))
    elif kind != "novelty":
        inputs.update(bin_sep=z((1, 1, f, t, 2)), mono=z((1, 1, f, t)), refined=z((1, 1, f, t)))
    if kind == "novelty":
        module = NoveltyPolicy(net)
    else:
        module = (AVNavigatorPolicy if kind == "avnav" else Move2HearPolicy)(net, aux_dim)
    args = [inputs[k] for k in inputs]
    return module.init(key, z((1, net.gru_hidden)), *args, jnp.ones((1, 1), bool))["params"]


def init_refiner(key: chex.PRNGKey, net: NetConfig, opt: optax.GradientTransformation):
    x = jnp.zeros((2, dsp.N_BINS, dsp.N_FRAMES))
    v = AcousticMemoryRefiner(net).init(key, x, x, train=False)
    return RefinerState(
        params=v["params"], batch_stats=v["batch_stats"], opt_state=opt.init(v["params"])
    )


# --------------------------------------------------------------------------------------------
# Env batch
# --------------------------------------------------------------------------------------------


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
        env_state.target_mono_mag, spec.reward,
    )  # fmt: skip
    extra = {}
    if spec.kind == "avnav":
        extra = dict(mix=obs.mix_mag, stopped=jnp.zeros((n,), bool))
    elif spec.kind == "novelty":
        counts = jnp.zeros((n, banks.scenes.node_mask.shape[1]), jnp.int32)
        extra = dict(visits=counts.at[jnp.arange(n), env_state.node].set(1))
    return EnvCarry(
        env_state=env_state,
        rgb=obs.rgb if spec.vision else jnp.zeros_like(obs.rgb),
        sep=sep,
        h=jnp.zeros((n, spec.net.gru_hidden), jnp.float32),
        episode_start=jnp.ones((n,), bool),
        ep_return=jnp.zeros((n,), jnp.float32),
        t=jnp.int32(0),
        **extra,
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
    """Step every env, run the separators on the new observation, and compute the reward.

    `action` may hold STOP where the carry tracks `stopped` (avnav). Returns (carry with the new
    observation (h untouched), reward [N], done [])."""
    n = action.shape[0]
    extra: dict = {}
    if carry.stopped is not None:
        active = ~carry.stopped
        stop_now = (action == STOP) & active
        action = jnp.where(active & ~stop_now, action, NOOP)
        extra["stopped"] = carry.stopped | stop_now
    obs, env_state, nav_reward, done, _ = jax.vmap(core.step, in_axes=(0, 0, 0, None, None))(
        jax.random.split(key, n), carry.env_state, action, spec.env, banks
    )
    sep = observe_separators(
        spec.net, seps, refiner, obs.mix_mag, obs.target_class, carry.sep.refined,
        env_state.target_mono_mag, spec.reward,
    )  # fmt: skip
    if carry.visits is not None:
        extra["visits"] = carry.visits.at[jnp.arange(n), env_state.node].add(1)
    if carry.mix is not None:
        extra["mix"] = obs.mix_mag
    if spec.kind == "quality":
        # r_t = L^R_t - L^R_{t+1}, and -10 L^R_T after the episode's last action.
        reward = carry.sep.loss_r - sep.loss_r - spec.terminal_coef * sep.loss_r * done
    elif spec.kind == "novelty":
        count = jnp.take_along_axis(extra["visits"], env_state.node[:, None], axis=1)[:, 0]
        reward = jax.lax.rsqrt(count.astype(jnp.float32))
    elif spec.kind == "avnav":
        at_target = env_state.node == env_state.src_nodes[:, 0]
        step_reward = AVNAV_PER_METRE * nav_reward - AVNAV_PER_STEP
        reward = jnp.where(active, step_reward, 0.0) + AVNAV_SUCCESS * (stop_now & at_target)
    else:
        reward = nav_reward
    new = carry.replace(
        env_state=env_state,
        rgb=obs.rgb if spec.vision else jnp.zeros_like(obs.rgb),
        sep=sep,
        episode_start=jnp.zeros((n,), bool),
        ep_return=carry.ep_return + reward,
        t=carry.t + 1,
        **extra,
    )
    return new, reward, done[0]


def final_metrics(carry: EnvCarry) -> dict:
    """Separation quality of the current (final) observation, GT phase, mean over envs."""
    es = carry.env_state
    pred = dsp.separation_metrics(
        carry.sep.refined, es.target_mono_mag, es.target_mono_phase, stft_kind="orig"
    )
    passive = dsp.separation_metrics(
        carry.sep.mono, es.target_mono_mag, es.target_mono_phase, stft_kind="orig"
    )
    m = {
        "si_sdr": jnp.mean(pred["si_sdr"]),
        "stft_distance": jnp.mean(pred["stft_distance"]),
        "si_sdr_passive": jnp.mean(passive["si_sdr"]),
        "L_R": jnp.mean(carry.sep.loss_r),
        "return": jnp.mean(carry.ep_return),
    }
    if carry.stopped is not None:  # avnav: Stop taken on the target's node
        m["success"] = jnp.mean(carry.stopped & (es.node == es.src_nodes[:, 0]))
    return m


# --------------------------------------------------------------------------------------------
# Rollout, PPO update, refiner update
# --------------------------------------------------------------------------------------------


def rollout(
    key: chex.PRNGKey,
    spec: LearnerSpec,
    policy_params,
    refiner: RefinerState,
    seps: SeparatorState,
    banks: Banks,
    carry: EnvCarry,
    constrain: Constrain = _no_constraint,
) -> tuple[EnvCarry, Transition, chex.Array]:
    """`spec.rollout` steps (lax.scan) of the vmapped env + separators + policy.

    Returns (carry, transitions [T, N], done [T] of the lock-step episode)."""

    def one(carry: EnvCarry, k):
        k_act, k_env = jax.random.split(k)
        h, logits, value = policy_step(spec.policy_net, policy_params, carry, spec.kind)
        action, logp = ppo.sample_action(k_act, logits)
        new, reward, done = env_step(k_env, spec, seps, refiner, banks, carry, action)
        new = constrain(new.replace(h=h), 0)
        tr = Transition(
            inputs=policy_inputs(spec.kind, carry),
            mono=carry.sep.mono,
            prev_refined=carry.sep.prev_refined,
            loss_r=carry.sep.loss_r,
            episode_start=carry.episode_start,
            action=action,
            log_prob=logp,
            value=value,
            reward=reward,
            done=jnp.broadcast_to(done, reward.shape),
            aux_target=core.target_direction_vector(carry.env_state, banks)
            if spec.aux_dim else None,
        )
        return new, tr

    carry, trs = jax.lax.scan(one, carry, jax.random.split(key, spec.rollout))
    return carry, constrain(trs, 1), trs.done[:, 0]


def refiner_batch_from(trs: Transition, carry: EnvCarry) -> RefinerBatch:
    """The rollout's T stored steps plus the final observation: [T + 1, N, 512, 32] each."""
    mono = jnp.concatenate([trs.mono, carry.sep.mono[None]], axis=0)
    prev = jnp.concatenate([trs.prev_refined, carry.sep.prev_refined[None]], axis=0)
    target = carry.env_state.target_mono_mag  # constant within an episode; rollouts never span two
    return RefinerBatch(mono=mono, prev_refined=prev, target=jnp.broadcast_to(target, mono.shape))


def ppo_policy_update(
    key: chex.PRNGKey,
    spec: LearnerSpec,
    policy: PolicyState,
    opt: optax.GradientTransformation,
    trs: Transition,
    h0: chex.Array,
    bootstrap_value: chex.Array,
    update: chex.Array,
) -> tuple[PolicyState, dict]:
    """GAE (episode ends are terminations; nothing is truncated) and the PPO update."""
    adv, ret = ppo.compute_gae(
        trs.reward, trs.value, bootstrap_value, trs.done, jnp.zeros_like(trs.done),
        spec.gamma, spec.gae_lambda,
    )  # fmt: skip
    frac = 1.0 - update / spec.total_updates if spec.linear_decay else 1.0
    hp = ppo.PPOHyper(
        clip=spec.clip * frac,
        value_coef=spec.value_coef,
        entropy_coef=spec.entropy_coef,
        clip_value_loss=spec.clip_value_loss,
        normalize_advantage=spec.normalize_advantage,
        epochs=spec.epochs,
        minibatches=spec.minibatches,
        aux_coef=spec.aux_coef,
    )
    batch = ppo.SequenceBatch(
        inputs=trs.inputs,
        h0=h0,
        episode_start=trs.episode_start,
        actions=trs.action,
        log_probs=trs.log_prob,
        values=trs.value,
        advantages=adv,
        returns=ret,
        aux_targets=trs.aux_target,
    )

    def apply_fn(p, h, inputs, start):
        if spec.aux_dim:
            return policy_apply_aux(spec.policy_net, p, h, inputs, start, spec.kind,
                                    spec.aux_dim)[1:]  # fmt: skip
        _, logits, values = policy_apply(spec.policy_net, p, h, inputs, start, spec.kind)
        return logits, values

    params, opt_state, m = ppo.ppo_update(
        key, policy.params, policy.opt_state, opt, apply_fn, batch, hp
    )
    return PolicyState(params=params, opt_state=opt_state), m


def refiner_update(
    key: chex.PRNGKey,
    spec: LearnerSpec,
    refiner: RefinerState,
    opt: optax.GradientTransformation,
    data: RefinerBatch,
) -> tuple[RefinerState, dict]:
    """One refiner update: `refiner_epochs` passes of L1(f_R(M~_t, M''_{t-1}), M^G) (train-mode
    BN) over the flat examples [K, 512, 32], each pass in `refiner_minibatches` minibatches."""
    k = data.mono.shape[0]
    n_pass = min(spec.refiner_pass, k)
    mb = n_pass // spec.refiner_minibatches

    def loss_fn(params, stats, b: RefinerBatch):
        pred, new = AcousticMemoryRefiner(spec.net).apply(
            {"params": params, "batch_stats": stats}, b.mono, b.prev_refined, train=True,
            mutable=["batch_stats"],
        )  # fmt: skip
        return jnp.mean(jnp.abs(pred - b.target)), new["batch_stats"]

    grad_fn = jax.value_and_grad(loss_fn, has_aux=True)

    def step(r: RefinerState, idx):
        b = jax.tree.map(lambda x: jnp.take(x, idx, axis=0), data)
        (loss, stats), g = grad_fn(r.params, r.batch_stats, b)
        upd, o = opt.update(g, r.opt_state, r.params)
        new = RefinerState(params=optax.apply_updates(r.params, upd), batch_stats=stats,
                           opt_state=o)  # fmt: skip
        return new, {"refiner_loss": loss, "refiner_grad_norm": optax.tree.norm(g)}

    def epoch(r, kk):
        perm = jax.random.permutation(kk, k)[: mb * spec.refiner_minibatches]
        return jax.lax.scan(step, r, perm.reshape(spec.refiner_minibatches, mb))

    refiner, m = jax.lax.scan(epoch, refiner, jax.random.split(key, spec.refiner_epochs))
    return refiner, jax.tree.map(jnp.mean, m)


def flatten_refiner_data(data: RefinerBatch) -> RefinerBatch:
    f, t = dsp.N_BINS, dsp.N_FRAMES
    return jax.tree.map(lambda x: x.reshape(-1, f, t), data)


# --------------------------------------------------------------------------------------------
# Init and the chunk
# --------------------------------------------------------------------------------------------


def init_train_state(
    key: chex.PRNGKey,
    spec: LearnerSpec,
    seps: SeparatorState,
    banks: Banks,
    refiner_init: RefinerState | None = None,
) -> TrainState:
    k_pol, k_ref, k_env = jax.random.split(key, 3)
    rgb_shape = tuple(banks.scenes.rgb.shape[-3:-1])
    params = init_policy(k_pol, spec.policy_net, rgb_shape, spec.kind, spec.aux_dim)
    ropt = refiner_optimizer(spec)
    refiner = init_refiner(k_ref, spec.net, ropt) if refiner_init is None else refiner_init
    return TrainState(
        policy=PolicyState(params=params, opt_state=policy_optimizer(spec).init(params)),
        refiner=refiner,
        carry=reset_carry(k_env, spec, seps, refiner, banks),
        update=jnp.int32(0),
    )


def make_cycle(spec: LearnerSpec, constrain: Constrain = _no_constraint):
    """`cycle(state, key, seps, banks) -> (state, metrics)`: U rollouts + PPO updates, then U
    refiner updates on the cycle's stored rollouts."""
    popt, ropt = policy_optimizer(spec), refiner_optimizer(spec)
    T = spec.env.max_steps

    def policy_phase(state: TrainState, key, seps, banks):
        k = jax.random.fold_in(key, state.update)
        k_reset, k_roll, k_ppo = jax.random.split(k, 3)
        carry = jax.lax.cond(
            state.carry.t >= T,
            lambda: constrain(reset_carry(k_reset, spec, seps, state.refiner, banks), 0),
            lambda: state.carry,
        )
        h0 = carry.h
        carry, trs, _ = rollout(
            k_roll, spec, state.policy.params, state.refiner, seps, banks, carry, constrain
        )
        _, _, boot = policy_step(spec.policy_net, state.policy.params, carry, spec.kind)
        policy, m = ppo_policy_update(k_ppo, spec, state.policy, popt, trs, h0, boot, state.update)
        ended = carry.t >= T
        fin = jax.lax.cond(
            ended, lambda: final_metrics(carry), lambda: jax.tree.map(jnp.zeros_like,
                                                                      final_metrics(carry)),
        )  # fmt: skip
        m = {**m, **{f"episode_{k}": v for k, v in fin.items()}}
        m["episodes_ended"] = ended.astype(jnp.float32)
        m["reward"] = jnp.mean(trs.reward)
        m["value"] = jnp.mean(trs.value)
        m["L_R_rollout"] = jnp.mean(trs.loss_r)
        m["distance_to_target"] = jnp.mean(
            banks.scenes.geodesic[
                carry.env_state.scene, carry.env_state.node, carry.env_state.src_nodes[:, 0]
            ]
        )
        new = state.replace(policy=policy, carry=carry, update=state.update + 1)
        return new, (refiner_batch_from(trs, carry), m)

    def cycle(state: TrainState, key, seps, banks):
        def body(s, _):
            return policy_phase(s, key, seps, banks)

        state, (data, m) = jax.lax.scan(body, state, None, length=spec.cycle)
        data = flatten_refiner_data(data)
        # Episode metrics averaged over the rollouts where an episode ended.
        n_end = jnp.maximum(jnp.sum(m["episodes_ended"]), 1.0)
        m = {
            k: (jnp.sum(v) / n_end if k.startswith("episode_") else jnp.mean(v))
            for k, v in m.items()
        }

        def ref_body(r, i):
            kr = jax.random.fold_in(jax.random.fold_in(key, state.update), 1000 + i)
            return refiner_update(kr, spec, r, ropt, data)

        refiner, mr = jax.lax.scan(ref_body, state.refiner, jnp.arange(spec.cycle))
        m.update(jax.tree.map(jnp.mean, mr))
        return state.replace(refiner=refiner), m

    return cycle


def make_chunk(spec: LearnerSpec, constrain: Constrain = _no_constraint, jit: bool = True):
    """`chunk(state, key, seps, banks) -> (state, metrics)`: `spec.chunk_cycles` cycles."""
    cycle = make_cycle(spec, constrain)

    def chunk(state: TrainState, key, seps: SeparatorState, banks: Banks):
        def body(s, _):
            return cycle(s, key, seps, banks)

        state, m = jax.lax.scan(body, state, None, length=spec.chunk_cycles)
        m = jax.tree.map(jnp.mean, m)
        m["all_finite"] = jnp.all(
            jnp.array([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(state.policy.params)]
                      + [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(state.refiner.params)])
        ).astype(jnp.float32)  # fmt: skip
        return state, m

    return jax.jit(chunk) if jit else chunk


def make_train(spec: LearnerSpec):
    """PureJaxRL-style `train(key, seps, banks) -> (state, metrics per chunk)`: the whole
    training in one jitted function (the CLI instead loops over chunks for checkpoints)."""
    chunk = make_chunk(spec, jit=False)
    n_chunks = spec.total_updates // (spec.cycle * spec.chunk_cycles)

    def train(key: chex.PRNGKey, seps: SeparatorState, banks: Banks):
        state = init_train_state(jax.random.fold_in(key, 0), spec, seps, banks)
        k_run = jax.random.fold_in(key, 1)
        return jax.lax.scan(lambda s, _: chunk(s, k_run, seps, banks), state, None,
                            length=n_chunks)  # fmt: skip

    return jax.jit(train)
