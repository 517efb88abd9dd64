"""Convolution primitives in two formulations that compute the same function.

* ``plain``: ``nn.Conv`` / ``nn.ConvTranspose`` (XLA convolutions). Reference semantics.
* ``fast``: the same convolutions as matmuls plus fused sums of shifted slices. XLA:CPU runs
  strided / lhs-dilated convolutions (the transposed conv, and every strided conv's input
  gradient) through a slow generic loop, and its concatenate fusions are slow too, while its
  matmuls reach most of the machine's peak. So every convolution here becomes:

  1. on small outputs (``<= IM2COL_MAX_OUT_PIXELS``) **im2col** straight from the padded input:
     one strided slice per tap that sees real input (taps that only see padding are dropped)
     and one matmul with the HWIO kernel read as ``[taps * C, O]`` (a free reshape: on these
     maps the kernels are large and relayouts cost more than the matmul);
  2. otherwise space-to-depth by the stride (a reshape + transpose), turning a stride-s conv
     into a stride-1 conv over ``ceil(k/s)^2`` taps of ``s*s*C`` channels, then either
     **scatter** (``Z = X @ [K_t1 | K_t2 | ...]``: every input pixel emits all its tap
     contributions with one wide matmul, then ``Y = sum_t shift_t(Z_t)``, a single elementwise
     fusion) or **gather** (concatenate the tap-shifted inputs, one matmul). Scatter wins on
     large maps (no big concatenate), gather on small ones (scatter wastes the border taps);
  3. the 4x4 stride-2 transposed conv (decoder) as one ``[M, C] @ [C, O]`` matmul per tap, each
     on a contiguous block of the HWIO kernel, summed into the 2x2 output phases and
     interleaved by one fused pad-and-sum (sub-pixel convolution: no zero-dilated input; on
     small maps the products that would land on the cropped border are not computed, on a 1x1
     map 12 of the 16 taps). Its backward is written by hand (custom VJP): per tap on tiny
     maps, else two matmuls on a tap gather of the output gradient.

  Other gradients are those of matmuls, pads and slices: all fast on XLA:CPU. BatchNorm in train
  mode with its activation is one op with the closed-form backward (:class:`BatchNormAct`).

This module holds the choice, the initialisers and the convolutions; the transposed conv (3.)
is m2h_jax.nets.convt, the Flax modules that use them m2h_jax.nets.modules.

Kernels are HWIO ``[kh, kw, C_in, C_out]`` in both formulations (one parameter layout). The
transposed conv kernel follows ``nn.ConvTranspose(padding=((2, 2), (2, 2)),
transpose_kernel=False)``, which equals torch ``ConvTranspose2d(k=4, s=2, p=1)`` with the torch
weight ``W[i, o, ky, kx]`` stored as ``K[3 - ky, 3 - kx, i, o]`` (:func:`torch_convT_to_flax`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from typing import Literal

import chex
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from m2h_jax.config.nets import (  # noqa: F401  (re-exported: the gains live with NetConfig)
    HE_GAIN_LEAKY,
    HE_GAIN_RELU,
    ORIG_GAIN_LEAKY,
    ORIG_GAIN_RELU,
    Impl,
    torch_kaiming_gain,
)

# "auto" picks by output size; "smallest" also takes scatter below SCATTER_MIN_OUT_PIXELS where
# its product is smaller than gather's columns (nets.conv_taps; the same function either way).
TapMode = Literal["auto", "smallest", "gather", "scatter", "im2col"]
AUTO_MODES = ("auto", "smallest")
DN_NHWC = ("NHWC", "HWIO", "NHWC")
Initializer = Callable[..., jax.Array]

# Output maps at least this many pixels use the scatter form (measured crossover on XLA:CPU);
# under mode "smallest" smaller ones too where scatter's product is smaller than gather's
# columns (few output channels on many input ones: E_B / E_M's first conv, 7x7 out of a
# 32-channel map, runs 4x faster fwd + bwd on XLA:CPU; docs/throughput.md, the mini preset).
SCATTER_MIN_OUT_PIXELS = 64
# Output maps at most this many pixels use the im2col form (no kernel relayout, dead taps cut).
IM2COL_MAX_OUT_PIXELS = 16
# The scatter conv's backward runs over batch chunks when its gradient matrix would pass this.
D_MAX_BYTES = 1 << 30


# ----------------------------------------------------------------------------- the choice


def choose_impl(impl: Impl) -> Literal["fast", "plain"]:
    """The convolution formulation to run: `impl` itself unless it is ``"auto"``, which picks
    by the backend: ``fast`` on XLA:CPU (where strided and transposed convolutions take a slow
    generic loop and matmuls reach most of the peak: benchmarks/nets.py), ``plain`` elsewhere
    (GPU and TPU run XLA's own convolutions on their conv libraries and units). The one place
    the choice is made; ``nets.impl`` overrides it."""
    if impl != "auto":
        return impl
    return "fast" if jax.default_backend() == "cpu" else "plain"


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
        # Drawn flat, then reshaped: the same numbers bit for bit (the counters are the
        # row-major index either way), but XLA:CPU compiles threefry for some small 4-D shapes
        # 10x slower (3.5 s for [3,3,8,16]), ~20 s of every smoke run's start in all.
        z = jax.random.normal(key, (math.prod(shape),), dtype).reshape(shape)
        # (the barrier keeps a jitted init from fusing the scale into the draw, which moves
        # the last bit: jitted and op-by-op inits agree exactly)
        return std * jax.lax.optimization_barrier(z)

    return init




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
    if mode in AUTO_MODES:
        # gather builds [B*ho*wo, th*tw*C] columns, scatter a [B*H*W, th*tw*O] product
        narrow = mode == "smallest" and h * w * o < ho * wo * c
        mode = "scatter" if ho * wo >= SCATTER_MIN_OUT_PIXELS or narrow else "gather"
    if th == tw == 1:
        return (x[:, :ho, :wo].reshape(-1, c) @ k.reshape(c, o)).reshape(b, ho, wo, o)
    if mode == "gather":
        cols = [x[:, i : i + ho, j : j + wo] for i in range(th) for j in range(tw)]
        return (jnp.concatenate(cols, -1).reshape(-1, th * tw * c) @ k.reshape(-1, o)).reshape(
            b, ho, wo, o
        )
    return _scatter_conv(x, k, ho, wo)


def _scatter_forward(x: chex.Array, k: chex.Array, ho: int, wo: int) -> chex.Array:
    """Scatter form: one wide matmul on the unshifted input, then a fused shifted sum."""
    b, h, w, c = x.shape
    th, tw, _, o = k.shape
    kk = k.transpose(2, 0, 1, 3).reshape(c, th * tw * o)
    z = (x.reshape(-1, c) @ kk).reshape(b, h, w, th, tw, o)
    out = z[:, 0:ho, 0:wo, 0, 0]
    for i in range(th):
        for j in range(tw):
            if i or j:
                out = out + z[:, i : i + ho, j : j + wo, i, j]
    return out


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3))
def _scatter_conv(x: chex.Array, k: chex.Array, ho: int, wo: int) -> chex.Array:
    return _scatter_forward(x, k, ho, wo)


def _scatter_conv_fwd(x: chex.Array, k: chex.Array, ho: int, wo: int) -> tuple:
    return _scatter_forward(x, k, ho, wo), (x, k)


def _scatter_conv_bwd(ho: int, wo: int, res: tuple, dy: chex.Array) -> tuple:
    """The adjoint below, over batch chunks (a scan, ``dk`` summed) when its gradient matrix
    ``d`` would pass ``D_MAX_BYTES``: the paper preset's refiner update (8064 examples) would
    otherwise hold 10.7 GB for ``d`` and as much again in the slices it is built from."""
    x, k = res
    b, h, w, c = x.shape
    th, tw, _, o = k.shape
    n = _batch_chunks(b, h * w * th * tw * o * dy.dtype.itemsize)
    if n == 1:
        return _scatter_bwd_block(ho, wo, x, k, dy)

    def body(dk: chex.Array, xd: tuple) -> tuple:
        dx_i, dk_i = _scatter_bwd_block(ho, wo, xd[0], k, xd[1])
        return dk + dk_i, dx_i

    parts = (x.reshape(n, b // n, h, w, c), dy.reshape(n, b // n, *dy.shape[1:]))
    dk, dx = lax.scan(body, jnp.zeros_like(k), parts)
    return dx.reshape(x.shape), dk


def _batch_chunks(b: int, bytes_per_example: int) -> int:
    """The fewest batch chunks (a divisor of ``b``) that keep each under ``D_MAX_BYTES``."""
    n = 1
    while b * bytes_per_example > D_MAX_BYTES * n and n < b:
        n += 1
        while b % n:
            n += 1
    return n


def _scatter_bwd_block(ho: int, wo: int, x: chex.Array, k: chex.Array, dy: chex.Array) -> tuple:
    """Gather-form adjoint: every input pixel's column of the output gradients it fed, one
    tap-shifted slice of the padded ``dy`` per tap, side by side (``d [M_in, taps * O]``);
    then ``dx = d @ k^T`` and ``dk = x^T @ d``, two matmuls sharing one operand. The same sums
    in the same order as jax's own transpose of the forward (bit-identical on XLA:CPU), but
    without its slow pad-and-add fusion that built ``d`` from nine padded copies (on f_R's
    32x32 maps it took three quarters of the refiner update)."""
    b, h, w, c = x.shape
    th, tw, _, o = k.shape
    dyp = jnp.pad(dy, ((0, 0), (th - 1, h - ho), (tw - 1, w - wo), (0, 0)))
    taps = [(i, j) for i in range(th) for j in range(tw)]
    cols = [dyp[:, th - 1 - i : th - 1 - i + h, tw - 1 - j : tw - 1 - j + w] for i, j in taps]
    d = jnp.concatenate(cols, -1).reshape(-1, th * tw * o)
    dx = (d @ k.transpose(0, 1, 3, 2).reshape(th * tw * o, c)).reshape(b, h, w, c)
    dk = (x.reshape(-1, c).T @ d).reshape(c, th, tw, o).transpose(1, 2, 0, 3)
    return dx, dk


_scatter_conv.defvjp(_scatter_conv_fwd, _scatter_conv_bwd)


def _conv_im2col(x: chex.Array, k: chex.Array, s: int, p: int) -> chex.Array:
    """Gather form straight from the padded input: one strided slice per tap that sees a real
    input pixel for some output (taps that only ever see padding are dropped: on a 2x2 map the
    4x4 stride-2 conv keeps its central 2x2 taps), then one matmul with the HWIO kernel read as
    ``[taps * C, O]``, a free reshape: no kernel relayout, which dominates on small maps with
    large kernels."""
    b, h, w, c = x.shape
    kh, kw, _, o = k.shape
    ho = (h + 2 * p - kh) // s + 1
    wo = (w + 2 * p - kw) // s + 1

    def live(n: int, n_out: int, taps: int) -> tuple[int, int]:
        ks = [t for t in range(taps) if any(0 <= s * i - p + t < n for i in range(n_out))]
        return ks[0], ks[-1] + 1  # a contiguous range (the input is contiguous)

    y0, y1 = live(h, ho, kh)
    x0, x1 = live(w, wo, kw)
    xp = jnp.pad(x, ((0, 0), (p, max(0, s * ho + kh - h - p)), (p, max(0, s * wo + kw - w - p)),
                     (0, 0)))
    cols = [lax.slice(xp, (0, ky, kx, 0), (b, ky + s * (ho - 1) + 1, kx + s * (wo - 1) + 1, c),
                      (1, s, s, 1)) for ky in range(y0, y1) for kx in range(x0, x1)]
    kk = k if (y1 - y0, x1 - x0) == (kh, kw) else k[y0:y1, x0:x1]
    a = cols[0] if len(cols) == 1 else jnp.concatenate(cols, -1)
    return (a.reshape(-1, len(cols) * c) @ kk.reshape(-1, o)).reshape(b, ho, wo, o)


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
    if mode == "im2col" or (mode in AUTO_MODES and ho * wo <= IM2COL_MAX_OUT_PIXELS):
        return _conv_im2col(x, k, s, padding)
    hp = -(-(h + 2 * padding) // s) * s  # round the padded size up to a multiple of s
    wp = -(-(w + 2 * padding) // s) * s
    xp = jnp.pad(x, ((0, 0), (padding, hp - h - padding), (padding, wp - w - padding), (0, 0)))
    if s > 1:
        xp, k = space_to_depth(xp, s), _s2d_kernel(k, s)
    return _taps_conv(xp, k, ho, wo, mode)


def conv2d_plain(x: chex.Array, k: chex.Array, stride: int = 1, padding: int = 0) -> chex.Array:
    return lax.conv_general_dilated(
        x, k, (stride, stride), ((padding, padding), (padding, padding)), dimension_numbers=DN_NHWC
    )


def torch_conv_to_flax(w: np.ndarray) -> np.ndarray:
    """torch ``Conv2d`` weight ``[out, in, kh, kw]`` -> HWIO kernel."""
    return np.ascontiguousarray(np.transpose(w, (2, 3, 1, 0)))
