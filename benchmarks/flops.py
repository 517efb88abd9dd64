"""Matmul and convolution FLOPs of a JAX function, counted from its jaxpr with loop trip counts.

XLA's `compiled.cost_analysis()` counts the body of a while loop once, whatever its trip
count, so for a training chunk (scans over cycles, updates, rollout steps, PPO epochs and the
GRU's time steps) it undercounts by orders of magnitude. Here every `scan` body is counted
`length` times, a `cond` by its costliest branch, and only `dot_general` and
`conv_general_dilated` count: the work a matmul peak measures.

    from benchmarks.flops import matmul_flops
    matmul_flops(fn, *args)   # traces fn(*args); nothing is compiled or run
"""

from __future__ import annotations

import math

import jax
from jax.extend import core as jcore


def _dot_flops(eqn) -> float:
    lhs, rhs = (v.aval.shape for v in eqn.invars)
    (lc, rc), (lb, _) = eqn.params["dimension_numbers"]
    k = math.prod(lhs[i] for i in lc)
    batch = math.prod(lhs[i] for i in lb)
    n = math.prod(rhs) // max(k * batch, 1)  # rhs's free (output) size
    return 2.0 * math.prod(lhs) * n


def _conv_flops(eqn) -> float:
    rhs = eqn.invars[1].aval.shape
    out = eqn.outvars[0].aval.shape
    dn = eqn.params["dimension_numbers"]
    out_features = rhs[dn.rhs_spec[0]]
    # Each output element is a dot over the kernel's input features and taps.
    macs_per_out = math.prod(rhs) // out_features
    return 2.0 * math.prod(out) * macs_per_out


def _jaxprs(params: dict):
    for v in params.values():
        for x in v if isinstance(v, tuple | list) else (v,):
            if isinstance(x, jcore.ClosedJaxpr):
                yield x.jaxpr
            elif isinstance(x, jcore.Jaxpr):
                yield x


def jaxpr_flops(jaxpr) -> float:
    total = 0.0
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        if name == "dot_general":
            total += _dot_flops(eqn)
        elif name == "conv_general_dilated":
            total += _conv_flops(eqn)
        elif name == "scan":
            total += eqn.params["length"] * jaxpr_flops(eqn.params["jaxpr"].jaxpr)
        elif name == "cond":
            total += max(jaxpr_flops(b.jaxpr) for b in eqn.params["branches"])
        elif name == "while":
            inner = jaxpr_flops(eqn.params["body_jaxpr"].jaxpr)
            if inner:
                raise ValueError("matmul_flops: a while loop with matmuls inside has no static "
                                 "trip count (use lax.scan or a static fori_loop)")  # fmt: skip
        else:  # pjit, custom_jvp / custom_vjp calls, remat: their inner jaxprs, once each
            total += sum(jaxpr_flops(j) for j in _jaxprs(eqn.params))
    return total


def matmul_flops(fn, *args) -> float:
    """FLOPs of every matmul and convolution `fn(*args)` runs (2 per multiply-add)."""
    return jaxpr_flops(jax.make_jaxpr(fn)(*args).jaxpr)
