"""Target audio separator f_A = f_R . f_M . f_B (paper Sec. 3.2; supplement "CNN Architecture").

All spectrogram arguments are magnitudes in the observation layout ``[B, 512, 32, C]`` (or
``[B, 512, 32]`` for mono); the modules slice them to the networks' ``[B, 32, 32, 16C]`` layout
(:func:`m2h_jax.dsp.slice_freq`) themselves. BatchNorm mode is always explicit: pass
``train=True`` (batch statistics; call ``apply(..., mutable=["batch_stats"])``) or
``train=False`` (running statistics).
"""

from __future__ import annotations

from collections.abc import Callable

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp

from m2h_jax import dsp
from m2h_jax.config.nets import NetConfig
from m2h_jax.nets.modules import Conv, ConvTranspose4x4s2, batch_norm_act


class UNet(nn.Module):
    """U-Net of f_B / f_M: 5 x [conv 4x4 s2 p1, BN, LeakyReLU 0.2] down, 5 x [transposed conv
    4x4 s2 p1, BN, ReLU] up with skip concatenations, then a 1x1 conv (with bias).

    The output goes through a ReLU (our choice, after the paper's "ReLU activations in the last
    layer"; **orig** left the 1x1 conv linear and clamped downstream), so masks and magnitudes
    are non-negative. Convs before BN carry no bias (**orig**: ``bias=False``).
    """

    cfg: NetConfig
    out_channels: int

    @nn.compact
    def __call__(self, x: jax.Array, *, train: bool) -> jax.Array:
        cfg = self.cfg
        chex.assert_rank(x, 4)
        b, h, w, _ = x.shape
        n = len(cfg.unet_widths)
        chex.assert_equal((h % 2**n, w % 2**n), (0, 0))
        def bn_act(name: str, slope: float) -> Callable[[jax.Array], jax.Array]:
            return batch_norm_act(train, cfg.bn_momentum, cfg.bn_eps, slope, cfg.impl, name)

        feats = []
        for i, width in enumerate(cfg.unet_widths):
            x = Conv(width, 4, 2, 1, use_bias=False, gain=cfg.gain_leaky, impl=cfg.impl,
                     name=f"down{i}")(x)
            x = bn_act(f"down{i}_bn", 0.2)(x)
            feats.append(x)
        skips = feats[:-1][::-1]
        outs = [*cfg.unet_widths[:-1][::-1], self.out_channels]
        for i, width in enumerate(outs):
            x = ConvTranspose4x4s2(width, gain=cfg.gain_relu, impl=cfg.impl, name=f"up{i}")(x)
            x = bn_act(f"up{i}_bn", 0.0)(x)
            if i < len(skips):
                x = jnp.concatenate([x, skips[i]], axis=-1)
        x = Conv(self.out_channels, 1, gain=cfg.gain_relu, impl=cfg.impl, name="final")(x)
        x = nn.relu(x)
        chex.assert_shape(x, (b, h, w, self.out_channels))
        return x


def class_planes(target_class: jax.Array, shape: tuple[int, int], cfg: NetConfig) -> jax.Array:
    """Target class G^y as planes ``[B, H, W, 1 or n_classes]`` (concatenated after slicing)."""
    chex.assert_rank(target_class, 1)
    if cfg.class_input == "orig":
        v = (target_class.astype(jnp.float32) + 1.0)[:, None, None, None]  # **orig**: class + 1
    else:
        v = jax.nn.one_hot(target_class, cfg.n_classes)[:, None, None, :]
    return jnp.broadcast_to(v, (target_class.shape[0], *shape, v.shape[-1]))


