"""Significance test and seed statistics for the paper's result tables (pure NumPy).

The paper (Sec. 5, "Evaluation"; Tables 1-2) reports the mean over 1000 test episodes x 3 seeds
and calls Move2Hear's gain "statistically significant according to the Kolmogorov-Smirnov test
with p <= 0.05". :func:`ks_2samp` is our own two-sided two-sample KS test (no SciPy):

* **exact** (default when ``n1 * n2 <= EXACT_MAX_PRODUCT``): the probability that a uniformly
  random monotone lattice path from (0, 0) to (n1, n2) touches the band
  ``|i / n1 - j / n2| >= D`` (the standard path count behind SciPy's ``method="exact"``),
  evaluated as a forward recursion over anti-diagonals on path *probabilities*, so the touching
  mass is summed directly (no ``1 - inside`` cancellation, no binomial overflow).
* **asymp**: Kolmogorov's limiting distribution ``Q_KS(lambda)`` at
  ``lambda = (sqrt(en) + 0.12 + 0.11 / sqrt(en)) * D`` with the effective size
  ``en = n1 n2 / (n1 + n2)`` (Stephens 1970; Numerical Recipes' ``kstwo``). SciPy's
  ``method="asymp"`` instead evaluates the one-sample finite-n distribution at ``round(en)``;
  both approximate the same exact law and agree to a few percent for ``p >= 1e-6``.

Ties: D is the largest ECDF gap evaluated after *all* copies of each pooled value (as SciPy),
so tied values never create spurious gaps. The p-value is the one of the continuous null
(SciPy's convention), which is conservative when ties are present.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

EXACT_MAX_PRODUCT = 10_000  # "auto": exact when n1 * n2 <= this, else asymptotic

KSMethod = Literal["auto", "exact", "asymp"]


@dataclass(frozen=True)
class KSResult:
    """Two-sided two-sample KS result: ``statistic`` D, ``pvalue``, and the ``method`` used."""

    statistic: float
    pvalue: float
    method: str = "exact"


def _clean(x: np.ndarray | list[float], name: str) -> np.ndarray:
    a = np.asarray(x, np.float64).reshape(-1)
    if np.isnan(a).any():
        raise ValueError(f"ks_2samp: {name} contains NaN")
    if a.size == 0:
        raise ValueError(f"ks_2samp: {name} is empty")
    return np.sort(a)


def ks_statistic(a: np.ndarray, b: np.ndarray) -> float:
    """Largest absolute gap between the two empirical CDFs (ties handled, as SciPy)."""
    a, b = _clean(a, "a"), _clean(b, "b")
    pooled = np.concatenate([a, b])
    cdf_a = np.searchsorted(a, pooled, side="right") / a.size
    cdf_b = np.searchsorted(b, pooled, side="right") / b.size
    return float(np.max(np.abs(cdf_a - cdf_b)))


def _exact_pvalue(n1: int, n2: int, d: float) -> tuple[float, float]:
    """(D rounded to the lattice, P(D_{n1,n2} >= D)) under the continuous null."""
    g = math.gcd(n1, n2)
    lcm = (n1 // g) * n2
    h = int(round(d * lcm))  # D = h / lcm exactly; a lattice point (i, j) is outside when
    d = h / lcm  # |i/n1 - j/n2| >= D  <=>  |i*n2 - j*n1| >= h*g (integers, no rounding)
    if h == 0:
        return d, 1.0
    bound = h * g
    out = 0.0
    # prob[i] = P(path reaches (i, k - i) without touching the band) on anti-diagonal k.
    prob = np.array([1.0])
    lo = 0  # smallest i on the current diagonal
    for k in range(1, n1 + n2 + 1):
        new_lo, new_hi = max(0, k - n2), min(k, n1)
        i = np.arange(new_lo, new_hi + 1)
        new = np.zeros(i.size)
        # step in sample 1 from (i-1, k-i): probability (n1-(i-1)) / (remaining steps)
        rem = n1 + n2 - (k - 1)
        src = i - 1 - lo
        ok = (src >= 0) & (src < prob.size)
        new[ok] += prob[src[ok]] * (n1 - (i[ok] - 1)) / rem
        # step in sample 2 from (i, k-1-i): probability (n2-(k-1-i)) / (remaining steps)
        src = i - lo
        ok = (src >= 0) & (src < prob.size)
        new[ok] += prob[src[ok]] * (n2 - (k - 1 - i[ok])) / rem
        outside = np.abs(i * n2 - (k - i) * n1) >= bound
        out += float(new[outside].sum())
        new[outside] = 0.0
        prob, lo = new, new_lo
    return d, min(max(out, 0.0), 1.0)


def kolmogorov_sf(lam: float) -> float:
    """Kolmogorov's limiting survival function Q_KS(lambda) = P(sup |B(t)| > lambda)."""
    if lam <= 0.0:
        return 1.0
    if lam < 1.18:  # theta-function form converges fast for small lambda
        q = math.exp(-(math.pi**2) / (8.0 * lam * lam))
        cdf = math.sqrt(2.0 * math.pi) / lam * sum(q ** ((2 * k - 1) ** 2) for k in range(1, 8))
        return min(max(1.0 - cdf, 0.0), 1.0)
    s = sum((-1) ** (k - 1) * math.exp(-2.0 * k * k * lam * lam) for k in range(1, 101))
    return min(max(2.0 * s, 0.0), 1.0)


