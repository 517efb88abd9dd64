"""Convolution primitives in two formulations that compute the same function.

* ``plain``: ``nn.Conv`` / ``nn.ConvTranspose`` (XLA convolutions). Reference semantics.
* ``fast``: the same convolutions as space-to-depth + one dense matmul + a fused sum of shifted
  slices. XLA:CPU runs strided / lhs-dilated convolutions (the transposed conv, and every strided
  conv's input gradient) through a slow generic loop, and its concatenate fusions are slow too,
  while its matmuls reach most of the machine's peak. So every convolution here becomes:

  1. space-to-depth by the stride (a reshape + transpose), turning a stride-s conv into a
     stride-1 conv over ``ceil(k/s)^2`` taps of ``s*s*C`` channels;
  2. either **scatter** (``Z = X @ [K_t1 | K_t2 | ...]``: every input pixel emits all its tap
     contributions with one wide matmul, then ``Y = sum_t shift_t(Z_t)``, a single elementwise
     fusion) or **gather** (im2col: concatenate the tap-shifted inputs, one matmul). Scatter wins
     on large maps (no big concatenate), gather on small ones (scatter wastes the border taps);
  3. the 4x4 stride-2 transposed conv (decoder) is the scatter form of its 16 taps with the 2x2
     output phases summed from 9 shifted slices and interleaved by depth-to-space (sub-pixel
     convolution), so no zero-dilated input and no wasted multiply.

  Gradients are those of matmuls, pads and slices: all fast on XLA:CPU.

Kernels are HWIO ``[kh, kw, C_in, C_out]`` in both formulations (one parameter layout). The
transposed conv kernel follows ``nn.ConvTranspose(padding=((2, 2), (2, 2)),
transpose_kernel=False)``, which equals torch ``ConvTranspose2d(k=4, s=2, p=1)`` with the torch
weight ``W[i, o, ky, kx]`` stored as ``K[3 - ky, 3 - kx, i, o]`` (:func:`torch_convT_to_flax`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Literal

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

Impl = Literal["fast", "plain"]
TapMode = Literal["auto", "gather", "scatter"]
_DN = ("NHWC", "HWIO", "NHWC")
Initializer = Callable[..., jax.Array]

# Output maps at least this many pixels use the scatter form (measured crossover on XLA:CPU).
SCATTER_MIN_OUT_PIXELS = 64
# Transposed convs on at least this many input pixels use the hand-written backward.
CUSTOM_VJP_MIN_IN_PIXELS = 16


# ----------------------------------------------------------------------------- initializers


def torch_fan_in(shape: Sequence[int], transposed: bool = False) -> int:
    """PyTorch's fan-in for an HWIO kernel (or [in, out] dense kernel).

    torch computes fan-in from its weight's dim 1 times the receptive field: ``C_in`` for Conv2d /
    Linear but ``C_out`` for ConvTranspose2d (its weight is ``[in, out, kh, kw]``).
    """
    receptive = math.prod(shape[:-2])
    return receptive * (shape[-1] if transposed else shape[-2])


def kaiming_normal(gain: float, transposed: bool = False) -> Initializer:
    """``torch.nn.init.kaiming_normal_`` (fan-in mode): N(0, (gain / sqrt(fan_in))^2)."""

    def init(key: jax.Array, shape: Sequence[int], dtype: jnp.dtype = jnp.float32) -> jax.Array:
        std = gain / math.sqrt(torch_fan_in(shape, transposed))
        return std * jax.random.normal(key, shape, dtype)

    return init


def torch_kaiming_gain(a: float) -> float:
    """Gain torch's ``kaiming_normal_(w, a)`` uses: ``sqrt(2 / (1 + a^2))`` (leaky_relu default)."""
    return math.sqrt(2.0 / (1.0 + a * a))


# **orig** calls kaiming_normal_(w, calculate_gain(...)), passing the *gain* as the negative slope
# ``a``; these are the effective gains that results in.
ORIG_GAIN_LEAKY = torch_kaiming_gain(math.sqrt(2.0 / (1.0 + 0.2**2)))  # U-Net encoder, ~0.827
ORIG_GAIN_RELU = torch_kaiming_gain(math.sqrt(2.0))  # decoder, f_R, E_*, ~0.816
HE_GAIN_RELU = math.sqrt(2.0)
HE_GAIN_LEAKY = math.sqrt(2.0 / (1.0 + 0.2**2))


