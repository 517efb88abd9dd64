"""Random walks as the unit of evidence for the probes of `cue_probe`: which record follows
which (`walk_fields`, `predecessors`) and intervals that resample whole walks
(`bootstrap_over_walks`).

Consecutive steps of one walk hear nearly the same thing from nearly the same pose, so the
steps are not independent samples: a binomial interval over 6,400 steps of 64 walks is far too
narrow. Resampling whole walks with replacement (a cluster bootstrap) keeps each walk's
correlation inside every resample. The probe's weights are fitted once on train walks and held
fixed: the interval is the val sampling's alone.
"""

from __future__ import annotations

import chex
import jax.numpy as jnp
import numpy as np

from m2h_jax.env.types import EnvState

RESAMPLES = 2000
SEED = 0  # the resamples are fixed, so a rerun on the same records gives the same bounds
# Fewest walks whose bounds are trusted: with few clusters, intervals that resample clusters
# come out too narrow (Cameron, Gelbach & Miller 2008; one walk gives zero width); 20 is under
# a third of the 64 walks calibrate and cue_probe collect by default.
MIN_WALKS = 20
INTERVAL = "bootstrap over walks"


def walk_fields(state: EnvState, action: chex.Array) -> dict[str, chex.Array]:
    """Per env [N], beside a step's observation: `walk` (the env index: core.step never resets,
    so one env's steps within a collector's scan are one episode, however long), `t` (the
    episode's step) and `action` (the one taken after this observation, towards the next)."""
    n = state.t.shape[0]
    chex.assert_shape(action, (n,))
    return {"walk": jnp.arange(n, dtype=jnp.int32), "t": state.t.astype(jnp.int32),
            "action": action.astype(jnp.int32)}  # fmt: skip


def predecessors(walk: np.ndarray, t: np.ndarray) -> np.ndarray:
    """For each record [M], the row of the same walk's step t - 1, or -1 where there is none
    (the walk's first step). Rows may come in any order; a (walk, t) pair twice is refused."""
    chex.assert_rank([walk, t], 1)
    chex.assert_equal_shape([walk, t])
    order = np.lexsort((t, walk))
    w, s = walk[order], t[order]
    same = w[1:] == w[:-1]
    if np.any(same & (s[1:] == s[:-1])):
        raise ValueError("predecessors: a (walk, t) pair occurs twice")
    follows = same & (s[1:] == s[:-1] + 1)
    prev = np.full(len(walk), -1, np.int64)
    prev[order[1:][follows]] = order[:-1][follows]
    return prev


def walk_totals(correct: np.ndarray, label: np.ndarray, walk: np.ndarray,
                n_classes: int) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Per distinct walk: correct predictions [W] and steps per label class [W, n_classes]."""
    chex.assert_rank([correct, label, walk], 1)
    chex.assert_equal_shape([correct, label, walk])
    _, w = np.unique(walk, return_inverse=True)
    hits = np.bincount(w, weights=correct.astype(float))
    counts = np.zeros((len(hits), n_classes))
    np.add.at(counts, (w, label), 1.0)
    return hits, counts


def resampled_rates(hits: np.ndarray, counts: np.ndarray,
                    draws: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Accuracy [B] and majority-class rate [B] of resamples that hold walk w draws[b, w] times
    (both step-weighted, and both from the same resample)."""
    chex.assert_rank(draws, 2)
    chex.assert_equal(draws.shape[1], len(hits))
    steps = draws @ counts.sum(1)
    return draws @ hits / steps, (draws @ counts).max(1) / steps


def bootstrap_over_walks(correct: np.ndarray, label: np.ndarray, walk: np.ndarray,
                         n_classes: int, resamples: int = RESAMPLES,
                         seed: int = SEED) -> dict:  # fmt: skip
    """Accuracy and `chance` (majority-class rate) of steps [M] and 95 % percentile intervals,
    over `resamples` resamples of the walks with replacement, of the accuracy (`lower_95`,
    `upper_95`) and of accuracy - chance (`margin_lower_95`, `margin_upper_95`)."""
    if len(correct) == 0:
        raise ValueError("bootstrap_over_walks: no steps")
    hits, counts = walk_totals(correct, label, walk, n_classes)
    n = len(hits)
    pick = np.random.default_rng(seed).integers(0, n, (resamples, n))
    offset = (pick + n * np.arange(resamples)[:, None]).ravel()
    draws = np.bincount(offset, minlength=resamples * n).reshape(resamples, n).astype(float)
    acc, chance = resampled_rates(hits, counts, draws)
    point_acc, point_chance = resampled_rates(hits, counts, np.ones((1, n)))
    lo, hi = np.quantile(acc, [0.025, 0.975])
    mlo, mhi = np.quantile(acc - chance, [0.025, 0.975])
    return {"walks": n, "accuracy": float(point_acc[0]), "chance": float(point_chance[0]),
            "lower_95": float(lo), "upper_95": float(hi), "margin_lower_95": float(mlo),
            "margin_upper_95": float(mhi)}  # fmt: skip