def ks_2samp(
    a: np.ndarray | list[float],
    b: np.ndarray | list[float],
    method: KSMethod = "auto",
    exact_max_product: int = EXACT_MAX_PRODUCT,
) -> KSResult:
    """Two-sided two-sample Kolmogorov-Smirnov test (the paper's significance test, Tables 1-2).

    ``method="auto"`` is exact when ``len(a) * len(b) <= exact_max_product``, else asymptotic
    (module docstring). NaNs are rejected; filter invalid episodes before testing.
    """
    a, b = _clean(a, "a"), _clean(b, "b")
    n1, n2 = a.size, b.size
    d = ks_statistic(a, b)
    if method == "auto":
        method = "exact" if n1 * n2 <= exact_max_product else "asymp"
    if method == "exact":
        d, p = _exact_pvalue(n1, n2, d)
        return KSResult(d, p, "exact")
    if method == "asymp":
        en = math.sqrt(n1 * n2 / (n1 + n2))
        return KSResult(d, kolmogorov_sf((en + 0.12 + 0.11 / en) * d), "asymp")
    raise ValueError(f"ks_2samp: unknown method {method!r}")


@dataclass(frozen=True)
class Summary:
    """Mean over all episodes of all seeds, std and s.e.m. of the per-seed means (Tables 1-3)."""

    mean: float
    std: float
    sem: float
    n_seeds: int
    n_episodes: int

    def as_dict(self) -> dict[str, float | int]:
        return {
            "mean": self.mean,
            "std": self.std,
            "sem": self.sem,
            "n_seeds": self.n_seeds,
            "n_episodes": self.n_episodes,
        }


def summarize(values: np.ndarray) -> Summary:
    """Summary of per-episode metric values ``[seeds, episodes]`` (a 1-D array is one seed).

    NaN marks a missing episode (e.g. an invalid one) and is left out. ``mean`` pools every
    finite episode; ``std`` is the sample std (ddof 1; 0 for one seed) of the per-seed means
    across seeds (the paper's 3 seeds), ``sem = std / sqrt(n_seeds)``.
    """
    v = np.asarray(values, np.float64)
    if v.ndim == 1:
        v = v[None]
    if v.ndim != 2:
        raise ValueError(f"summarize: expected [seeds, episodes], got shape {v.shape}")
    finite = np.isfinite(v)
    per_seed_n = finite.sum(1)
    if (per_seed_n == 0).any():
        raise ValueError("summarize: a seed has no finite episode")
    seed_means = np.where(finite, v, 0.0).sum(1) / per_seed_n
    n_seeds = v.shape[0]
    std = float(np.std(seed_means, ddof=1)) if n_seeds > 1 else 0.0
    return Summary(
        mean=float(v[finite].mean()),
        std=std,
        sem=std / math.sqrt(n_seeds),
        n_seeds=int(n_seeds),
        n_episodes=int(finite.sum()),
    )


