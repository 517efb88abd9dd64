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
import flax.linen as nn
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
_DN = ("NHWC", "HWIO", "NHWC")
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
# Transposed convs on at most this many input pixels take the per-tap backward; larger ones
# the space-to-depth backward.
TAPS_VJP_MAX_IN_PIXELS = 4
# Transposed convs on at most this many input pixels slice each tap's input rows; larger ones
# multiply the whole input and slice the product.
CROP_MAX_IN_PIXELS = 16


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


def _convT_taps(h: int, w: int) -> list[tuple[int, int, int, int, int, int, int, int]]:
    """Taps of the 4x4 stride-2 transposed conv on an ``h x w`` map that reach the output.

    With the stored (unflipped) kernel, input row ``i`` feeds output row ``2i + 2 - ky``: output
    phase ``ky % 2``, phase row ``m = i + s`` with ``s = 1 - (ky + ky % 2) / 2`` (1, 0, 0, -1).
    Per tap: ``(ky, kx, sy, sx, iy0, iy1, ix0, ix1)`` with the input rows ``[iy0, iy1)`` and
    columns ``[ix0, ix1)`` that land inside the output (the rest would be cropped: not computed).
    """

    def rng(t: int, n: int) -> tuple[int, int, int]:
        sh = 1 - (t + t % 2) // 2
        return sh, max(0, -sh), n - max(0, sh)

    out = []
    for ky in range(4):
        sy, iy0, iy1 = rng(ky, h)
        for kx in range(4):
            sx, ix0, ix1 = rng(kx, w)
            if iy1 > iy0 and ix1 > ix0:
                out.append((ky, kx, sy, sx, iy0, iy1, ix0, ix1))
    return out


def _convT_forward(x: chex.Array, k: chex.Array) -> chex.Array:
    """Forward of :func:`conv_transpose4x4s2_fast`: one ``[M, C] @ [C, O]`` matmul per tap on
    the input rows it uses, each read straight from the HWIO kernel (a contiguous ``[C, O]``
    block: no kernel relayout, which dominates on the small maps where kernels are large), and
    one fused sum that shifts each tap's product into its output phase and interleaves the
    phases (XLA:CPU concatenates slowly)."""
    b, h, w, c = x.shape
    o = k.shape[-1]
    out = None
    crop = h * w <= CROP_MAX_IN_PIXELS
    for ky, kx, sy, sx, iy0, iy1, ix0, ix1 in _convT_taps(h, w):
        if crop:  # slice the input (small maps: saves the border's multiplies)
            xc = x if (iy1 - iy0, ix1 - ix0) == (h, w) else x[:, iy0:iy1, ix0:ix1]
            z = xc.reshape(-1, c) @ k[ky, kx]
        else:  # slice the product (large maps: no input copy)
            z = (x.reshape(-1, c) @ k[ky, kx]).reshape(b, h, w, o)[:, iy0:iy1, ix0:ix1]
        z = z.reshape(b, iy1 - iy0, 1, ix1 - ix0, 1, o)
        py, px = ky % 2, kx % 2
        z = jnp.pad(z, ((0, 0), (iy0 + sy, h - iy1 - sy), (py, 1 - py),
                        (ix0 + sx, w - ix1 - sx), (px, 1 - px), (0, 0)))
        out = z if out is None else out + z
    return out.reshape(b, 2 * h, 2 * w, o)


@jax.custom_vjp
def _convT_small(x: chex.Array, k: chex.Array) -> chex.Array:
    return _convT_forward(x, k)


def _convT_small_fwd(x: chex.Array, k: chex.Array) -> tuple[chex.Array, tuple]:
    return _convT_forward(x, k), (x, k)


