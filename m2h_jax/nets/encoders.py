"""Feature encoders of the active audio-visual controller: E_V, E_B, E_M (supplement).

Each is conv k0/s0 -> ReLU -> conv k1/s1 -> ReLU -> conv k2/1 (-> ReLU) -> flatten -> FC -> ReLU,
VALID padding, biases initialised to zero (**orig**). E_V: kernels 8, 4, 3 and no ReLU after its
third conv (**orig** ``VisualCNN``); E_B / E_M: kernels 8, 4, 2 with the ReLU (**orig**
``AudioCNN``). Flattening is NHWC (torch flattens NCHW: only matters when importing weights).
"""

from __future__ import annotations

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp

from m2h_jax import dsp
from m2h_jax.config.nets import NetConfig
from m2h_jax.nets.layers import kaiming_normal
from m2h_jax.nets.modules import Conv


class ConvEncoder(nn.Module):
    """The shared 3-conv + FC encoder body: ``[B, H, W, C] -> [B, embed]``."""

    cfg: NetConfig
    kernels: tuple[int, int, int]
    strides: tuple[int, int, int] = (4, 2, 1)
    relu_last_conv: bool = True

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        cfg = self.cfg
        chex.assert_rank(x, 4)
        b = x.shape[0]
        for i, (width, k, s) in enumerate(zip(cfg.enc_channels, self.kernels, self.strides,
                                              strict=True)):
            if min(x.shape[1:3]) < k:  # a clear error instead of an empty conv deep in init
                raise ValueError(
                    f"{self.name}: input {tuple(x.shape[1:3])} too small for conv{i} (kernel {k}, "
                    f"stride {s}); E_V needs views of at least 36 x 36 pixels (render.width/height)"
                )
            x = Conv(width, k, s, 0, gain=cfg.gain_relu, impl=cfg.impl, mode=cfg.conv_taps,
                     name=f"conv{i}")(x)
            if i < 2 or self.relu_last_conv:
                x = nn.relu(x)
        x = x.reshape(b, -1)
        x = nn.Dense(cfg.embed, kernel_init=kaiming_normal(cfg.gain_relu), name="fc")(x)
        x = nn.relu(x)
        chex.assert_shape(x, (b, cfg.embed))
        return x


class VisualEncoder(nn.Module):
    """E_V: egocentric RGB ``[B, H, W, 3]`` uint8 (scaled by 1/255) -> ``[B, embed]``."""

    cfg: NetConfig

    @nn.compact
    def __call__(self, rgb: jax.Array) -> jax.Array:
        chex.assert_rank(rgb, 4)
        chex.assert_axis_dimension(rgb, -1, 3)
        x = rgb.astype(jnp.float32) / 255.0
        return ConvEncoder(self.cfg, (8, 4, 3), relu_last_conv=False, name="cnn")(x)


def _log1p_sliced(spec: jax.Array) -> jax.Array:
    return dsp.slice_freq(jnp.log1p(jnp.maximum(spec, 0.0)))  # **orig** log1p(clamp(., 0))


def binaural_input(bin_sep: jax.Array) -> jax.Array:
    """E_B's parameter-free input transform: B~ ``[..., 512, 32, 2]`` -> log1p, sliced
    ``[..., 32, 32, 32]``."""
    return _log1p_sliced(bin_sep)


def monaural_input(mono: jax.Array, refined: jax.Array) -> jax.Array:
    """E_M's parameter-free input transform: M~ (+) M'' (each ``[..., 512, 32]``) -> log1p,
    sliced ``[..., 32, 32, 32]``."""
    return _log1p_sliced(jnp.stack([mono, refined], axis=-1))


class BinauralEncoder(nn.Module):
    """E_B: separated binaural B~ ``[B, 512, 32, 2]`` -> ``[B, embed]`` (log1p, sliced).
    ``prepared``: the input is ``binaural_input(B~)`` already (the PPO epochs transform
    their rollout once per update, rl.cyclic)."""

    cfg: NetConfig
    prepared: bool = False

    @nn.compact
    def __call__(self, bin_sep: jax.Array) -> jax.Array:
        chex.assert_rank(bin_sep, 4)
        if not self.prepared:
            chex.assert_axis_dimension(bin_sep, -1, 2)
            bin_sep = binaural_input(bin_sep)
        return ConvEncoder(self.cfg, (8, 4, 2), name="cnn")(bin_sep)


class MonauralEncoder(nn.Module):
    """E_M: M-bar = M~ (+) M'' (each ``[B, 512, 32]``) -> ``[B, embed]`` (log1p, sliced).
    ``prepared``: `mono` is ``monaural_input(M~, M'')`` already and `refined` is None."""

    cfg: NetConfig
    prepared: bool = False

    @nn.compact
    def __call__(self, mono: jax.Array, refined: jax.Array | None = None) -> jax.Array:
        if self.prepared:
            chex.assert_rank(mono, 4)
            x = mono
        else:
            chex.assert_rank(mono, 3)
            chex.assert_equal_shape([mono, refined])
            x = monaural_input(mono, refined)
        return ConvEncoder(self.cfg, (8, 4, 2), name="cnn")(x)
