"""A minimal PureJaxRL-style PPO on the Move2Hear gymnax face, jitted end to end.

    python examples/gymnax_ppo.py --preset smoke --updates 20

Nothing here is Move2Hear-specific beyond the observation encoder: the loop only calls gymnax's
`reset` / `step` (vmapped over envs) and reads gymnax's action space, as any third-party JAX RL
code would. With frozen separators f_B, f_M in the env params, the near-target reward is the
self-contained quality reward (the paper's r_t = L_t - L_{t+1} with f_M's M~_t in place of f_R's
M''_t, the "w/o f_R" variant; m2h_jax.env.gymnax_wrapper), so a generic PPO learns where to go
to hear the target better. The project's own trainer (python -m m2h_jax.train) adds the GRU
policy with E_V, E_B, E_M, f_R and cyclic refiner training; this is the short version.

`make_train(cfg, env) -> train(key, params)`: one `lax.scan` over updates, each a `lax.scan`
over `num_steps` env steps, GAE, then `epochs` x `minibatches` clipped-PPO steps. The banks and
separators are inside `params`, an argument of the jitted function (never closed over).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from flax.training.train_state import TrainState


@dataclass(frozen=True)
class PPOConfig:
    num_envs: int = 8
    num_steps: int = 20  # one near-target episode (T = 20) per rollout
    updates: int = 20
    epochs: int = 4
    minibatches: int = 2
    lr: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    vf_coef: float = 0.5
    ent_coef: float = 0.01
    max_grad_norm: float = 0.5


class ActorCritic(nn.Module):
    """A small MLP on a pooled view of the observation: the binaural log-magnitude pooled to
    32 x 8 x 2, the RGB view resized to 8 x 8, and the target class one-hot."""

    num_actions: int
    num_classes: int = 12
    width: int = 64

    @nn.compact
    def __call__(self, obs) -> tuple[chex.Array, chex.Array]:
        b = obs.mix_mag.shape[0]
        audio = obs.mix_mag.reshape(b, 32, 16, 8, 4, 2).mean(axis=(2, 4)).reshape(b, -1)
        rgb = obs.rgb.astype(jnp.float32) / 255.0
        view = jax.image.resize(rgb, (b, 8, 8, 3), "linear").reshape(b, -1)
        cls = jax.nn.one_hot(obs.target_class, self.num_classes)
        x = jnp.concatenate([audio, view, cls], axis=-1)
        for _ in range(2):
            x = nn.tanh(nn.Dense(self.width)(x))
        logits = nn.Dense(self.num_actions, kernel_init=nn.initializers.orthogonal(0.01))(x)
        value = nn.Dense(1, kernel_init=nn.initializers.orthogonal(1.0))(x)[:, 0]
        return logits, value


@struct.dataclass
class Transition:
    obs: Any
    action: chex.Array
    log_prob: chex.Array
    value: chex.Array
    reward: chex.Array
    done: chex.Array


def gae(traj: Transition, last_value: chex.Array, gamma: float, lam: float):
    """Advantages and returns; an episode's end (by the time limit T) is final: the task is
    finite-horizon, with the quality reward's terminal term at T."""

    def back(carry, tr):
        adv_next, value_next = carry
        nonterminal = 1.0 - tr.done
        delta = tr.reward + gamma * value_next * nonterminal - tr.value
        adv = delta + gamma * lam * nonterminal * adv_next
        return (adv, tr.value), adv

    _, adv = jax.lax.scan(back, (jnp.zeros_like(last_value), last_value), traj, reverse=True)
    return adv, adv + traj.value


def ppo_loss(params, apply_fn, batch: Transition, adv, targets, cfg: PPOConfig):
    logits, value = apply_fn(params, batch.obs)
    logp_all = jax.nn.log_softmax(logits)
    logp = jnp.take_along_axis(logp_all, batch.action[:, None], axis=-1)[:, 0]
    ratio = jnp.exp(logp - batch.log_prob)
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    actor = -jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - cfg.clip, 1 + cfg.clip) * adv).mean()
    critic = 0.5 * jnp.square(value - targets).mean()
    entropy = -(jnp.exp(logp_all) * logp_all).sum(-1).mean()
    return actor + cfg.vf_coef * critic - cfg.ent_coef * entropy


