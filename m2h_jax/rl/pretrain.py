"""Passive pretraining of the separators f_B and f_M (paper §3.3 and supplement), pure JAX.

Data is generated inside jit from the env's sampler: random scene, agent pose, k sources and
clips, target (EnvParams(task="passive")), with `near_fraction` of each batch placed on the
target's node instead (the near-target start, :func:`pretrain_batch`); the ground truth is
the target's binaural magnitude B^G and its monaural magnitude M^G. Losses (paper):

    L_B = || B~ - B^G ||_1,   B~ = f_B(log1p|B_mix|, G^y) * |B_mix|
    L_M = || M~ - M^G ||_1,   M~ = f_M(B~)

(mean absolute error over bins, as the original's `L1Loss`), trained jointly with Adam
(lr 5e-4, eps 1e-5, **orig**), batch 64. One jitted *chunk* runs several updates in a
`lax.scan`; the driver loop around chunks (logging, checkpoints) lives in `m2h_jax.train`.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import chex
import jax
import jax.numpy as jnp
import optax
from flax import struct

from m2h_jax import dsp
from m2h_jax.constants import TARGET_RMS
from m2h_jax.env import core
from m2h_jax.env.types import Banks, EnvParams
from m2h_jax.nets import BinauralSeparator, MonauralPredictor, NetConfig, apply_mask


@struct.dataclass
class SeparatorState:
    """Parameters, BatchNorm statistics and optimizer state of f_B and f_M."""

    params: Any  # {"f_B": ..., "f_M": ...}
    batch_stats: Any
    opt_state: Any
    step: Any  # [] int32 updates done


@struct.dataclass
class PassiveBatch:
    mix_log1p: Any  # [B, 512, 32, 2] observation
    target_class: Any  # [B]
    target_bin_mag: Any  # [B, 512, 32, 2] B^G
    target_mono_mag: Any  # [B, 512, 32] M^G
    target_mono_phase: Any  # [B, 512, 32]
    mix_bin_mag: Any  # [B, 512, 32, 2] |B_mix| (for the mixture baseline)


def make_optimizer(lr: float, eps: float) -> optax.GradientTransformation:
    return optax.adam(lr, eps=eps)


@partial(jax.jit, static_argnums=1)
def _init_separator_variables(key: chex.PRNGKey, cfg: NetConfig) -> tuple[dict, dict]:
    # Jitted: op by op, flax's init compiles each of its hundreds of small ops on its own
    # (~20 s of a smoke run's start); the numbers are the same bit for bit (nets.layers).
    kb, km = jax.random.split(key)
    mix = jnp.zeros((1, dsp.N_BINS, dsp.N_FRAMES, 2))
    vb = BinauralSeparator(cfg).init(kb, mix, jnp.zeros((1,), jnp.int32), train=False)
    vm = MonauralPredictor(cfg).init(km, mix, train=False)
    params = {"f_B": vb["params"], "f_M": vm["params"]}
    stats = {"f_B": vb["batch_stats"], "f_M": vm["batch_stats"]}
    return params, stats


def init_separators(
    key: chex.PRNGKey, cfg: NetConfig, opt: optax.GradientTransformation
) -> SeparatorState:
    params, stats = _init_separator_variables(key, cfg)
    return SeparatorState(
        params=params, batch_stats=stats, opt_state=opt.init(params), step=jnp.int32(0)
    )


def separate(
    cfg: NetConfig, params, batch_stats, mix_log1p, target_class, train: bool,
    detach: bool = False,
) -> tuple[chex.Array, chex.Array, Any]:
    """f_B then f_M: (B~ [B,512,32,2], M~ [B,512,32], new batch stats).

    `detach`: f_M sees B~ through a stop-gradient, so L_M trains f_M alone and f_B learns
    from L_B only (**orig** pretraining: ``convert_bin2mono(pred_binSepMasks.detach(), ...)``).
    """
    fb, fm = BinauralSeparator(cfg), MonauralPredictor(cfg)
    if train:
        mask, sb = fb.apply(
            {"params": params["f_B"], "batch_stats": batch_stats["f_B"]},
            mix_log1p,
            target_class,
            train=True,
            mutable=["batch_stats"],
        )
        bin_sep = apply_mask(mask, mix_log1p)
        mono, sm = fm.apply(
            {"params": params["f_M"], "batch_stats": batch_stats["f_M"]},
            jax.lax.stop_gradient(bin_sep) if detach else bin_sep,
            train=True,
            mutable=["batch_stats"],
        )
        return bin_sep, mono, {"f_B": sb["batch_stats"], "f_M": sm["batch_stats"]}
    mask = fb.apply(
        {"params": params["f_B"], "batch_stats": batch_stats["f_B"]},
        mix_log1p,
        target_class,
        train=False,
    )
    bin_sep = apply_mask(mask, mix_log1p)
    mono = fm.apply(
        {"params": params["f_M"], "batch_stats": batch_stats["f_M"]}, bin_sep, train=False
    )
    return bin_sep, mono, batch_stats


def passive_batch(
    key: chex.PRNGKey, env_params: EnvParams, banks: Banks, batch: int
) -> PassiveBatch:
    """`batch` independent passive samples from the env's sampler (inside jit)."""
    keys = jax.random.split(key, batch)
    obs, _, info = jax.vmap(core.reset_with_info, in_axes=(0, None, None))(keys, env_params, banks)
    return PassiveBatch(
        mix_log1p=obs.mix_mag,
        target_class=obs.target_class,
        target_bin_mag=info["target_bin_mag"],
        target_mono_mag=info["target_mono_mag"],
        target_mono_phase=info["target_mono_phase"],
        mix_bin_mag=info["mix_bin_mag"],
    )


