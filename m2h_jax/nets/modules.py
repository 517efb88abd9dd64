"""The Flax modules the networks are built of: the convolution and the 4x4 stride-2 transposed
convolution (``plain`` or ``fast``, m2h_jax.nets.layers and m2h_jax.nets.convt; one parameter
tree runs either way), and BatchNorm with its activation, fused in train mode into one op with
a closed-form backward (:class:`BatchNormAct`)."""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
from jax import lax

from m2h_jax.nets.convt import conv_transpose4x4s2_fast
from m2h_jax.nets.layers import (
    ORIG_GAIN_RELU,
    Impl,
    Initializer,
    TapMode,
    choose_impl,
    conv2d_fast,
    kaiming_normal,
)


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
