"""A gymnax-compatible face of the environment (gymnax >= 1.0 API, duck-typed).

Off-the-shelf gymnax-style code (PureJaxRL loops, gymnax's `LogWrapper`, ...) calls

    obs, state = env.reset(key, params)
    obs, state, reward, terminated, truncated, info = env.step(key, state, action, params)

with auto-reset on episode end. Gymnax has no banks argument, so the banks travel inside
`params` (a pytree argument of every jitted call, never a closed-over constant).
Move2Hear episodes have no terminal state: they end by the time limit, i.e. `truncated`.
gymnax itself is not needed at run time; this module only mirrors its interface.
"""

from __future__ import annotations

from typing import Any

import chex
import jax
import jax.numpy as jnp
from flax import struct

from m2h_jax.constants import N_BINS, N_FRAMES, NUM_ACTIONS, NUM_CLASSES
from m2h_jax.env import core
from m2h_jax.env.types import Banks, EnvParams, EnvState


@struct.dataclass
class GymnaxParams:
    env: EnvParams
    banks: Banks


class Discrete:
    """Actions 0..n-1 (gymnax.spaces.Discrete interface)."""

    def __init__(self, n: int):
        self.n, self.shape, self.dtype = n, (), jnp.int32

    def sample(self, key: chex.PRNGKey) -> chex.Array:
        return jax.random.randint(key, (), 0, self.n).astype(self.dtype)

    def contains(self, x: chex.Array) -> chex.Array:
        return jnp.logical_and(x >= 0, x < self.n)


class Box:
    """A bounded array (gymnax.spaces.Box interface)."""

    def __init__(self, low, high, shape: tuple[int, ...], dtype):
        self.low, self.high, self.shape, self.dtype = low, high, shape, dtype

    def sample(self, key: chex.PRNGKey) -> chex.Array:
        return jax.random.uniform(key, self.shape, minval=self.low, maxval=self.high).astype(
            self.dtype
        )

    def contains(self, x: chex.Array) -> chex.Array:
        return jnp.logical_and(jnp.all(x >= self.low), jnp.all(x <= self.high))


class Dict:
    """A dict of spaces (gymnax.spaces.Dict interface)."""

    def __init__(self, spaces: dict[str, Any]):
        self.spaces = spaces

    def sample(self, key: chex.PRNGKey) -> dict[str, chex.Array]:
        keys = jax.random.split(key, len(self.spaces))
        return {k: s.sample(kk) for (k, s), kk in zip(self.spaces.items(), keys)}


class Move2HearGymnax:
    """Active audio-visual source separation as a gymnax environment."""

    def __init__(self, env_params: EnvParams, banks: Banks):
        self._default = GymnaxParams(env=env_params, banks=banks)

    @property
    def name(self) -> str:
        return f"Move2Hear-{self._default.env.task}"

    @property
    def num_actions(self) -> int:
        return NUM_ACTIONS

    @property
    def default_params(self) -> GymnaxParams:
        return self._default

    def action_space(self, params: GymnaxParams | None = None) -> Discrete:
        return Discrete(NUM_ACTIONS)

    def observation_space(self, params: GymnaxParams | None = None) -> Dict:
        p = params or self._default
        h, w = p.banks.scenes.rgb.shape[-3:-1]
        return Dict(
            {
                "rgb": Box(0, 255, (h, w, 3), jnp.uint8),
                "mix_mag": Box(0.0, jnp.inf, (N_BINS, N_FRAMES, 2), jnp.float32),
                "target_class": Discrete(NUM_CLASSES),
            }
        )

    def reset_env(self, key: chex.PRNGKey, params: GymnaxParams):
        return core.reset(key, params.env, params.banks)

    def step_env(self, key, state: EnvState, action, params: GymnaxParams):
        obs, state, reward, _, info = core.step(key, state, action, params.env, params.banks)
        return obs, state, reward, jnp.bool_(False), info

    def is_truncated(self, state: EnvState, params: GymnaxParams) -> chex.Array:
        return state.t >= params.env.max_steps

    def reset(self, key: chex.PRNGKey, params: GymnaxParams | None = None):
        return self.reset_env(key, params or self._default)

    def step(self, key: chex.PRNGKey, state: EnvState, action, params: GymnaxParams | None = None):
        params = params or self._default
        key_step, key_reset = jax.random.split(key)
        obs_st, state_st, reward, terminated, info = self.step_env(key_step, state, action, params)
        truncated = self.is_truncated(state_st, params)
        done = jnp.logical_or(terminated, truncated)
        obs_re, state_re = self.reset_env(key_reset, params)
        state = jax.tree.map(lambda r, s: jax.lax.select(done, r, s), state_re, state_st)
        obs = jax.tree.map(lambda r, s: jax.lax.select(done, r, s), obs_re, obs_st)
        info = {
            **info,
            "terminated": terminated,
            "truncated": truncated,
            "final_observation": obs_st,
        }
        return obs, state, reward, terminated, truncated, info