# ----------------------------------------------------------------------------- layout helpers


def space_to_depth(x: chex.Array, s: int) -> chex.Array:
    """``[B, H, W, C] -> [B, H/s, W/s, (s, s, C)]`` (row phase, column phase, channel)."""
    b, h, w, c = x.shape
    y = x.reshape(b, h // s, s, w // s, s, c).transpose(0, 1, 3, 2, 4, 5)
    return y.reshape(b, h // s, w // s, s * s * c)


def depth_to_space(y: chex.Array, s: int) -> chex.Array:
    """Inverse of :func:`space_to_depth`."""
    b, h, w, d = y.shape
    c = d // (s * s)
    x = y.reshape(b, h, w, s, s, c).transpose(0, 1, 3, 2, 4, 5)
    return x.reshape(b, h * s, w * s, c)


def _s2d_kernel(k: chex.Array, s: int) -> chex.Array:
    """``[kh, kw, C, O] -> [ceil(kh/s), ceil(kw/s), (s, s, C), O]`` (s2d order)."""
    kh, kw, c, o = k.shape
    th, tw = -(-kh // s), -(-kw // s)
    k = jnp.pad(k, ((0, th * s - kh), (0, tw * s - kw), (0, 0), (0, 0)))
    k = k.reshape(th, s, tw, s, c, o).transpose(0, 2, 1, 3, 4, 5)
    return k.reshape(th, tw, s * s * c, o)


def _taps_conv(x: chex.Array, k: chex.Array, ho: int, wo: int, mode: TapMode) -> chex.Array:
    """Stride-1 VALID correlation of ``x [B, H, W, C]`` with ``k [th, tw, C, O]``, output cropped
    to ``[B, ho, wo, O]`` (``ho <= H - th + 1``)."""
    b, h, w, c = x.shape
    th, tw, _, o = k.shape
    if mode == "auto":
        mode = "scatter" if ho * wo >= SCATTER_MIN_OUT_PIXELS else "gather"
    if th == tw == 1:
        return (x[:, :ho, :wo].reshape(-1, c) @ k.reshape(c, o)).reshape(b, ho, wo, o)
    if mode == "gather":
        cols = [x[:, i : i + ho, j : j + wo] for i in range(th) for j in range(tw)]
        return (jnp.concatenate(cols, -1).reshape(-1, th * tw * c) @ k.reshape(-1, o)).reshape(
            b, ho, wo, o
        )
    # scatter: one wide matmul on the unshifted input, then a fused shifted sum.
    kk = k.transpose(2, 0, 1, 3).reshape(c, th * tw * o)
    z = (x.reshape(-1, c) @ kk).reshape(b, h, w, th, tw, o)
    out = z[:, 0:ho, 0:wo, 0, 0]
    for i in range(th):
        for j in range(tw):
            if i or j:
                out = out + z[:, i : i + ho, j : j + wo, i, j]
    return out


def conv2d_fast(
    x: chex.Array,
    k: chex.Array,
    stride: int = 1,
    padding: int = 0,
    mode: TapMode = "auto",
) -> chex.Array:
    """``lax.conv_general_dilated(x, k, (s, s), ((p, p), (p, p)))`` without strided convolutions."""
    b, h, w, c = x.shape
    kh, kw, _, _ = k.shape
    s = stride
    ho = (h + 2 * padding - kh) // s + 1
    wo = (w + 2 * padding - kw) // s + 1
    hp = -(-(h + 2 * padding) // s) * s  # round the padded size up to a multiple of s
    wp = -(-(w + 2 * padding) // s) * s
    xp = jnp.pad(x, ((0, 0), (padding, hp - h - padding), (padding, wp - w - padding), (0, 0)))
    if s > 1:
        xp, k = space_to_depth(xp, s), _s2d_kernel(k, s)
    return _taps_conv(xp, k, ho, wo, mode)


def _convT_phases(x: chex.Array, kr: chex.Array) -> chex.Array:
    """Forward of :func:`conv_transpose4x4s2_fast` given the tap-flipped kernel ``kr``."""
    b, h, w, c = x.shape
    o = kr.shape[-1]
    xm = x.reshape(-1, c)
    out = None
    for a in range(2):
        for bb in range(2):
            # Output phase (a, bb) at (m, n) sums input (m - 1 + a + ey, n - 1 + bb + ex) at tap
            # ky' = 3 - a - 2 ey, kx' = 3 - bb - 2 ex: one [M, C] @ [C, 4 O] matmul per phase
            # keeps every intermediate 4x smaller than a 16-tap one (large XLA:CPU buffers are
            # mmapped afresh on every call and page-fault).
            kp = jnp.stack([jnp.stack([kr[3 - a - 2 * ey, 3 - bb - 2 * ex] for ex in range(2)])
                            for ey in range(2)])  # [2, 2, C, O]
            z = (xm @ kp.transpose(2, 0, 1, 3).reshape(c, 4 * o)).reshape(b, h, w, 2, 2, o)
            zp = jnp.pad(z, ((0, 0), (1, 1), (1, 1), (0, 0), (0, 0), (0, 0)))
            ph = None
            for ey in range(2):
                for ex in range(2):
                    term = zp[:, a + ey : a + ey + h, bb + ex : bb + ex + w, ey, ex]
                    ph = term if ph is None else ph + term
            # Interleave by padding into the phase slot and summing (one fused loop; XLA:CPU
            # concatenates slowly).
            ph = jnp.pad(ph[:, :, None, :, None],
                         ((0, 0), (0, 0), (a, 1 - a), (0, 0), (bb, 1 - bb), (0, 0)))
            out = ph if out is None else out + ph
    return out.reshape(b, 2 * h, 2 * w, o)


@jax.custom_vjp
def _convT_fast(x: chex.Array, kr: chex.Array) -> chex.Array:
    return _convT_phases(x, kr)


def _convT_fwd(x: chex.Array, kr: chex.Array) -> tuple[chex.Array, tuple[chex.Array, chex.Array]]:
    return _convT_phases(x, kr), (x, kr)


def _convT_bwd(
    res: tuple[chex.Array, chex.Array], dy: chex.Array
) -> tuple[chex.Array, chex.Array]:
    """Adjoint by hand: input pixel i feeds output 2i - 1 + ky' through kr[ky'], so
    dx = conv(dy, kr^T, stride 2, pad 1) and dkr[ky'] = sum_i x[i]^T dy[2i - 1 + ky'], the latter
    as 4 matmuls over the space-to-depth of the padded dy (ky' = 2 ey + py)."""
    x, kr = res
    b, h, w, c = x.shape
    o = kr.shape[-1]
    dx = conv2d_fast(dy, kr.transpose(0, 1, 3, 2), 2, 1)
    dys = space_to_depth(jnp.pad(dy, ((0, 0), (1, 1), (1, 1), (0, 0))), 2)  # [B, h+1, w+1, 4O]
    xt = x.reshape(-1, c).T
    blocks = [[xt @ dys[:, ey : ey + h, ex : ex + w].reshape(-1, 4 * o) for ex in range(2)]
              for ey in range(2)]  # [C, (py, px, O)] per (ey, ex)
    g = jnp.stack([jnp.stack(r) for r in blocks]).reshape(2, 2, c, 2, 2, o)  # ey ex c py px o
    dkr = g.transpose(0, 3, 1, 4, 2, 5).reshape(4, 4, c, o)
    return dx, dkr


_convT_fast.defvjp(_convT_fwd, _convT_bwd)


def conv_transpose4x4s2_fast(x: chex.Array, k: chex.Array) -> chex.Array:
    """``nn.ConvTranspose(k, (4, 4), (2, 2), ((2, 2), (2, 2)))``: ``[B,H,W,C] -> [B,2H,2W,O]``.

    Sub-pixel form: input pixel ``i`` feeds output ``2i - 1 + ky'`` with ``ky' = 3 - ky`` (torch
    order), so each of the 4 output phases is a 2x2-tap stride-1 conv of the input (scatter form,
    one matmul per phase), interleaved by depth-to-space. The backward is written by hand
    (custom VJP): a fast strided conv for the input gradient and 4 matmuls for the kernel.
    """
    chex.assert_rank([x, k], 4)
    chex.assert_equal(k.shape[:2], (4, 4))
    kr = k[::-1, ::-1]
    if x.shape[1] * x.shape[2] < CUSTOM_VJP_MIN_IN_PIXELS:
        return _convT_phases(x, kr)  # tiny maps: autodiff's pads beat a strided-conv backward
    return _convT_fast(x, kr)


def conv2d_plain(x: chex.Array, k: chex.Array, stride: int = 1, padding: int = 0) -> chex.Array:
    return lax.conv_general_dilated(
        x, k, (stride, stride), ((padding, padding), (padding, padding)), dimension_numbers=_DN
    )


def conv_transpose4x4s2_plain(x: chex.Array, k: chex.Array) -> chex.Array:
    return lax.conv_transpose(x, k, (2, 2), ((2, 2), (2, 2)), dimension_numbers=_DN)


def torch_convT_to_flax(w: np.ndarray) -> np.ndarray:
    """torch ``ConvTranspose2d`` weight ``[in, out, kh, kw]`` -> our HWIO kernel (flipped)."""
    return np.ascontiguousarray(np.transpose(w, (2, 3, 0, 1))[::-1, ::-1])


def torch_conv_to_flax(w: np.ndarray) -> np.ndarray:
    """torch ``Conv2d`` weight ``[out, in, kh, kw]`` -> HWIO kernel."""
    return np.ascontiguousarray(np.transpose(w, (2, 3, 1, 0)))


# ----------------------------------------------------------------------------- modules


class _Kernel(nn.Module):
    """Holds a conv kernel (and bias) under the same names ``nn.Conv`` uses."""

    shape: tuple[int, ...]
    kernel_init: Initializer
    use_bias: bool = False

    @nn.compact
    def __call__(self) -> tuple[jax.Array, jax.Array | None]:
        k = self.param("kernel", self.kernel_init, self.shape)
        b = self.param("bias", nn.initializers.zeros, (self.shape[-1],)) if self.use_bias else None
        return k, b


class Conv(nn.Module):
    """2-D convolution (square kernel, symmetric padding), ``plain`` or ``fast``.

    Parameters live at ``conv/kernel`` (and ``conv/bias``) for both implementations, exactly
    where ``nn.Conv(name="conv")`` puts them, so one parameter tree runs either way.
    """

    features: int
    kernel_size: int
    stride: int = 1
    padding: int = 0
    use_bias: bool = True
    gain: float = ORIG_GAIN_RELU
    impl: Impl = "fast"
    mode: TapMode = "auto"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        chex.assert_rank(x, 4)
        c = x.shape[-1]
        init = kaiming_normal(self.gain)
        ks = self.kernel_size
        if self.impl == "plain":
            p = self.padding
            return nn.Conv(
                self.features, (ks, ks), (self.stride, self.stride), ((p, p), (p, p)),
                use_bias=self.use_bias, kernel_init=init, name="conv",
            )(x)
        k, b = _Kernel((ks, ks, c, self.features), init, self.use_bias, name="conv")()
        y = conv2d_fast(x, k, self.stride, self.padding, self.mode)
        return y if b is None else y + b


class ConvTranspose4x4s2(nn.Module):
    """torch ``ConvTranspose2d(k=4, s=2, p=1)`` (doubles H and W), ``plain`` or ``fast``."""

    features: int
    use_bias: bool = False
    gain: float = ORIG_GAIN_RELU
    impl: Impl = "fast"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        chex.assert_rank(x, 4)
        c = x.shape[-1]
        init = kaiming_normal(self.gain, transposed=True)
        if self.impl == "plain":
            return nn.ConvTranspose(
                self.features, (4, 4), (2, 2), ((2, 2), (2, 2)),
                use_bias=self.use_bias, kernel_init=init, name="conv",
            )(x)
        k, b = _Kernel((4, 4, c, self.features), init, self.use_bias, name="conv")()
        y = conv_transpose4x4s2_fast(x, k)
        return y if b is None else y + b


def batch_norm(train: bool, momentum: float, eps: float, name: str | None = None) -> nn.BatchNorm:
    """BatchNorm over (B, H, W); ``train`` selects batch statistics (and updates running ones)."""
    return nn.BatchNorm(use_running_average=not train, momentum=momentum, epsilon=eps, name=name)
