"""A minimal PureJaxRL-style PPO on the Move2Hear gymnax face, jitted end to end.

    python examples/gymnax_ppo.py                       # far-target navigation reward
    python examples/gymnax_ppo.py --plot curve.png      # and the learning curve
    python examples/gymnax_ppo.py --reward quality      # near-target, f_M's quality reward

Nothing here is Move2Hear-specific beyond the observation encoder: the loop only calls gymnax's
`reset` / `step` (vmapped over envs, and over seeds) and reads gymnax's action space, as any
third-party JAX RL code would. The default task is pi_N's (m2h_jax.rl.gymnax_env):
far-target episodes (starts 4-12 m from every source, T = ppo.far_steps of the preset: 40
steps for smoke) with the navigation reward, +1 per metre of geodesic distance gained toward
the target and -1 per metre lost, so an episode's return is the metres it ends closer than it
started. A random policy loses about half a metre an episode (a random walk drifts away);
within the default budget PPO learns to keep its ground, and the end of the run prints the
margin over the random policy and over the first tenth of training, against their spread
over seeds. Homing in needs memory (this MLP cannot tell a target ahead from one behind; the
project's pi_N is a GRU) and far more steps.
`--reward quality` is the near-target task with frozen separators f_B, f_M in the env params:
the paper's r_t = L_t - L_{t+1} with f_M's M~_t in place of f_R's M''_t (the "w/o f_R"
variant), which this budget does not learn visibly. The project's own trainer
(python -m m2h_jax.train) adds E_V, E_B, E_M, the GRU, f_R and cyclic refiner training.

`make_train(cfg, env) -> train(key, params)`: one `lax.scan` over updates, each a `lax.scan`
over `num_steps` env steps, GAE, then `epochs` x `minibatches` clipped-PPO steps. The banks and
separators are inside `params`, an argument of the jitted function (never closed over).
"""

from __future__ import annotations

import argparse
import sys
import time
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
    num_envs: int = 32
    num_steps: int = 10  # a quarter of a smoke far-target episode (T = 40) per rollout
    updates: int = 150
    epochs: int = 4
    minibatches: int = 4
    lr: float = 5e-4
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
    """`train(key, params) -> {"reward": [updates, steps, envs], "action": [updates, steps,
    envs], "loss": [updates], "params"}` for a gymnax environment with a Discrete action
    space."""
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
            metrics = {"reward": traj.reward, "action": traj.action, "loss": losses.mean()}
            return (ts, state, obs, key), metrics

        (ts, *_), metrics = jax.lax.scan(update, (ts, state, obs, key), None, cfg.updates)
        return {**metrics, "params": ts.params}

    return train


def make_random(cfg: PPOConfig, env):
    """`run(key, params) -> rewards [updates, steps, envs]` of uniformly random actions over
    the same env steps as `make_train`'s (the baseline the learned policy must beat)."""
    n_actions = env.action_space(env.default_params).n
    reset = jax.vmap(env.reset, in_axes=(0, None))
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    def run(key: chex.PRNGKey, params) -> chex.Array:
        k_reset, key = jax.random.split(key)
        _, state = reset(jax.random.split(k_reset, cfg.num_envs), params)

        def env_step(state, k):
            k_act, k_step = jax.random.split(k)
            action = jax.random.randint(k_act, (cfg.num_envs,), 0, n_actions)
            _, state, reward, *_ = step(jax.random.split(k_step, cfg.num_envs), state, action,
                                        params)  # fmt: skip
            return state, reward

        n = cfg.updates * cfg.num_steps
        _, rewards = jax.lax.scan(env_step, state, jax.random.split(key, n))
        return rewards.reshape(cfg.updates, cfg.num_steps, cfg.num_envs)

    return run


