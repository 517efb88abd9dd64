"""Passive pretraining of the separators f_B, f_M (the driver around m2h_jax.rl.pretrain's
jitted chunk), and the frozen separators every policy run and evaluation reads.

The run directory holds orbax checkpoints (`ckpt/`, resumable), TensorBoard scalars (`tb/`),
`pretrain_metrics.json`, a PNG of predicted vs true spectrograms and WAVs of the separated
target (GT phase) next to the mixture and the true target (`samples/`).
"""

from __future__ import annotations

import time
from pathlib import Path

import jax
import numpy as np

from m2h_jax import distributed, dsp, published
from m2h_jax.acoustics.bake import acoustics_hash
from m2h_jax.config import Config, ConfigError
from m2h_jax.constants import TARGET_RMS
from m2h_jax.data import load_env_banks
from m2h_jax.env import core
from m2h_jax.env.types import SOUNDS, env_params, sound_split
from m2h_jax.files import atomic_write_json
from m2h_jax.report.media import SeparationSamples, save_separation_samples
from m2h_jax.report.plots import plot_pretrain_curve
from m2h_jax.rl import pretrain as pt
from m2h_jax.rl import sharding
from m2h_jax.runlog import Checkpoints, run_lock
from m2h_jax.runs import run_config, separator_run_dir
from m2h_jax.sounds.build import bank_hash
from m2h_jax.training import driver, loop
from m2h_jax.world.scene import world_hash


def bank_hashes(cfg: Config) -> dict[str, str]:
    """The cache keys of the banks a run reads (recorded in its run.json)."""
    out = {"sounds": cfg.sounds.bank or bank_hash(cfg.sounds)}
    if cfg.soundspaces.root:
        return {**out, "soundspaces": cfg.soundspaces.root}
    return {**out, "world": world_hash(cfg), "acoustics": acoustics_hash(cfg)}


def _pretrain_evaluator(cfg: Config, env_val, val_banks):
    """`evaluate(state) -> {sounds: metrics}`: f_M against the mixture on the same val
    batches, heard and unheard, at random poses and at the near-target start (agent on the
    target, where the mixture itself is clean: keys `near_*`); None with eval_batches=0."""
    pc, net_cfg = cfg.pretrain, cfg.nets
    if not pc.eval_batches:
        return None
    base = jax.random.PRNGKey(pc.seed)
    evaluate = pt.make_evaluator(net_cfg, env_val, pc.batch_size)
    evaluate_near = pt.make_evaluator(net_cfg, env_val.replace(task="near"), pc.batch_size)
    keys = [jax.random.fold_in(base, 1000 + i) for i in range(pc.eval_batches)]

    def metrics(st) -> dict:
        m: dict = {s: {} for s in SOUNDS}
        for s in SOUNDS:
            vb = core.clips_of(val_banks, sound_split(s, "val"))
            for prefix, ev in (("", evaluate), ("near_", evaluate_near)):
                ms = [jax.device_get(ev(st, k, vb)) for k in keys]
                m[s].update({prefix + k: float(np.mean([x[k] for x in ms])) for k in ms[0]})
        return m

    return metrics


def separation_samples(batch, mono_pred, n: int) -> SeparationSamples:
    """The first `n` examples of a val batch on the host, with the waveforms and SI-SDRs the
    samples' PNG and WAVs show: the mixture is the binaural mixture's mean channel scaled like
    M^G (RMS 1.2), heard as a passive listener would, and every waveform uses the GT mono phase
    (the paper's evaluation)."""
    mix = np.asarray(batch.mix_bin_mag).mean(-1)
    mix = mix * TARGET_RMS / np.sqrt(np.mean(mix**2, axis=(-2, -1), keepdims=True))
    gt, phase = np.asarray(batch.target_mono_mag), np.asarray(batch.target_mono_phase)
    pred = np.asarray(mono_pred)
    true_wave = np.asarray(dsp.istft(dsp.polar(gt, phase)))
    si_sdr = np.asarray(dsp.si_sdr(np.asarray(dsp.istft(dsp.polar(pred, phase))), true_wave))
    base = np.asarray(dsp.si_sdr(np.asarray(dsp.istft(dsp.polar(mix, phase))), true_wave))
    n = min(n, len(gt))
    waves = {name: np.stack([dsp.wave_from_magnitude(m[i], phase[i]) for i in range(n)])
             for name, m in (("mixture", mix), ("predicted", pred), ("true", gt))}  # fmt: skip
    return SeparationSamples(mix=mix[:n], pred=pred[:n], true=gt[:n], waves=waves,
                             classes=np.asarray(batch.target_class)[:n], si_sdr=si_sdr[:n],
                             mixture_si_sdr=base[:n])  # fmt: skip