def near_placements(env_params: EnvParams, near_radius: float = 0.0) -> EnvParams:
    """Where the near share of a pretraining batch stands: on the target's node (radius 0, the
    near-target start) or at any node within `near_radius` m geodesic of the target, the
    target's node included -- the far task's start rule measured from the target alone."""
    if near_radius <= 0.0:
        return env_params.replace(task="near")
    return env_params.replace(task="far", far_start_from="target",
                              far_start_range=(0.0, float(near_radius)))  # fmt: skip


def pretrain_batch(
    key: chex.PRNGKey, env_params: EnvParams, banks: Banks, batch: int, near_fraction: float = 0.0,
    near_radius: float = 0.0,
) -> PassiveBatch:
    """`batch` pretraining samples: round(near_fraction * batch) of them near the target
    (:func:`near_placements`: on its node, the near-target start where the target is loudest,
    or within `near_radius` of it), the rest placed anywhere (`env_params`, task "passive";
    paper supp.). `batch`, `near_fraction` and `near_radius` are static (they fix the split)."""
    n_near = int(round(near_fraction * batch))
    if n_near == 0:
        return passive_batch(key, env_params, banks, batch)
    near = near_placements(env_params, near_radius)
    if n_near == batch:
        return passive_batch(key, near, banks, batch)
    k_near, k_rest = jax.random.split(key)
    return jax.tree.map(
        lambda a, b: jnp.concatenate([a, b]),
        passive_batch(k_near, near, banks, n_near),
        passive_batch(k_rest, env_params, banks, batch - n_near),
    )


def losses(
    cfg: NetConfig, params, batch_stats, b: PassiveBatch, train: bool, detach: bool = False
):
    """L_B + L_M (paper Eqs. 1-2, L1 on magnitudes) and (L_B, L_M, batch stats, M~)."""
    bin_sep, mono, stats = separate(
        cfg, params, batch_stats, b.mix_log1p, b.target_class, train, detach
    )
    l_b = jnp.mean(jnp.abs(bin_sep - b.target_bin_mag))
    l_m = jnp.mean(jnp.abs(mono - b.target_mono_mag))
    return l_b + l_m, (l_b, l_m, stats, mono)