def episode_returns(rewards: np.ndarray, horizon: int) -> np.ndarray:
    """Returns of whole episodes, [seeds, episodes] (mean over envs), from rewards [seeds,
    updates, steps, envs]: every env starts together and ends by the time limit T, so the
    episodes are the consecutive blocks of T steps."""
    s, u, n, e = rewards.shape
    whole = (u * n) // horizon
    return rewards.reshape(s, u * n, e)[:, : whole * horizon].reshape(s, whole, horizon, e).sum(
        axis=2).mean(axis=-1)  # fmt: skip


def tenths(learned: np.ndarray, random: np.ndarray) -> dict[str, np.ndarray]:
    """Per seed: the mean return of the first and the last tenth of training's episodes and
    of the random policy's (every one of its episodes)."""
    k = max(1, learned.shape[1] // 10)
    return {"first tenth": learned[:, :k].mean(1), "last tenth": learned[:, -k:].mean(1),
            "random policy": random.mean(1)}  # fmt: skip


def margin_lines(rows: dict[str, np.ndarray]) -> list[str]:
    """The closing summary: each row's mean +- std over seeds, and the learned policy's margin
    over the random one and the first tenth, in units of the larger spread."""
    out = [f"  {name:<14} {v.mean():+.3f} +- {v.std(ddof=1) if len(v) > 1 else 0.0:.3f}"
           for name, v in rows.items()]  # fmt: skip
    last = rows["last tenth"]
    for other in ("random policy", "first tenth"):
        gap = last.mean() - rows[other].mean()
        spread = max(last.std(ddof=1), rows[other].std(ddof=1)) if len(last) > 1 else 0.0
        times = f" = {gap / spread:.1f} x the larger spread over seeds" if spread > 0 else ""
        out.append(f"  last tenth - {other}: {gap:+.3f}{times}")
    return out


def plot_curve(path: Path, learned: np.ndarray, random: np.ndarray, steps_per_episode: int,
               title: str) -> None:  # fmt: skip
    """Mean episode return over training (+- std over seeds) beside the random policy's."""
    from matplotlib.figure import Figure

    x = (np.arange(learned.shape[1]) + 1) * steps_per_episode
    m, sd = learned.mean(0), learned.std(0)
    fig = Figure(figsize=(6, 3.4))
    ax = fig.subplots()
    ax.plot(x, m, "o-", ms=3, label=f"PPO (mean of {len(learned)} seeds, +- std)")
    ax.fill_between(x, m - sd, m + sd, alpha=0.25)
    ax.axhline(random.mean(), color="C3", ls="--", label="random policy")
    ax.set_xlabel("env steps per seed")
    ax.set_ylabel("episode return (m gained)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def build_parser() -> argparse.ArgumentParser:
    from m2h_jax.runs import PRESETS

    p = argparse.ArgumentParser(description="PureJaxRL-style PPO on the Move2Hear gymnax face; "
                                "prints its margin over a random policy")  # fmt: skip
    p.add_argument("--reward", choices=("nav", "quality"), default="nav",
                   help="nav: far-target episodes, navigation reward (default); quality: "
                   "near-target, f_M's quality reward (needs a separator run: python -m "
                   "m2h_jax.train --stage pretrain --preset PRESET)")  # fmt: skip
    p.add_argument("--preset", choices=sorted(PRESETS), default="smoke",
                   help="the world (and for --reward quality the separators) to read")
    p.add_argument("--updates", type=int, default=PPOConfig.updates, help="PPO updates")
    p.add_argument("--num-envs", type=int, default=PPOConfig.num_envs, help="parallel envs")
    p.add_argument("--seeds", type=int, default=3,
                   help="training seeds, run side by side (vmapped); the margin is judged "
                   "against their spread")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="PRNG seed of the first seed")
    p.add_argument("--plot", type=Path, default=None, help="write the learning curve (PNG)")
    return p


def check_args(args: argparse.Namespace, cfg: PPOConfig, horizon: int) -> None:
    """Refuse (ConfigError, one line) what would fail inside jit or leave no tenths."""
    from m2h_jax.errors import ConfigError

    for flag in ("updates", "num_envs", "seeds"):
        if getattr(args, flag) < 1:
            raise ConfigError(f"--{flag.replace('_', '-')}: must be >= 1, got "
                              f"{getattr(args, flag)}")  # fmt: skip
    if cfg.updates * cfg.num_steps < 2 * horizon:
        raise ConfigError(f"--updates: {cfg.updates} x {cfg.num_steps} steps is less than two "
                          f"episodes of {horizon} steps; the margin needs more")  # fmt: skip
    if (cfg.num_envs * cfg.num_steps) % cfg.minibatches:
        raise ConfigError(f"--num-envs: {cfg.num_envs} x {cfg.num_steps} steps must split "
                          f"into {cfg.minibatches} minibatches")  # fmt: skip
    if args.plot is not None and not args.plot.parent.is_dir():
        raise ConfigError(f"--plot: {args.plot.parent} is not a folder")


def make_env(args: argparse.Namespace, cfg: Any):
    """The gymnax env and its params for --reward (banks baked on first use)."""
    from m2h_jax.data import load_env_banks
    from m2h_jax.env.types import far_params, near_params
    from m2h_jax.rl.gymnax_env import Move2HearGymnax
    from m2h_jax.training.separators import load_separators

    seps = load_separators(cfg, args.preset) if args.reward == "quality" else None
    banks = jax.device_put(load_env_banks(cfg, "train", True))
    rules = dict(min_source_separation=cfg.world.min_source_separation,
                 far_start_range=tuple(cfg.world.far_start_range))  # fmt: skip
    if args.reward == "nav":
        env = Move2HearGymnax(far_params(reward="nav", **rules).replace(
            max_steps=cfg.ppo.far_steps), banks)  # the preset's T: 40 for smoke
        return env, env.default_params
    env = Move2HearGymnax(near_params(**rules), banks, net=cfg.nets)
    return env, env.default_params.replace(seps=seps)


def run(args: argparse.Namespace) -> int:
    from m2h_jax.constants import MOVE_FORWARD
    from m2h_jax.runs import resolve_config

    cfg = resolve_config(args.preset, None)
    ppo = PPOConfig(num_envs=args.num_envs, updates=args.updates)
    check_args(args, ppo, cfg.ppo.far_steps if args.reward == "nav" else 20)  # T
    env, params = make_env(args, cfg)
    t0 = time.perf_counter()
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.seeds)
    out = jax.jit(jax.vmap(make_train(ppo, env), in_axes=(0, None)))(keys, params)
    rnd_keys = jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys)  # other episodes
    rnd = jax.jit(jax.vmap(make_random(ppo, env), in_axes=(0, None)))(rnd_keys, params)
    T = params.env.max_steps
    learned = episode_returns(np.asarray(out["reward"]), T)
    random = episode_returns(np.asarray(rnd), T)
    wall = time.perf_counter() - t0
    steps = args.seeds * ppo.updates * ppo.num_steps * ppo.num_envs
    forward = np.asarray(out["action"])[:, -max(1, ppo.updates // 10):] == MOVE_FORWARD
    unit = "m gained toward the target" if args.reward == "nav" else "L_0 - 11 L_T"
    print(f"{steps} env steps in {wall:.0f} s ({args.seeds} seeds x {ppo.updates} updates x "
          f"{ppo.num_steps} steps x {ppo.num_envs} envs, {learned.shape[1]} episodes of "
          f"{T} steps per env); mean episode return ({unit}) over seeds:")  # fmt: skip
    for line in margin_lines(tenths(learned, random)):
        print(line)
    print(f"  MoveForward in the last tenth: {forward.mean():.0%} of actions (random: 33%)")
    if args.plot is not None:
        plot_curve(args.plot, learned, random, T * ppo.num_envs,
                   f"gymnax PPO, {args.reward} reward, {args.preset} world")
        print(f"curve -> {args.plot}")
    return 0


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from m2h_jax.errors import guard

    args = build_parser().parse_args(argv)
    return guard(lambda: run(args))


if __name__ == "__main__":
    sys.exit(main())