def _samples(cfg: Config, run_dir: Path, state, env_val, val_banks) -> dict | None:
    """`pretrain.samples` val examples drawn and written (report.media): computed on every
    process (one jitted program), written by process 0."""
    pc = cfg.pretrain
    key = jax.random.fold_in(jax.random.PRNGKey(pc.seed), 1000)
    b = jax.jit(pt.passive_batch, static_argnums=(1, 3))(key, env_val, val_banks, pc.batch_size)
    _, mono = jax.jit(lambda s, bb: pt.predict_batch(cfg.nets, s, bb))(state, b)
    if not distributed.is_primary():
        return None
    b, mono = sharding.to_host((b, mono))
    return save_separation_samples(run_dir / "samples", separation_samples(b, mono, pc.samples))


def run_pretrain(cfg: Config, run_dir: Path, resume: bool, progress: bool = True,
                 allow_changes: tuple[str, ...] = (), devices: int | None = None,
                 banks: tuple | None = None) -> dict:  # fmt: skip
    """Passive pretraining loop around jitted chunks (training.driver); returns the final
    validation metrics. The run directory records its config and each session
    (runs.record_run); a resume under another config is refused unless `allow_changes` names
    the keys. `banks` (train, val) replaces the baked ones (tests).

    Each batch is sharded over `devices` devices (default all; of every process with
    several, m2h_jax.distributed), the separators replicated; process 0 alone reads and
    writes `run_dir`."""
    pc = cfg.pretrain
    mesh = sharding.make_mesh(devices)
    driver.check_divisible("pretrain.batch_size", pc.batch_size, mesh.size)
    # Unheard: clips swapped in (core.clips_of), so one program serves both.
    env = env_params(cfg, "passive", num_sources=pc.num_sources, sound_split=0)
    val_banks = None

    def build() -> driver.Parts:
        nonlocal val_banks
        loaded = banks or (load_env_banks(cfg, "train", progress),
                           load_env_banks(cfg, "val", progress))  # fmt: skip
        train_banks, val_banks = (sharding.replicate(b, mesh) for b in loaded)
        opt = pt.make_optimizer(pc.lr, pc.adam_eps)
        base = jax.random.PRNGKey(pc.seed)
        chunk = pt.make_pretrain_chunk(cfg.nets, opt, env, pc.batch_size, pc.chunk,
                                       pc.near_fraction, sharding.make_constrain(mesh),
                                       pc.detach_binaural, pc.near_radius)  # fmt: skip
        data_key = jax.random.fold_in(base, 2)
        return driver.Parts(
            label="separators f_B, f_M", state=pt.init_separators(jax.random.fold_in(base, 1),
                                                                  cfg.nets, opt),
            chunk=lambda s: chunk(s, data_key, train_banks), step_of=lambda s: int(s.step),
            total=pc.steps, eval_every=pc.eval_every, ckpt_every=pc.ckpt_every,
            desc="pretrain f_B,f_M", loop_label="pretraining loss",
            postfix=lambda m, rate: dict(L_B=f"{m['L_B']:.3f}", L_M=f"{m['L_M']:.3f}",
                                         upd_s=f"{rate:.2f}"),
            evaluate=_pretrain_evaluator(cfg, env, val_banks),
            line=lambda step, rec: f"step {step}: {val_summary(rec)}",
            place=lambda s: sharding.replicate(s, mesh), last_validation=True,
        )  # fmt: skip

    t0 = time.perf_counter()
    done = driver.drive("step", build, run_dir, resume, run_config(cfg), bank_hashes(cfg),
                        allow_changes, progress)  # fmt: skip
    out = {"step": int(done.state.step), "val": done.last,
           "wall_seconds_this_session": time.perf_counter() - t0,
           "net_preset": cfg.nets.preset, "batch_size": pc.batch_size}  # fmt: skip
    if pc.samples:
        samples = _samples(cfg, run_dir, done.state, env, val_banks)
        if samples is not None:
            out["samples"] = samples
    if distributed.is_primary():
        if done.history:
            plot_pretrain_curve(run_dir / "curve.png", done.history, pc.batch_size)
        atomic_write_json(run_dir / "pretrain_metrics.json", out)
    return out