def _convT_small_bwd(res: tuple[chex.Array, chex.Array], dy: chex.Array) -> tuple:
    """Per-tap adjoint (small maps): ``dk[t] = x_t^T dy_t`` and ``dx += dy_t k[t]^T`` with
    ``dy_t`` the output rows tap ``t`` wrote; ``dk`` is assembled from contiguous blocks."""
    x, k = res
    b, h, w, c = x.shape
    o = k.shape[-1]
    dyr = dy.reshape(b, h, 2, w, 2, o)
    dx = None
    zero = jnp.zeros((c, o), k.dtype)
    dk = [[zero] * 4 for _ in range(4)]
    for ky, kx, sy, sx, iy0, iy1, ix0, ix1 in _convT_taps(h, w):
        dz = dyr[:, iy0 + sy : iy1 + sy, ky % 2, ix0 + sx : ix1 + sx, kx % 2].reshape(-1, o)
        xc = x[:, iy0:iy1, ix0:ix1].reshape(-1, c)
        dk[ky][kx] = xc.T @ dz
        t = (dz @ k[ky, kx].T).reshape(b, iy1 - iy0, ix1 - ix0, c)
        t = jnp.pad(t, ((0, 0), (iy0, h - iy1), (ix0, w - ix1), (0, 0)))
        dx = t if dx is None else dx + t
    return dx, jnp.stack([jnp.stack(r) for r in dk])


_convT_small.defvjp(_convT_small_fwd, _convT_small_bwd)


@jax.custom_vjp
def _convT_large(x: chex.Array, k: chex.Array) -> chex.Array:
    return _convT_forward(x, k)


def _convT_large_fwd(x: chex.Array, k: chex.Array) -> tuple[chex.Array, tuple]:
    return _convT_forward(x, k), (x, k)


def _convT_large_bwd(res: tuple[chex.Array, chex.Array], dy: chex.Array) -> tuple:
    """Gather-form adjoint (larger maps): the output rows every input pixel fed, one tap-shifted
    slice of dy's phases per tap, side by side (``cols [M, 16 O]``); then
    ``dx = cols @ k^T`` and ``dk = x^T @ cols``, two matmuls sharing one operand."""
    x, k = res
    b, h, w, c = x.shape
    o = k.shape[-1]
    dyp = jnp.pad(dy.reshape(b, h, 2, w, 2, o), ((0, 0), (1, 1), (0, 0), (1, 1), (0, 0), (0, 0)))
    cols = []
    for ky in range(4):
        sy = 1 - (ky + ky % 2) // 2
        for kx in range(4):
            sx = 1 - (kx + kx % 2) // 2
            cols.append(dyp[:, 1 + sy : 1 + sy + h, ky % 2, 1 + sx : 1 + sx + w, kx % 2])
    cols = jnp.concatenate(cols, -1).reshape(-1, 16 * o)
    dx = (cols @ k.transpose(0, 1, 3, 2).reshape(16 * o, c)).reshape(b, h, w, c)
    dk = (x.reshape(-1, c).T @ cols).reshape(c, 4, 4, o).transpose(1, 2, 0, 3)
    return dx, dk


_convT_large.defvjp(_convT_large_fwd, _convT_large_bwd)


def conv_transpose4x4s2_fast(x: chex.Array, k: chex.Array) -> chex.Array:
    """``nn.ConvTranspose(k, (4, 4), (2, 2), ((2, 2), (2, 2)))``: ``[B,H,W,C] -> [B,2H,2W,O]``.

    Sub-pixel form: each of the 4 output phases sums 4 taps' stride-1 products of the input,
    interleaved by a fused pad-and-sum (:func:`_convT_forward`); products that only fall on the
    cropped border are not computed (on a 1x1 map 12 of the 16 taps). The backward is written
    by hand (custom VJP): per tap on small maps, else two matmuls on a gather of dy.
    """
    chex.assert_rank([x, k], 4)
    chex.assert_equal(k.shape[:2], (4, 4))
    if x.shape[1] * x.shape[2] <= TAPS_VJP_MAX_IN_PIXELS:
        return _convT_small(x, k)
    return _convT_large(x, k)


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
    impl: Impl = "auto"
    mode: TapMode = "auto"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        chex.assert_rank(x, 4)
        c = x.shape[-1]
        init = kaiming_normal(self.gain)
        ks = self.kernel_size
        if choose_impl(self.impl) == "plain":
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
    impl: Impl = "auto"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        chex.assert_rank(x, 4)
        c = x.shape[-1]
        init = kaiming_normal(self.gain, transposed=True)
        if choose_impl(self.impl) == "plain":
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


def _act(z: chex.Array, slope: float) -> chex.Array:
    return nn.relu(z) if slope == 0.0 else nn.leaky_relu(z, slope)


def _act_mask(z: chex.Array, slope: float) -> chex.Array:
    """The activation's derivative as jax defines it (relu: 0 at 0; leaky_relu: 1 at 0)."""
    if slope == 0.0:
        return (z > 0).astype(z.dtype)
    return jnp.where(z >= 0, 1.0, slope).astype(z.dtype)