# --------------------------------------------------------------------------------------------
# Paired comparison on the same episodes (beside the paper's unpaired KS test)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PairedResult:
    """``a - b`` on the same episodes: mean difference with a bootstrap 95 % interval,
    the Wilcoxon signed-rank p-value, the share of episodes where ``a`` is higher, and ``n``
    (the finite pairs used)."""

    mean: float
    ci_low: float
    ci_high: float
    pvalue: float
    share_higher: float
    n: int

    def as_dict(self) -> dict[str, float | int]:
        return dict(mean=self.mean, ci_low=self.ci_low, ci_high=self.ci_high,
                    pvalue=self.pvalue, share_higher=self.share_higher, n=self.n)  # fmt: skip


def wilcoxon_pvalue(d: np.ndarray) -> float:
    """Two-sided Wilcoxon signed-rank test of paired differences ``d`` against zero, normal
    approximation: zero differences dropped (Wilcoxon's rule), mid-ranks for ties with the
    tie-corrected variance, no continuity correction (SciPy's ``method="approx"``)."""
    d = np.asarray(d, np.float64)
    d = d[d != 0]
    n = d.size
    if n == 0:
        return 1.0
    a = np.abs(d)
    order = np.argsort(a, kind="mergesort")
    ranks = np.empty(n)
    sorted_a = a[order]
    # mid-ranks: every tie group gets the mean of the ranks it spans
    _, first, counts = np.unique(sorted_a, return_index=True, return_counts=True)
    mid = first + (counts + 1) / 2.0
    ranks[order] = np.repeat(mid, counts)
    r_plus = ranks[d > 0].sum()
    mean = n * (n + 1) / 4.0
    var = n * (n + 1) * (2 * n + 1) / 24.0 - (counts**3 - counts).sum() / 48.0
    if var <= 0:
        return 1.0
    z = (r_plus - mean) / math.sqrt(var)
    return float(min(1.0, math.erfc(abs(z) / math.sqrt(2.0))))


def paired_test(a: np.ndarray, b: np.ndarray, n_boot: int = 4000, seed: int = 0) -> PairedResult:
    """Paired comparison of per-episode values ``a`` and ``b`` of the same shape (e.g.
    ``[seeds, episodes]`` of two methods on the same episodes); pairs with a NaN are left out.
    The interval resamples the differences with replacement (``n_boot`` times, ``seed``)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.shape != b.shape:
        raise ValueError(f"paired_test: shapes differ ({a.shape} vs {b.shape}); the methods "
                         "must run on the same episodes")  # fmt: skip
    d = (a - b).reshape(-1)
    d = d[np.isfinite(d)]
    if d.size == 0:
        raise ValueError("paired_test: no finite pair")
    rng = np.random.default_rng(seed)
    boot = d[rng.integers(0, d.size, (n_boot, d.size))].mean(1)
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return PairedResult(mean=float(d.mean()), ci_low=float(lo), ci_high=float(hi),
                        pvalue=wilcoxon_pvalue(d), share_higher=float((d > 0).mean()),
                        n=int(d.size))  # fmt: skip


def format_pvalue(p: float) -> str:
    """p-value text: 3 decimals, or 2 significant digits in scientific notation below 1e-3."""
    if not math.isfinite(p):
        return "nan"
    return f"{p:.3f}" if p >= 1e-3 else f"{p:.1e}"


# --------------------------------------------------------------------------------------------
# Navigation metric
# --------------------------------------------------------------------------------------------


def spl_terms(success: np.ndarray, shortest: np.ndarray, path_length: np.ndarray) -> np.ndarray:
    """Per-episode SPL terms ``S_i * l_i / max(p_i, l_i)`` (Anderson et al. 2018; supp. nav
    table). An episode with ``l_i = p_i = 0`` (started on the goal) scores ``S_i``."""
    s = np.asarray(success, np.float64)
    l = np.asarray(shortest, np.float64)
    p = np.asarray(path_length, np.float64)
    if (l < 0).any() or (p < 0).any():
        raise ValueError("spl: negative shortest or path length")
    den = np.maximum(p, l)
    ratio = np.divide(l, den, out=np.ones_like(den), where=den > 0)
    return s * ratio


def spl(success: np.ndarray, shortest: np.ndarray, path_length: np.ndarray) -> float:
    """Success weighted by Path Length: mean of :func:`spl_terms` (supp. navigation table)."""
    return float(np.mean(spl_terms(success, shortest, path_length)))
