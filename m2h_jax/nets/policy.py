"""GRU actor-critic of the active audio-visual controller (pi^Q, pi^N; also the AV Navigator and
Novelty baselines).

The paper's supplement says "bidirectional GRU"; a policy acting online can only run forward in
time, and DESIGN (and **orig**'s ``RNNStateEncoder``) use a one-layer unidirectional GRU. Its
hidden state is zeroed at every step whose ``episode_start`` flag is set (**orig** multiplies it by
the not-done mask). Sequences are time-major ``[T, B, ...]``; one acting step is ``T = 1``.
"""

from __future__ import annotations

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp

from m2h_jax import dsp
from m2h_jax.config.nets import NetConfig
from m2h_jax.nets.encoders import (
    BinauralEncoder,
    ConvEncoder,
    MonauralEncoder,
    VisualEncoder,
)
from m2h_jax.nets.unet import class_planes

ACTOR_GAIN = 0.01


class ResetGRUCell(nn.Module):
    """torch ``nn.GRU`` cell equations, with the hidden state reset where ``episode_start``.

    r = s(W_ir x + b_ir + W_hr h + b_hr), z = s(W_iz x + b_iz + W_hz h + b_hz),
    n = tanh(W_in x + b_in + r * (W_hn h + b_hn)), h' = (1 - z) n + z h.
    Weights orthogonal, biases zero (**orig** / habitat ``RNNStateEncoder``).
    """

    hidden: int

    @nn.compact
    def __call__(
        self, h: jax.Array, inputs: tuple[jax.Array, jax.Array]
    ) -> tuple[jax.Array, jax.Array]:
        x, start = inputs
        chex.assert_rank([h, x, start], [2, 2, 1])
        h = jnp.where(start[:, None], jnp.zeros_like(h), h)
        ortho = nn.initializers.orthogonal()
        gx = nn.Dense(3 * self.hidden, kernel_init=ortho, name="ih")(x)
        gh = nn.Dense(3 * self.hidden, kernel_init=ortho, name="hh")(h)
        xr, xz, xn = jnp.split(gx, 3, axis=-1)
        hr, hz, hn = jnp.split(gh, 3, axis=-1)
        r = jax.nn.sigmoid(xr + hr)
        z = jax.nn.sigmoid(xz + hz)
        n = jnp.tanh(xn + r * hn)
        h_new = (1.0 - z) * n + z * h
        return h_new, h_new


class ActorCritic(nn.Module):
    """GRU over per-step features, then actor logits (orthogonal, gain 0.01) and critic value.

    ``aux_dim > 0`` adds a linear auxiliary head on the GRU state (a goal descriptor, e.g. the
    target's direction; ``ppo.nav_aux_coef``). Its prediction ``[T, B, aux_dim]`` is sown into
    the ``intermediates`` collection as ``aux``, so the outputs (and every caller) stay the same
    and a policy trained with it also runs without it."""

    cfg: NetConfig
    aux_dim: int = 0

    @nn.compact
    def __call__(
        self, h0: jax.Array, feats: jax.Array, episode_start: jax.Array
    ) -> tuple[jax.Array, jax.Array, jax.Array]:
        """``h0 [B, H]``, ``feats [T, B, D]``, ``episode_start [T, B]`` bool ->
        (``h_T [B, H]``, ``logits [T, B, A]``, ``value [T, B]``)."""
        cfg = self.cfg
        t, b = episode_start.shape
        chex.assert_shape(h0, (b, cfg.gru_hidden))
        chex.assert_rank(feats, 3)
        chex.assert_shape(feats, (t, b, None))
        scan = nn.scan(
            ResetGRUCell, variable_broadcast="params", split_rngs={"params": False},
            in_axes=0, out_axes=0,
        )
        h_t, hs = scan(cfg.gru_hidden, name="gru")(h0, (feats, episode_start))
        logits = nn.Dense(cfg.n_actions, kernel_init=nn.initializers.orthogonal(ACTOR_GAIN),
                          name="actor")(hs)
        value = nn.Dense(1, kernel_init=nn.initializers.orthogonal(1.0), name="critic")(hs)[..., 0]
        if self.aux_dim:
            self.sow("intermediates", "aux", nn.Dense(self.aux_dim, name="aux_head")(hs))
        chex.assert_shape(logits, (t, b, cfg.n_actions))
        chex.assert_shape(value, (t, b))
        return h_t, logits, value