def val_summary(m: dict) -> str:
    """A pretraining validation ({sounds: metrics}) as one line per sound condition."""
    return "; ".join(
        f"val {s}: SI-SDR {v['si_sdr']:.2f} dB (mixture {v['mixture_si_sdr']:.2f}), STFT "
        f"{v['stft_distance']:.3f} (mixture {v['mixture_stft_distance']:.3f}), at the "
        f"near-target start {v['near_si_sdr']:.2f} dB (mixture {v['near_mixture_si_sdr']:.2f})"
        for s, v in m.items() if s in SOUNDS)  # fmt: skip


def separator_weights(state) -> dict:
    """What a published pretraining run keeps (m2h_jax.published): f_B and f_M's parameters,
    their BatchNorm statistics and the step count; no Adam state."""
    return {"params": state.params, "batch_stats": state.batch_stats, "step": state.step}


def publish_separators(cfg: Config, run_dir: Path) -> Path:
    """Publish the finished pretraining run `run_dir` (published/<name>/)."""
    state = load_separators(cfg, cfg.nets.preset, run_dir, published_ok=False)
    dest = published.publish(run_dir, "separators", separator_weights(state))
    print(f"published {run_dir} -> {dest}")
    return dest


def load_separators(cfg: Config, preset: str, sep_dir: Path | None = None,
                    published_ok: bool = True):  # fmt: skip
    """The frozen f_B, f_M of a finished pretraining run (ConfigError naming the command that
    makes one if there is none). Where `sep_dir` holds no finished run, its publication
    (published/<name>, checked against its manifest and this config) stands in."""
    sep_dir = sep_dir or separator_run_dir(cfg, preset)
    like = pt.init_separators(jax.random.PRNGKey(0), cfg.nets, pt.make_optimizer(1e-3, 1e-5))
    pub = published.open_published(sep_dir, run_config(cfg)) if published_ok else None
    source = [sep_dir]

    def read():
        local = (sep_dir / "ckpt").is_dir()  # a lookup creates no folder: opened if there
        ckpts = Checkpoints(sep_dir / "ckpt") if local else None
        try:
            latest = ckpts.latest_step() if ckpts is not None else None
            if (latest is None or latest < cfg.pretrain.steps) and pub is not None:
                source[0] = pub
                w = published.load_published_weights(pub, separator_weights(like))
                if int(w["step"]) < cfg.pretrain.steps:
                    raise ConfigError(f"{pub}: published at step {int(w['step'])}, before "
                                      f"pretrain.steps={cfg.pretrain.steps}")  # fmt: skip
                return like.replace(**w)
            if latest is None or latest < cfg.pretrain.steps:
                raise ConfigError(
                    f"{sep_dir}: no finished separator pretraining (pretrain.steps="
                    f"{cfg.pretrain.steps}); run python -m m2h_jax.train --stage pretrain "
                    f"--preset {preset} (or train a policy, which pretrains first)"
                )
            state, step = loop.restore_intact(ckpts, like)
            if step < cfg.pretrain.steps:
                raise ConfigError(f"{sep_dir}: the finished separator checkpoint is damaged "
                                  f"(the newest intact one is step {step}); resume its "
                                  f"pretraining: python -m m2h_jax.train --stage pretrain "
                                  f"--resume --run-dir {sep_dir}")  # fmt: skip
            return state
        finally:
            if ckpts is not None:
                ckpts.close()

    state = distributed.on_primary(read, like=like)  # process 0 reads, the others receive
    print(f"separators f_B, f_M: step {int(state.step)} from {source[0]}")
    return pt.SeparatorState(params=state.params, batch_stats=state.batch_stats,
                             opt_state=None, step=state.step)  # fmt: skip


def ensure_separators(cfg: Config, preset: str, progress: bool, devices: int | None = None):
    """The frozen f_B, f_M: restored from the default pretraining run, pretrained if needed
    (over `devices` devices)."""
    sep_dir = separator_run_dir(cfg, preset)

    def latest() -> np.ndarray:  # -1: no checkpoint
        if not (sep_dir / "ckpt").is_dir():
            return np.int32(-1)
        ckpts = Checkpoints(sep_dir / "ckpt")
        step = ckpts.latest_step()
        ckpts.close()
        return np.int32(-1 if step is None else step)

    with run_lock(sep_dir, wait=True):  # policy runs started together pretrain once
        step = int(distributed.on_primary(latest, like=np.int32(0)))
        if step < cfg.pretrain.steps and published.open_published(sep_dir, run_config(cfg)):
            step = cfg.pretrain.steps  # published: load_separators reads it
        if step < cfg.pretrain.steps:
            print(f"pretraining separators f_B, f_M -> {sep_dir}")
            run_pretrain(cfg, sep_dir, resume=step >= 0, progress=progress, devices=devices)
    return load_separators(cfg, preset, sep_dir)