@functools.partial(jax.custom_vjp, nondiff_argnums=(3, 4))
def _bn_act_train(x: chex.Array, scale: chex.Array, bias: chex.Array, eps: float, slope: float
                  ) -> tuple[chex.Array, chex.Array, chex.Array]:
    return _bn_act_train_fwd(x, scale, bias, eps, slope)[0]


def _bn_act_train_fwd(x: chex.Array, scale: chex.Array, bias: chex.Array, eps: float,
                      slope: float) -> tuple[tuple, tuple]:
    axes = tuple(range(x.ndim - 1))
    mean = jnp.mean(x, axes)  # flax's fast variance: E[x^2] - E[x]^2, clipped at 0
    var = jnp.maximum(0.0, jnp.mean(jnp.square(x), axes) - jnp.square(mean))
    mul = lax.rsqrt(var + eps) * scale
    y = _act((x - mean) * mul + bias, slope)
    return (y, mean, var), (x, scale, bias, mean, var)


def _bn_act_train_bwd(eps: float, slope: float, res: tuple, cts: tuple) -> tuple:
    """Closed-form BN backward, fused with the activation's:
    ``g = dy * act'(z)``, ``dbias = sum g``, ``dscale = sum g x_hat``,
    ``dx = (scale / sigma) (g - mean(g) - x_hat mean(g x_hat))`` (+ the statistics' own
    cotangents, zero unless something differentiates the running-average update)."""
    x, scale, bias, mean, var = res
    dy, dmean, dvar = cts
    axes = tuple(range(x.ndim - 1))
    n = math.prod(x.shape[:-1])
    rstd = lax.rsqrt(var + eps)
    xc = x - mean
    g = dy * _act_mask(xc * (rstd * scale) + bias, slope)
    dbias = jnp.sum(g, axes)
    dscale = jnp.sum(g * xc, axes) * rstd
    dx = (scale * rstd) * (g - dbias / n - xc * (rstd * dscale / n))
    dx = dx + (dmean / n + (2.0 / n) * dvar * xc)
    return dx, dscale, dbias


_bn_act_train.defvjp(_bn_act_train_fwd, _bn_act_train_bwd)


class BatchNormAct(nn.Module):
    """``act(nn.BatchNorm(...)(x))`` with act ReLU (``slope=0``) or LeakyReLU(slope), as one
    fused op with a closed-form backward: the same function, the same variables (``scale``,
    ``bias``; ``batch_stats`` ``mean``, ``var``) and the same running-statistics update as
    flax's, so one checkpoint runs either way (:func:`batch_norm_act` picks by ``impl``)."""

    train: bool
    momentum: float
    eps: float
    slope: float = 0.0

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        c = x.shape[-1]
        ra_mean = self.variable("batch_stats", "mean", lambda s: jnp.zeros(s, jnp.float32), (c,))
        ra_var = self.variable("batch_stats", "var", lambda s: jnp.ones(s, jnp.float32), (c,))
        scale = self.param("scale", nn.initializers.ones, (c,))
        bias = self.param("bias", nn.initializers.zeros, (c,))
        if not self.train:
            mul = lax.rsqrt(ra_var.value + self.eps) * scale
            return _act((x - ra_mean.value) * mul + bias, self.slope)
        y, mean, var = _bn_act_train(x, scale, bias, self.eps, self.slope)
        if not self.is_initializing():
            m = self.momentum
            ra_mean.value = m * ra_mean.value + (1 - m) * mean
            ra_var.value = m * ra_var.value + (1 - m) * var
        return y


def batch_norm_act(
    train: bool, momentum: float, eps: float, slope: float, impl: Impl, name: str
) -> Callable[[jax.Array], jax.Array]:
    """``act(BatchNorm(x))`` (ReLU for ``slope=0``, else LeakyReLU): flax's BatchNorm and
    activation for ``impl="plain"``, the fused :class:`BatchNormAct` for ``"fast"``; both keep
    their variables under ``name``."""
    if choose_impl(impl) == "plain":
        bn = batch_norm(train, momentum, eps, name=name)
        return lambda x: _act(bn(x), slope)
    return BatchNormAct(train, momentum, eps, slope, name=name)
