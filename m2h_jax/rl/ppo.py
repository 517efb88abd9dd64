"""PPO pieces, pure and generic (PureJaxRL / Brax style): GAE, the clipped loss, and the update
of a recurrent policy over time-major sequences (epochs x minibatches over envs).

Nothing here knows about Move2Hear: the policy is any `apply_fn(params, h0, inputs,
episode_start) -> (logits [T, B, A], values [T, B])` over time-major inputs, so the same update
trains every learner (m2h_jax.rl.learners) and the toy policies of the tests. A batch with
`aux_target` also trains an auxiliary regression head: `apply_fn` then returns a third output
of the targets' shape, and `aux_coef` times its mean squared error (summed over the last axis)
joins the loss (as in the goal-descriptor heads of audio-visual navigation, e.g. SAVi).

Conventions (**orig**, habitat-baselines PPO): advantages normalised over the whole rollout;
value loss 0.5 * max((V - R)^2, (V_clip - R)^2) with V_clip = V_old + clip(V - V_old, +-eps);
total = value_coef * value_loss + action_loss - entropy_coef * entropy; global grad-norm clip.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import chex
import jax
import jax.numpy as jnp
import optax
from flax import struct

from m2h_jax.config import PPOConfig


@struct.dataclass
class Transition:
    """One step of a recurrent policy's rollout; stacked time-major [T, B, ...] it is the batch
    of `ppo_update` (B split into minibatches of whole sequences).

    `inputs` is the policy's input pytree; `episode_start` resets the GRU state inside the
    sequence (paper / orig masks); `done`: the episode ended with this step (a termination).
    """

    inputs: Any
    episode_start: chex.Array  # [T, B] bool
    action: chex.Array  # [T, B] int32
    log_prob: chex.Array  # [T, B] behaviour log pi(a|s)
    value: chex.Array  # [T, B] V_old(s)
    reward: chex.Array  # [T, B]
    done: chex.Array  # [T, B] bool
    aux_target: chex.Array | None = None  # [T, B, D]: what the auxiliary head should predict


def compute_gae(
    rewards: chex.Array,
    values: chex.Array,
    bootstrap_value: chex.Array,
    terminations: chex.Array,
    truncations: chex.Array,
    gamma: float,
    lam: float,
) -> tuple[chex.Array, chex.Array]:
    """Generalised advantage estimation over time-major [T, B] arrays (Brax semantics).

    Step t moves s_t -> s_{t+1} with reward r_t. `terminations[t]`: s_{t+1} is terminal, so no
    value is bootstrapped from it. `truncations[t]`: the episode was cut after step t and the
    true s_{t+1} is not available (the next stored step belongs to a new episode), so the
    transition carries no learning signal: its advantage is 0 and nothing flows across it.
    `bootstrap_value` [B] is V(s_T) for the state after the last step.

        delta_t = r_t + gamma (1 - term_t) V_{t+1} - V_t
        A_t     = (1 - trunc_t) [delta_t + gamma lam (1 - term_t) A_{t+1}]

    Returns (advantages, returns = advantages + values).
    """
    chex.assert_rank([rewards, values, terminations, truncations], 2)
    chex.assert_equal_shape([rewards, values, terminations, truncations])
    chex.assert_shape(bootstrap_value, rewards.shape[1:])
    not_term = 1.0 - terminations.astype(jnp.float32)
    not_trunc = 1.0 - truncations.astype(jnp.float32)
    next_values = jnp.concatenate([values[1:], bootstrap_value[None]], axis=0)
    deltas = (rewards + gamma * not_term * next_values - values) * not_trunc

    def back(acc, xs):
        delta, nt, ntr = xs
        acc = ntr * (delta + gamma * lam * nt * acc)
        return acc, acc

    _, adv = jax.lax.scan(
        back, jnp.zeros_like(bootstrap_value), (deltas, not_term, not_trunc), reverse=True
    )
    return adv, adv + values


def normalize(x: chex.Array, eps: float = 1e-5) -> chex.Array:
    """(x - mean) / (std + eps) over all entries (**orig** EPS_PPO, torch's unbiased std)."""
    n = x.size
    std = jnp.sqrt(jnp.sum((x - jnp.mean(x)) ** 2) / max(n - 1, 1))
    return (x - jnp.mean(x)) / (std + eps)


def aux_regression_loss(pred: chex.Array, target: chex.Array) -> chex.Array:
    """Mean over [T, B] of the squared error summed over the last axis (for unit vectors:
    2 - 2 cos of the angle between them when the prediction has unit length)."""
    chex.assert_equal_shape([pred, target])
    return jnp.mean(jnp.sum((pred - target) ** 2, axis=-1))


def ppo_loss(
    logits: chex.Array,
    values: chex.Array,
    actions: chex.Array,
    old_log_probs: chex.Array,
    old_values: chex.Array,
    advantages: chex.Array,
    returns: chex.Array,
    clip: chex.Array,
    value_coef: float,
    entropy_coef: float,
    clip_value_loss: bool = True,
) -> tuple[chex.Array, dict]:
    """Clipped-surrogate PPO loss on one minibatch (any leading shape; logits [..., A]).

    The advantages must already be normalised if that is wanted. Returns (total, metrics).
    """
    chex.assert_equal_shape([values, actions, old_log_probs, old_values, advantages, returns])
    logp_all = jax.nn.log_softmax(logits)
    logp = jnp.take_along_axis(logp_all, actions[..., None].astype(jnp.int32), axis=-1)[..., 0]
    ratio = jnp.exp(logp - old_log_probs)
    surr = jnp.minimum(ratio * advantages, jnp.clip(ratio, 1.0 - clip, 1.0 + clip) * advantages)
    action_loss = -jnp.mean(surr)
    v_err = (values - returns) ** 2
    if clip_value_loss:
        v_clip = old_values + jnp.clip(values - old_values, -clip, clip)
        v_err = jnp.maximum(v_err, (v_clip - returns) ** 2)
    value_loss = 0.5 * jnp.mean(v_err)
    entropy = jnp.mean(-jnp.sum(jnp.exp(logp_all) * logp_all, axis=-1))
    total = value_coef * value_loss + action_loss - entropy_coef * entropy
    metrics = {
        "loss": total,
        "value_loss": value_loss,
        "action_loss": action_loss,
        "entropy": entropy,
        "approx_kl": jnp.mean(old_log_probs - logp),
        "clip_frac": jnp.mean((jnp.abs(ratio - 1.0) > clip).astype(jnp.float32)),
    }
    return total, metrics


ApplyFn = Callable[[Any, chex.Array, Any, chex.Array], tuple[chex.Array, chex.Array]]


def _take_envs(tree: Any, idx: chex.Array, axis: int) -> Any:
    return jax.tree.map(lambda x: jnp.take(x, idx, axis=axis), tree)


def ppo_update(
    key: chex.PRNGKey,
    params: Any,
    opt_state: Any,
    opt: optax.GradientTransformation,
    apply_fn: ApplyFn,
    batch: Transition,
    h0: chex.Array,
    advantages: chex.Array,
    returns: chex.Array,
    hp: PPOConfig,
    clip: chex.Array,
    entropy_coef: float,
    aux_coef: float = 0.0,
) -> tuple[Any, Any, dict]:
    """`hp.epochs` passes over the rollout `batch` [T, B], each in `hp.minibatches` minibatches
    of whole env sequences (the GRU is replayed from `h0` [B, H] with the stored
    `episode_start` resets). `hp` is the config section (value_coef, clip_value_loss,
    normalize_advantage, epochs, minibatches); `clip` is traced, so it may decay without
    recompiling; `entropy_coef` and `aux_coef` are the learner's.

    Every loss is a mean over the global minibatch, so with the env axis sharded over a device
    mesh XLA reduces the gradients across devices: the update equals the one-device update.
    """
    t, b = batch.action.shape
    chex.assert_shape(batch.episode_start, (t, b))
    chex.assert_shape([advantages, returns], (t, b))
    adv = normalize(advantages) if hp.normalize_advantage else advantages
    mb = b // hp.minibatches

    def loss_fn(p, mbatch: Transition, mh0, madv, mret):
        out = apply_fn(p, mh0, mbatch.inputs, mbatch.episode_start)
        logits, values = out[:2]
        total, m = ppo_loss(
            logits, values, mbatch.action, mbatch.log_prob, mbatch.value, madv, mret, clip,
            hp.value_coef, entropy_coef, hp.clip_value_loss,
        )  # fmt: skip
        if mbatch.aux_target is not None:
            m["aux_loss"] = aux_regression_loss(out[2], mbatch.aux_target)
            total = total + aux_coef * m["aux_loss"]
            m["loss"] = total
        return total, m

    grad_fn = jax.value_and_grad(loss_fn, has_aux=True)

    def minibatch_step(carry, idx):
        p, o = carry
        if hp.minibatches == 1:  # the whole batch in order: no gather (a copy of every input)
            mbatch, mh0, madv, mret = batch, h0, adv, returns
        else:
            mbatch, madv, mret = _take_envs((batch, adv, returns), idx, axis=1)
            mh0 = jnp.take(h0, idx, axis=0)
        (_, m), grads = grad_fn(p, mbatch, mh0, madv, mret)
        m["grad_norm"] = optax.tree.norm(grads)
        upd, o = opt.update(grads, o, p)
        return (optax.apply_updates(p, upd), o), m

    def epoch(carry, k):
        perm = jax.random.permutation(k, b) if hp.minibatches > 1 else jnp.arange(b)
        return jax.lax.scan(minibatch_step, carry, perm.reshape(hp.minibatches, mb))

    (params, opt_state), metrics = jax.lax.scan(
        epoch, (params, opt_state), jax.random.split(key, hp.epochs)
    )
    return params, opt_state, jax.tree.map(jnp.mean, metrics)


def make_optimizer(
    lr: float, eps: float, max_grad_norm: float, decay_steps: int | None = None
) -> optax.GradientTransformation:
    """Adam with global grad-norm clipping (**orig**), lr decaying linearly to 0 over
    `decay_steps` optimizer steps when given (**orig** `use_linear_lr_decay`)."""
    sched: Any = lr if decay_steps is None else optax.linear_schedule(lr, 0.0, decay_steps)
    return optax.chain(optax.clip_by_global_norm(max_grad_norm), optax.adam(sched, eps=eps))


def sample_action(key: chex.PRNGKey, logits: chex.Array, deterministic: bool = False):
    """(action, log pi(action)) from categorical logits [..., A]."""
    a = jnp.argmax(logits, -1) if deterministic else jax.random.categorical(key, logits)
    logp = jnp.take_along_axis(jax.nn.log_softmax(logits), a[..., None], axis=-1)[..., 0]
    return a.astype(jnp.int32), logp