def update(
    cfg: NetConfig,
    opt: optax.GradientTransformation,
    state: SeparatorState,
    b: PassiveBatch,
    detach: bool = False,
) -> tuple[SeparatorState, dict]:
    """One Adam step on L_B + L_M (`detach`: L_M does not reach f_B, see :func:`separate`)."""
    grad_fn = jax.value_and_grad(losses, argnums=1, has_aux=True)
    (loss, (l_b, l_m, stats, _)), grads = grad_fn(
        cfg, state.params, state.batch_stats, b, True, detach
    )
    upd, opt_state = opt.update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, upd)
    new = SeparatorState(params=params, batch_stats=stats, opt_state=opt_state, step=state.step + 1)
    return new, {"loss": loss, "L_B": l_b, "L_M": l_m, "grad_norm": optax.tree.norm(grads)}


def make_pretrain_chunk(
    cfg: NetConfig,
    opt: optax.GradientTransformation,
    env_params: EnvParams,
    batch: int,
    n_updates: int,
    near_fraction: float = 0.0,
    constrain: Any = None,
    detach: bool = False,
    near_radius: float = 0.0,
):
    """`chunk(state, key, banks) -> (state, metrics)`: `n_updates` updates, each on fresh data
    (:func:`pretrain_batch` with `near_fraction`, `near_radius`); `detach` as in
    :func:`separate` (pretrain.detach_binaural).

    The key of update i is fold_in(key, state.step), so a resumed run draws the same data as
    an uninterrupted one. `constrain(tree, axis)` (m2h_jax.rl.sharding.make_constrain) pins
    each batch's axis 0 to the device mesh: data parallelism over devices and processes.
    """

    def chunk(state: SeparatorState, key: chex.PRNGKey, banks: Banks):
        def one(state: SeparatorState, _):
            k = jax.random.fold_in(key, state.step)
            b = pretrain_batch(k, env_params, banks, batch, near_fraction, near_radius)
            if constrain is not None:
                b = constrain(b, 0)
            return update(cfg, opt, state, b, detach)

        state, metrics = jax.lax.scan(one, state, None, length=n_updates)
        return state, jax.tree.map(jnp.mean, metrics)

    return jax.jit(chunk)


def scale_to_rms(mag: chex.Array, rms: float = TARGET_RMS) -> chex.Array:
    """Scale each [..., F, T] magnitude to the GT mono convention (RMS 1.2 over bins, orig)."""
    cur = jnp.sqrt(jnp.mean(mag**2, axis=(-2, -1), keepdims=True))
    return mag * (rms / jnp.maximum(cur, 1e-8))


def evaluate_batch(cfg: NetConfig, state: SeparatorState, b: PassiveBatch) -> dict:
    """Losses and separation metrics (GT mono phase) of the separators and of the mixture
    baseline: the mixture's mean-channel magnitude, scaled to the GT's RMS 1.2 convention,
    used as the prediction. STFT distance is the original code's (the paper's tables)."""
    _, (l_b, l_m, _, mono) = losses(cfg, state.params, state.batch_stats, b, False)
    pred = dsp.separation_metrics(mono, b.target_mono_mag, b.target_mono_phase, stft_kind="orig")
    mix = scale_to_rms(jnp.mean(b.mix_bin_mag, axis=-1))
    base = dsp.separation_metrics(mix, b.target_mono_mag, b.target_mono_phase, stft_kind="orig")
    return {
        "L_B": l_b,
        "L_M": l_m,
        "si_sdr": jnp.mean(pred["si_sdr"]),
        "stft_distance": jnp.mean(pred["stft_distance"]),
        "mixture_si_sdr": jnp.mean(base["si_sdr"]),
        "mixture_stft_distance": jnp.mean(base["stft_distance"]),
    }


def make_evaluator(cfg: NetConfig, env_params: EnvParams, batch: int):
    """`evaluate(state, key, banks) -> metrics` on one deterministic batch per key."""

    def evaluate(state: SeparatorState, key: chex.PRNGKey, banks: Banks) -> dict:
        return evaluate_batch(cfg, state, passive_batch(key, env_params, banks, batch))

    return jax.jit(evaluate)


def predict_batch(
    cfg: NetConfig, state: SeparatorState, b: PassiveBatch
) -> tuple[chex.Array, chex.Array]:
    """(B~, M~) in eval mode, for figures and listening."""
    bin_sep, mono, _ = separate(
        cfg, state.params, state.batch_stats, b.mix_log1p, b.target_class, False
    )
    return bin_sep, mono
