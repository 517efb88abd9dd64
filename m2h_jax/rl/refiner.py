"""The acoustic memory refiner f_R (paper §3.2-3.3): its state, loss, the teacher-forced
examples a rollout or an evaluation batch leaves, and one refiner update.

f_R refines M''_t = f_R(M~_t, M''_{t-1}) (M''_{-1} = M~_0). Trained on-policy (cyclic training,
m2h_jax.rl.cyclic): L1(M''_t, M^G) with f_R teacher-forced on the stored (M~_t, M''_{t-1}), so
all steps of all stored rollouts are independent examples and train in parallel.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import chex
import jax
import jax.numpy as jnp
import optax
from flax import struct

from m2h_jax import dsp
from m2h_jax.nets import AcousticMemoryRefiner, NetConfig
from m2h_jax.rl import ppo
from m2h_jax.rl.learners import LearnerSpec


@struct.dataclass
class RefinerState:
    """f_R: parameters, BatchNorm statistics, Adam state."""

    params: Any
    batch_stats: Any
    opt_state: Any


@struct.dataclass
class RefinerBatch:
    """Teacher-forced f_R examples: f_R(mono, prev_refined) should give target ([K, 512, 32])."""

    mono: chex.Array
    prev_refined: chex.Array
    target: chex.Array


def refiner_loss(pred: chex.Array, target: chex.Array, kind: str) -> chex.Array:
    """L^R per example [..., 512, 32] -> [...]: paper L1, or orig normalised MSE."""
    if kind == "l1":
        return jnp.mean(jnp.abs(pred - target), axis=(-2, -1))
    mse = jnp.mean((pred - target) ** 2, axis=(-2, -1))
    return mse / jnp.maximum(jnp.mean(target**2, axis=(-2, -1)), 1e-8)


def apply_refiner(net: NetConfig, params, batch_stats, mono, prev_refined) -> chex.Array:
    """M''_t = f_R(M~_t, M''_{t-1}) with eval-mode BatchNorm."""
    return AcousticMemoryRefiner(net).apply(
        {"params": params, "batch_stats": batch_stats}, mono, prev_refined, train=False
    )


@partial(jax.jit, static_argnums=1)
def _init_refiner_variables(key: chex.PRNGKey, net: NetConfig) -> dict:
    x = jnp.zeros((2, dsp.N_BINS, dsp.N_FRAMES))  # (jitted as pretrain._init_separator_variables)
    return AcousticMemoryRefiner(net).init(key, x, x, train=False)


def init_refiner(key: chex.PRNGKey, net: NetConfig, opt: optax.GradientTransformation):
    v = _init_refiner_variables(key, net)
    return RefinerState(
        params=v["params"], batch_stats=v["batch_stats"], opt_state=opt.init(v["params"])
    )


def refiner_optimizer(spec: LearnerSpec) -> optax.GradientTransformation:
    """Adam with the policy's schedule: lr decays over the run's refiner updates."""
    p = spec.ppo
    steps = p.updates * p.refiner_epochs * p.refiner_minibatches if p.linear_decay else None
    return ppo.make_optimizer(p.refiner_lr, p.adam_eps, p.max_grad_norm, steps)


def adapter_optimizer(spec: LearnerSpec) -> optax.GradientTransformation:
    """Constant-lr Adam for a baseline's f_R adaptation (m2h_jax.agents.episodes)."""
    p = spec.ppo
    return ppo.make_optimizer(p.refiner_lr, p.adam_eps, p.max_grad_norm, None)


def examples(
    mono: chex.Array, prev_refined: chex.Array, final_sep, target_mag: chex.Array
) -> RefinerBatch:
    """The T stored steps [T, N, 512, 32] of a rollout or an episode batch, plus the final
    observation (`final_sep`, a SepOut [N, ...]): [T + 1, N, 512, 32] each. The target is
    constant within an episode, and a rollout never spans two."""
    mono = jnp.concatenate([mono, final_sep.mono[None]], axis=0)
    prev = jnp.concatenate([prev_refined, final_sep.prev_refined[None]], axis=0)
    return RefinerBatch(mono=mono, prev_refined=prev,
                        target=jnp.broadcast_to(target_mag, mono.shape))  # fmt: skip


def flatten(data: RefinerBatch) -> RefinerBatch:
    """Examples with any leading axes -> [K, 512, 32]."""
    f, t = dsp.N_BINS, dsp.N_FRAMES
    return jax.tree.map(lambda x: x.reshape(-1, f, t), data)


def refiner_update(
    key: chex.PRNGKey,
    spec: LearnerSpec,
    refiner: RefinerState,
    opt: optax.GradientTransformation,
    data: RefinerBatch,
) -> tuple[RefinerState, dict]:
    """One refiner update: `refiner_epochs` passes of L1(f_R(M~_t, M''_{t-1}), M^G) (train-mode
    BN) over the flat examples [K, 512, 32], each pass in `refiner_minibatches` minibatches."""
    p = spec.ppo
    k = data.mono.shape[0]
    n_pass = min(spec.refiner_pass, k)
    mb = n_pass // p.refiner_minibatches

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
        perm = jax.random.permutation(kk, k)[: mb * p.refiner_minibatches]
        return jax.lax.scan(step, r, perm.reshape(p.refiner_minibatches, mb))

    refiner, m = jax.lax.scan(epoch, refiner, jax.random.split(key, p.refiner_epochs))
    return refiner, jax.tree.map(jnp.mean, m)
