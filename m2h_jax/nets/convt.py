"""The 4x4 stride-2 transposed convolution of the U-Net decoders (torch ``ConvTranspose2d(k=4,
s=2, p=1)``), in the two formulations of m2h_jax.nets.layers: ``plain`` (an XLA transposed
convolution) and ``fast``, the sub-pixel form: one ``[M, C] @ [C, O]`` matmul per tap, each on
a contiguous block of the HWIO kernel, summed into the 2x2 output phases and interleaved by one
fused pad-and-sum (no zero-dilated input; on small maps the products that would land on the
cropped border are not computed, on a 1x1 map 12 of the 16 taps). Its backward is written by
hand (custom VJP): per tap on tiny maps, else two matmuls on a tap gather of the output
gradient.

The kernel follows ``nn.ConvTranspose(padding=((2, 2), (2, 2)), transpose_kernel=False)``,
which equals torch's with the torch weight ``W[i, o, ky, kx]`` stored as
``K[3 - ky, 3 - kx, i, o]`` (:func:`torch_convT_to_flax`).
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from m2h_jax.nets.layers import DN_NHWC

# Transposed convs on at most this many input pixels take the per-tap backward; larger ones
# the space-to-depth backward.
TAPS_VJP_MAX_IN_PIXELS = 4
# Transposed convs on at most this many input pixels slice each tap's input rows; larger ones
# multiply the whole input and slice the product.
CROP_MAX_IN_PIXELS = 16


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


def conv_transpose4x4s2_plain(x: chex.Array, k: chex.Array) -> chex.Array:
    return lax.conv_transpose(x, k, (2, 2), ((2, 2), (2, 2)), dimension_numbers=DN_NHWC)


def torch_convT_to_flax(w: np.ndarray) -> np.ndarray:
    """torch ``ConvTranspose2d`` weight ``[in, out, kh, kw]`` -> our HWIO kernel (flipped)."""
    return np.ascontiguousarray(np.transpose(w, (2, 3, 0, 1))[::-1, ::-1])