class BinauralSeparator(nn.Module):
    """f_B: ratio mask R~ = f_B(log1p|B_mix| (+) G^y); separated binaural B~ = R~ * |B_mix|."""

    cfg: NetConfig

    @nn.compact
    def __call__(self, mix_log1p: jax.Array, target_class: jax.Array, *, train: bool) -> jax.Array:
        """``mix_log1p [B, 512, 32, 2]``, ``target_class [B]`` int -> mask ``[B, 512, 32, 2]``."""
        chex.assert_rank(mix_log1p, 4)
        b, f, t, c = mix_log1p.shape
        chex.assert_shape(target_class, (b,))
        x = dsp.slice_freq(mix_log1p)
        x = jnp.concatenate([x, class_planes(target_class, x.shape[1:3], self.cfg)], axis=-1)
        y = UNet(self.cfg, out_channels=(f // dsp.SLICE) * c, name="unet")(x, train=train)
        mask = dsp.unslice_freq(y, n_slices=f // dsp.SLICE)
        chex.assert_shape(mask, (b, f, t, c))
        return mask


def apply_mask(mask: jax.Array, mix_log1p: jax.Array) -> jax.Array:
    """B~ = R~ * |B_mix| from the log1p mixture observation."""
    chex.assert_equal_shape([mask, mix_log1p])
    return mask * jnp.expm1(mix_log1p)


class MonauralPredictor(nn.Module):
    """f_M: M~ = f_M(log1p B~), the target's monaural magnitude (room/spatial effects removed);
    with ``cfg.mono_output == "mask"`` the U-Net's output is a ratio mask on B~'s ear-mean."""

    cfg: NetConfig

    @nn.compact
    def __call__(self, bin_sep: jax.Array, *, train: bool) -> jax.Array:
        """``bin_sep`` (B~) ``[B, 512, 32, 2]`` -> M~ ``[B, 512, 32]`` >= 0."""
        chex.assert_rank(bin_sep, 4)
        b, f, t, _ = bin_sep.shape
        x = dsp.slice_freq(jnp.log1p(jnp.maximum(bin_sep, 0.0)))  # **orig** log1p(clamp(., 0))
        y = UNet(self.cfg, out_channels=f // dsp.SLICE, name="unet")(x, train=train)
        mono = dsp.unslice_freq(y, n_slices=f // dsp.SLICE)[..., 0]
        if self.cfg.mono_output == "mask":  # a ratio mask on B~'s ear-mean magnitude
            mono = mono * jnp.mean(jnp.maximum(bin_sep, 0.0), axis=-1)
        chex.assert_shape(mono, (b, f, t))
        return mono


class AcousticMemoryRefiner(nn.Module):
    """f_R: M''_t = f_R(M~_t (+) M''_{t-1}): conv3x3 -> BN -> ReLU -> conv3x3 (no biases, **orig**).

    Works on raw magnitudes (**orig**), and its output is left linear as in **orig**. Before the
    first step the caller passes M''_{-1} = M~_0.

    With ``cfg.refiner_residual`` the two convs predict a correction added to M~_t, and the
    last conv starts at zero, so an untrained f_R returns f_M's own estimate instead of a
    random map (-21 dB SI-SDR): at CPU budgets f_R gets too few updates to catch up with M~
    from a random start (docs/results/history.md, "f_R").
    """

    cfg: NetConfig

    @nn.compact
    def __call__(self, mono: jax.Array, prev_refined: jax.Array, *, train: bool) -> jax.Array:
        """``mono``, ``prev_refined`` ``[B, 512, 32]`` -> M''_t ``[B, 512, 32]``."""
        cfg = self.cfg
        chex.assert_rank(mono, 3)
        chex.assert_equal_shape([mono, prev_refined])
        b, f, t = mono.shape
        x = dsp.slice_freq(jnp.stack([mono, prev_refined], axis=-1))
        x = Conv(cfg.refiner_width, 3, 1, 1, use_bias=False, gain=cfg.gain_relu, impl=cfg.impl,
                 name="conv0")(x)
        x = batch_norm_act(train, cfg.bn_momentum, cfg.bn_eps, 0.0, cfg.impl, "bn0")(x)
        gain = 0.0 if cfg.refiner_residual else cfg.gain_relu  # zero kernel: starts as M~_t
        x = Conv(f // dsp.SLICE, 3, 1, 1, use_bias=False, gain=gain, impl=cfg.impl,
                 name="conv1")(x)
        out = dsp.unslice_freq(x, n_slices=f // dsp.SLICE)[..., 0]
        if cfg.refiner_residual:
            out = mono + out
        chex.assert_shape(out, (b, f, t))
        return out