def make_train(cfg: PPOConfig, env):
    """`train(key, params) -> {"reward": [updates, steps, envs], "loss": [updates], "params"}`
    for a gymnax environment with a Discrete action space."""
    net = ActorCritic(env.action_space(env.default_params).n)
    batch = cfg.num_envs * cfg.num_steps
    assert batch % cfg.minibatches == 0, "num_envs * num_steps must split into minibatches"
    reset = jax.vmap(env.reset, in_axes=(0, None))
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    def train(key: chex.PRNGKey, params) -> dict:
        k_init, k_reset, key = jax.random.split(key, 3)
        obs, state = reset(jax.random.split(k_reset, cfg.num_envs), params)
        tx = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm),
                         optax.adam(cfg.lr, eps=1e-5))  # fmt: skip
        ts = TrainState.create(apply_fn=net.apply, params=net.init(k_init, obs), tx=tx)

        def env_step(carry, _):
            ts, state, obs, key = carry
            key, k_act, k_step = jax.random.split(key, 3)
            logits, value = net.apply(ts.params, obs)
            action = jax.random.categorical(k_act, logits)
            log_prob = jnp.take_along_axis(jax.nn.log_softmax(logits), action[:, None], -1)[:, 0]
            keys = jax.random.split(k_step, cfg.num_envs)
            obs2, state2, reward, term, trunc, _ = step(keys, state, action, params)
            done = jnp.logical_or(term, trunc).astype(jnp.float32)
            return (ts, state2, obs2, key), Transition(obs, action, log_prob, value, reward, done)

        def update(runner, _):
            (ts, state, obs, key), traj = jax.lax.scan(env_step, runner, None, cfg.num_steps)
            _, last_value = net.apply(ts.params, obs)
            adv, targets = gae(traj, last_value, cfg.gamma, cfg.gae_lambda)
            flat = jax.tree.map(lambda x: x.reshape(batch, *x.shape[2:]), (traj, adv, targets))

            def epoch(carry, _):
                ts, key = carry
                key, k_perm = jax.random.split(key)
                perm = jax.random.permutation(k_perm, batch)
                mbs = jax.tree.map(
                    lambda x: x[perm].reshape(cfg.minibatches, -1, *x.shape[1:]), flat
                )

                def minibatch(ts, mb):
                    loss, grads = jax.value_and_grad(ppo_loss)(ts.params, net.apply, *mb, cfg)
                    return ts.apply_gradients(grads=grads), loss

                ts, losses = jax.lax.scan(minibatch, ts, mbs)
                return (ts, key), losses.mean()

            (ts, key), losses = jax.lax.scan(epoch, (ts, key), None, cfg.epochs)
            return (ts, state, obs, key), {"reward": traj.reward, "loss": losses.mean()}

        (ts, *_), metrics = jax.lax.scan(update, (ts, state, obs, key), None, cfg.updates)
        return {**metrics, "params": ts.params}

    return train


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from m2h_jax.data import load_env_banks
    from m2h_jax.env.gymnax_wrapper import Move2HearGymnax
    from m2h_jax.env.types import near_params
    from m2h_jax.errors import M2HError, report
    from m2h_jax.runs import PRESETS, resolve_config
    from m2h_jax.training.separators import load_separators

    p = argparse.ArgumentParser(description="PureJaxRL-style PPO on the Move2Hear gymnax "
                                "face, near-target, self-contained quality reward")  # fmt: skip
    p.add_argument("--preset", choices=sorted(PRESETS), default="smoke",
                   help="world, nets and the separator run to read (train one first: "
                   "python -m m2h_jax.train --stage pretrain --preset PRESET)")  # fmt: skip
    p.add_argument("--updates", type=int, default=20, help="PPO updates")
    p.add_argument("--num-envs", type=int, default=8, help="parallel envs")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed")
    args = p.parse_args(argv)
    try:
        cfg = resolve_config(args.preset, None)
        seps = load_separators(cfg, args.preset)
        banks = jax.device_put(load_env_banks(cfg, "train", True))
    except M2HError as e:
        return report(e)
    rules = dict(min_source_separation=cfg.world.min_source_separation,
                 far_start_range=tuple(cfg.world.far_start_range))  # fmt: skip
    env = Move2HearGymnax(near_params(**rules), banks, net=cfg.nets)
    params = env.default_params.replace(seps=seps)
    ppo = PPOConfig(num_envs=args.num_envs, updates=args.updates)
    out = jax.jit(make_train(ppo, env))(jax.random.PRNGKey(args.seed), params)
    returns = np.asarray(out["reward"]).sum(axis=1).mean(axis=-1)  # one episode per update
    for i, r in enumerate(returns):
        print(f"update {i + 1}: mean episode return {r:.4f} (L_0 - 11 L_T of f_M's estimate)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
