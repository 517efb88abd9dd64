"""The environment as a real gymnax environment: a subclass of gymnax's `Environment` with
gymnax's own spaces, so third-party JAX RL code (PureJaxRL loops, gymnax's wrappers, rejax,
which checks `isinstance(space, gymnax.environments.spaces.Discrete)`) trains on it as is.

    env = Move2HearGymnax(near_params(), banks, net=cfg.nets)   # net: f_B / f_M widths
    params = env.default_params.replace(seps=seps)                # frozen f_B, f_M: optional
    obs, state = env.reset(key, params)
    obs, state, reward, terminated, truncated, info = env.step(key, state, action, params)

gymnax has no banks argument, so the banks (and the frozen separators) travel inside `params`:
pass `params` to every call (a pytree argument of the jitted functions; with `params=None`
gymnax falls back to `default_params`, whose arrays then become compile-time constants).
Episodes have no terminal state: they end by the time limit T (`truncated`), and gymnax's
`step` resets them automatically.

Rewards. Without separators, the env's own: 0 for every near-target step (the paper's quality
reward needs f_R, which lives in the learner) and, with `EnvParams(reward="nav")`, the
navigation reward of pi_N (+1 per metre gained toward the target). With frozen separators in
`params.seps`, near-target episodes get a self-contained quality reward: the paper's
r_t = L_t - L_{t+1} (and -10 L_T after the last action, `ppo.terminal_coef`) with f_M's own
estimate M~_t in place of f_R's M''_t (the "w/o f_R" variant): L_t is f_R's loss
(m2h_jax.rl.refiner.refiner_loss: the L1 distance, or `loss="nmse"`, the original's normalised
MSE) between M~_t (m2h_jax.rl.pretrain.separate) and the target's monaural magnitude M^G.
Far-target episodes keep the navigation reward.

gymnax is an optional extra: `pip install -e ".[gymnax]"` (part of `dev`).
"""

from __future__ import annotations

from typing import Any

import chex
import jax
import jax.numpy as jnp
from flax import struct

try:
    from gymnax.environments import environment, spaces
except ImportError as e:  # pragma: no cover - the extra is part of dev
    raise ImportError(
        "m2h_jax.rl.gymnax_env needs gymnax: pip install -e \".[gymnax]\""
    ) from e

from m2h_jax.config import PPOConfig
from m2h_jax.constants import N_BINS, N_FRAMES, NUM_ACTIONS, NUM_CLASSES
from m2h_jax.env import core, rewards
from m2h_jax.env.types import Banks, EnvParams, EnvState, Observation
from m2h_jax.rl.pretrain import separate
from m2h_jax.rl.refiner import refiner_loss

_PPO = PPOConfig()  # the quality reward's defaults are training's (loss, terminal coefficient)


@struct.dataclass
class GymnaxParams:
    """gymnax's params: the episode definition, the banks and, optionally, frozen f_B, f_M
    (a SeparatorState: `params` and `batch_stats` are read)."""

    env: EnvParams
    banks: Banks
    seps: Any = None

    @property
    def max_steps_in_episode(self) -> int:  # gymnax's name for T
        return self.env.max_steps


@struct.dataclass
class GymnaxState(environment.EnvState):
    """gymnax's state (`time`: steps taken in the episode) around the env's, with L_t: the
    quality loss of f_M's current estimate (0 without separators)."""

    env: EnvState
    loss: chex.Array


class Move2HearGymnax(environment.Environment):
    """Active audio-visual source separation (Move2Hear) as a gymnax environment.

    `net` (a NetConfig) is needed only with separators in `params.seps` (it fixes f_B's and
    f_M's architecture); `loss` is "l1" (paper) or "nmse" (orig) for the quality reward, and
    `terminal_coef` its weight of -L_T after the last action (both: the ppo section's)."""

    def __init__(self, env_params: EnvParams, banks: Banks, seps: Any = None, net: Any = None,
                 loss: str = _PPO.reward, terminal_coef: float = _PPO.terminal_coef):  # fmt: skip
        super().__init__()
        if loss not in ("l1", "nmse"):
            raise ValueError(f"loss: expected 'l1' or 'nmse', got {loss!r}")
        if seps is not None and net is None:
            raise ValueError("net: the separators' NetConfig is needed with seps")
        self._default = GymnaxParams(env=env_params, banks=banks, seps=seps)
        self.net, self.loss, self.terminal_coef = net, loss, terminal_coef

    @property
    def name(self) -> str:
        return f"Move2Hear-{self._default.env.task}"

    @property
    def num_actions(self) -> int:
        return NUM_ACTIONS

    @property
    def default_params(self) -> GymnaxParams:
        return self._default

    def action_space(self, params: GymnaxParams | None = None) -> spaces.Discrete:
        """MoveForward, TurnLeft, TurnRight (int32)."""
        return spaces.Discrete(NUM_ACTIONS)

    def observation_space(self, params: GymnaxParams | None = None) -> spaces.Dict:
        """`rgb` [H, W, 3] uint8 view, `mix_mag` [512, 32, 2] float32 log1p |STFT| of the
        binaural mixture (>= 0), `target_class` int32 in [0, 12) (m2h_jax.env.Observation)."""
        p = params or self._default
        h, w = p.banks.scenes.rgb.shape[-3:-1]
        return spaces.Dict({
            "rgb": spaces.Box(0, 255, (h, w, 3), jnp.uint8),
            "mix_mag": spaces.Box(0.0, jnp.inf, (N_BINS, N_FRAMES, 2), jnp.float32),
            "target_class": spaces.Discrete(NUM_CLASSES),
        })  # fmt: skip

    def quality_reward(self, params: GymnaxParams) -> bool:
        """Whether steps earn the self-contained quality reward (separators given, not far)."""
        return params.seps is not None and params.env.task != "far"

    def separation_loss(self, obs: Observation, state: EnvState, params: GymnaxParams):
        """L_t: f_M's estimate M~_t of this observation against M^G (0 without separators)."""
        if params.seps is None:
            return jnp.float32(0.0)
        _, mono, _ = separate(self.net, params.seps.params, params.seps.batch_stats,
                              obs.mix_mag[None], obs.target_class[None], train=False)
        return refiner_loss(jax.lax.stop_gradient(mono[0]), state.target_mono_mag, self.loss)

    def reset_env(self, key: chex.PRNGKey, params: GymnaxParams):
        obs, st = core.reset(key, params.env, params.banks)
        loss = self.separation_loss(obs, st, params)
        return obs, GymnaxState(time=st.t, env=st, loss=loss)

    def step_env(self, key: chex.PRNGKey, state: GymnaxState, action, params: GymnaxParams):
        obs, st, reward, _, info = core.step(key, state.env, action, params.env, params.banks)
        loss = self.separation_loss(obs, st, params)
        if self.quality_reward(params):
            last = st.t >= params.env.max_steps
            reward = rewards.quality(state.loss, loss, last, self.terminal_coef)
        info = {**info, "separation_loss": loss}
        new = GymnaxState(time=st.t, env=st, loss=loss)
        return obs, new, jnp.asarray(reward, jnp.float32), jnp.bool_(False), info

    def is_truncated(self, state: GymnaxState, params: GymnaxParams) -> chex.Array:
        return state.time >= params.env.max_steps

    def is_terminated(self, state: GymnaxState, params: GymnaxParams) -> chex.Array:
        return jnp.bool_(False)  # episodes end by the time limit only