class Move2HearPolicy(nn.Module):
    """E_V(V_t), E_B(B~_t), E_M(M~_t (+) M''_t) concatenated -> GRU actor-critic.
    ``prepared``: `bin_sep` and `mono` arrive as E_B's and E_M's transformed inputs
    (nets.encoders.binaural_input / monaural_input) and `refined` is None: the same function,
    with the parameter-free transforms done once per PPO update instead of once per epoch."""

    cfg: NetConfig
    aux_dim: int = 0  # see ActorCritic
    prepared: bool = False

    @nn.compact
    def __call__(
        self,
        h0: jax.Array,
        rgb: jax.Array,
        bin_sep: jax.Array,
        mono: jax.Array,
        refined: jax.Array | None,
        episode_start: jax.Array,
    ) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Time-major inputs ``rgb [T, B, H, W, 3]``, ``bin_sep [T, B, 512, 32, 2]``,
        ``mono`` / ``refined [T, B, 512, 32]``, ``episode_start [T, B]``; see :class:`ActorCritic`.
        Separator outputs should arrive through ``lax.stop_gradient`` (**orig** detaches them)."""
        t, b = episode_start.shape
        chex.assert_shape(rgb, (t, b, None, None, 3))
        flat = lambda a: a.reshape(t * b, *a.shape[2:])
        f = jnp.concatenate(
            [
                VisualEncoder(self.cfg, name="E_V")(flat(rgb)),
                BinauralEncoder(self.cfg, self.prepared, name="E_B")(flat(bin_sep)),
                MonauralEncoder(self.cfg, self.prepared, name="E_M")(
                    flat(mono), None if self.prepared else flat(refined)),
            ],
            axis=-1,
        ).reshape(t, b, -1)
        return ActorCritic(self.cfg, self.aux_dim, name="actor_critic")(h0, f, episode_start)


class NoveltyPolicy(nn.Module):
    """Novelty baseline (paper §4, after Bellemare et al. 2016): a visual exploration agent,
    E_V(V_t) -> GRU actor-critic (same E_V architecture as Move2Hear, supplement)."""

    cfg: NetConfig

    @nn.compact
    def __call__(
        self, h0: jax.Array, rgb: jax.Array, episode_start: jax.Array
    ) -> tuple[jax.Array, jax.Array, jax.Array]:
        """``rgb [T, B, H, W, 3]``, ``episode_start [T, B]``; see :class:`ActorCritic`."""
        t, b = episode_start.shape
        chex.assert_shape(rgb, (t, b, None, None, 3))
        f = VisualEncoder(self.cfg, name="E_V")(rgb.reshape(t * b, *rgb.shape[2:]))
        return ActorCritic(self.cfg, name="actor_critic")(h0, f.reshape(t, b, -1), episode_start)


class AVNavigatorPolicy(nn.Module):
    """AV Navigator baseline (Chen et al. 2020, adapted in the paper's supplement): E_V(V_t) and
    an audio encoder on the *mixture* with the target class as an extra channel (the input space
    of f_B: sliced log1p|B_mix| (+) G^y) -> GRU actor-critic. ``cfg.n_actions`` includes Stop."""

    cfg: NetConfig
    aux_dim: int = 0  # see ActorCritic

    @nn.compact
    def __call__(
        self,
        h0: jax.Array,
        rgb: jax.Array,
        mix_log1p: jax.Array,
        target_class: jax.Array,
        episode_start: jax.Array,
    ) -> tuple[jax.Array, jax.Array, jax.Array]:
        """``rgb [T, B, H, W, 3]``, ``mix_log1p [T, B, 512, 32, 2]``, ``target_class [T, B]``."""
        t, b = episode_start.shape
        chex.assert_shape(mix_log1p, (t, b, dsp.N_BINS, dsp.N_FRAMES, 2))
        chex.assert_shape(target_class, (t, b))
        flat = lambda a: a.reshape(t * b, *a.shape[2:])
        x = dsp.slice_freq(flat(mix_log1p))
        x = jnp.concatenate([x, class_planes(flat(target_class), x.shape[1:3], self.cfg)], -1)
        f = jnp.concatenate(
            [
                VisualEncoder(self.cfg, name="E_V")(flat(rgb)),
                ConvEncoder(self.cfg, (8, 4, 2), name="E_A")(x),
            ],
            axis=-1,
        ).reshape(t, b, -1)
        return ActorCritic(self.cfg, self.aux_dim, name="actor_critic")(h0, f, episode_start)
