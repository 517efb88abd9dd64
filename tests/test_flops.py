"""benchmarks/flops.py: matmul / conv FLOPs from the jaxpr, with scan trip counts, against
hand counts and XLA's cost analysis (which agrees where there is no loop)."""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from benchmarks.flops import matmul_flops  # noqa: E402


def _xla_flops(fn, *args) -> float:
    cost = jax.jit(fn).lower(*args).compile().cost_analysis()
    return float((cost[0] if isinstance(cost, list) else cost)["flops"])


def test_matmul_and_batched_matmul_match_hand_counts_and_xla():
    a, b = jnp.ones((64, 128)), jnp.ones((128, 32))
    assert matmul_flops(jnp.matmul, a, b) == 2 * 64 * 128 * 32
    assert _xla_flops(jnp.matmul, a, b) == pytest.approx(2 * 64 * 128 * 32, rel=1e-3)
    x, y = jnp.ones((5, 7, 16)), jnp.ones((5, 16, 9))  # batch 5
    assert matmul_flops(lambda x, y: jnp.einsum("bik,bkj->bij", x, y), x, y) == 2 * 5 * 7 * 16 * 9


def test_scan_bodies_count_once_per_step_and_nest():
    a, b = jnp.ones((32, 64)), jnp.ones((64, 16))
    one = 2 * 32 * 64 * 16

    def f(a, b):
        def inner(c, _):
            return c + (a @ b).sum(), None

        def outer(c, _):
            return jax.lax.scan(inner, c, None, length=3)[0], None

        return jax.lax.scan(outer, 0.0, None, length=7)[0]

    assert matmul_flops(f, a, b) == 21 * one
    assert _xla_flops(f, a, b) < 2 * one  # what the benchmark used to report: the body once
    # jit inside, and a static fori_loop (a scan), count too.
    g = jax.jit(lambda a, b: jax.lax.fori_loop(0, 4, lambda i, c: c + (a @ b).sum(), 0.0))
    assert matmul_flops(g, a, b) == 4 * one


def test_cond_counts_its_costliest_branch_and_while_is_refused():
    a = jnp.ones((16, 16))

    def f(p, a):
        return jax.lax.cond(p, lambda: (a @ a @ a).sum(), lambda: (a @ a).sum())

    assert matmul_flops(f, True, a) == 2 * (2 * 16**3)

    def w(a):
        return jax.lax.while_loop(lambda c: c[1] < 3, lambda c: (c[0] @ a, c[1] + 1), (a, 0))

    with pytest.raises(ValueError, match="while loop"):
        matmul_flops(w, a)


def test_convolutions_forward_and_weight_gradient():
    x, w = jnp.ones((2, 3, 16, 16)), jnp.ones((8, 3, 3, 3))
    conv = lambda x, w: jax.lax.conv_general_dilated(x, w, (1, 1), "SAME").sum()  # noqa: E731
    dense = 2 * (2 * 8 * 16 * 16) * (3 * 3 * 3)  # every output x its 27 taps
    assert matmul_flops(conv, x, w) == dense
    # XLA skips the taps that fall on SAME padding: a little less.
    assert 0.9 * dense < _xla_flops(conv, x, w) < dense
    # Gradient w.r.t. the kernel: the forward plus one conv of the same size.
    assert matmul_flops(jax.grad(conv, argnums=1), x, w) == 2 * dense
    # Depthwise (feature groups): each output sees 1 input channel x 9 taps.
    xd, wd = jnp.ones((2, 8, 16, 16)), jnp.ones((8, 1, 3, 3))

    def dw(x, w):
        return jax.lax.conv_general_dilated(x, w, (1, 1), "SAME", feature_group_count=8).sum()

    assert matmul_flops(dw, xd, wd) == 2 * (2 * 8 * 16 * 16) * 9
    assert matmul_flops(jax.grad(dw, argnums=1), xd, wd) == 2 * 2 * (2 * 8 * 16 * 16) * 9
