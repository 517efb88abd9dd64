"""Passive pretraining of the separators f_B, f_M (the driver around m2h_jax.rl.pretrain's
jitted chunk), and the frozen separators every policy run and evaluation reads.

The run directory holds orbax checkpoints (`ckpt/`, resumable), TensorBoard scalars (`tb/`),
`pretrain_metrics.json`, a PNG of predicted vs true spectrograms and WAVs of the separated
target (GT phase) next to the mixture and the true target (`samples/`).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import numpy as np

from m2h_jax import distributed, published
from m2h_jax.acoustics.bake import acoustics_hash
from m2h_jax.config import Config, ConfigError
from m2h_jax.data import load_env_banks
from m2h_jax.env import core
from m2h_jax.env.types import SOUNDS, EnvParams, sound_split
from m2h_jax.rl import pretrain as pt
from m2h_jax.rl import sharding
from m2h_jax.runlog import Checkpoints, atomic_save_figure, atomic_write_json, run_lock
from m2h_jax.runs import run_config, separator_run_dir
from m2h_jax.sounds.build import bank_hash
from m2h_jax.training import loop
from m2h_jax.viz import save_separation_samples
from m2h_jax.world.scene import world_hash


def bank_hashes(cfg: Config) -> dict[str, str]:
    """The cache keys of the banks a run reads (recorded in its run.json)."""
    out = {"sounds": cfg.sounds.bank or bank_hash(cfg.sounds)}
    if cfg.soundspaces.root:
        return {**out, "soundspaces": cfg.soundspaces.root}
    return {**out, "world": world_hash(cfg), "acoustics": acoustics_hash(cfg)}


def run_pretrain(cfg: Config, run_dir: Path, resume: bool, progress: bool = True,
                 allow_changes: tuple[str, ...] = (), devices: int | None = None,
                 banks: tuple | None = None) -> dict:  # fmt: skip
    """Passive pretraining loop around jitted chunks; returns the final validation metrics.
    The run directory records its config and each session (runs.record_run); a resume under
    another config is refused unless `allow_changes` names the keys. `banks` (train, val)
    replaces the baked ones (tests).

    Each batch is sharded over `devices` devices (default all; of every process with
    several, m2h_jax.distributed), the separators replicated; process 0 alone reads and
    writes `run_dir`."""
    pc = cfg.pretrain
    net_cfg = cfg.nets
    mesh = sharding.make_mesh(devices)
    if pc.batch_size % mesh.size:
        raise ConfigError(f"pretrain.batch_size: {pc.batch_size} is not divisible by "
                          f"{mesh.size} devices")  # fmt: skip
    primary = distributed.is_primary()
    ckpts = Checkpoints(run_dir / "ckpt") if primary else None
    current = run_config(cfg)

    resuming = distributed.on_primary_flag(lambda: loop.open_run(
        ckpts, run_dir, resume, "step", current, bank_hashes(cfg), allow_changes))  # fmt: skip
    if banks is None:
        banks = (load_env_banks(cfg, "train", progress), load_env_banks(cfg, "val", progress))
    train_banks, val_banks = (sharding.replicate(b, mesh) for b in banks)
    rules = dict(num_sources=pc.num_sources, min_source_separation=cfg.world.min_source_separation,
                 far_start_range=tuple(cfg.world.far_start_range))  # fmt: skip
    env_train = EnvParams(task="passive", sound_split=0, **rules)
    env_val = EnvParams(task="passive", sound_split=0, **rules)  # unheard: clips swapped in
    opt = pt.make_optimizer(pc.lr, pc.adam_eps)
    base = jax.random.PRNGKey(pc.seed)
    state = pt.init_separators(jax.random.fold_in(base, 1), net_cfg, opt)
    if resuming:
        fresh = state
        state = distributed.on_primary(
            lambda: loop.restore_intact(ckpts, fresh, set_aside=True)[0], like=fresh
        )
        where = ckpts.folder if primary else "process 0's run directory"
        print(f"resumed from step {int(state.step)} in {where}")
    state = sharding.replicate(state, mesh)
    chunk = pt.make_pretrain_chunk(net_cfg, opt, env_train, pc.batch_size, pc.chunk,
                                   pc.near_fraction, sharding.make_constrain(mesh),
                                   pc.detach_binaural, pc.near_radius)  # fmt: skip
    evaluate = pt.make_evaluator(net_cfg, env_val, pc.batch_size)
    # Also at the near-target start (agent on the target), where the mixture itself is clean.
    evaluate_near = pt.make_evaluator(net_cfg, env_val.replace(task="near"), pc.batch_size)
    data_key = jax.random.fold_in(base, 2)
    eval_keys = [jax.random.fold_in(base, 1000 + i) for i in range(pc.eval_batches)]
    writer = loop.scalar_log(run_dir / "tb", primary)
    val: dict = {}
    hist_path = run_dir / "history.json"  # every validation: the val curve (curve.png)
    history = [h for h in (json.loads(hist_path.read_text()) if hist_path.is_file() else [])
               if h["step"] <= int(state.step)]  # fmt: skip

    def validate(step: int, st, write=print) -> None:
        if not eval_keys:  # pretrain.eval_batches=0
            return
        m: dict = {s: {} for s in SOUNDS}  # heard and unheard on the same val episodes
        for s in SOUNDS:
            vb = core.clips_of(val_banks, sound_split(s, "val"))
            for prefix, ev in (("", evaluate), ("near_", evaluate_near)):
                ms = [jax.device_get(ev(st, k, vb)) for k in eval_keys]
                m[s].update({prefix + k: float(np.mean([x[k] for x in ms])) for k in ms[0]})
            for k, v in m[s].items():
                writer.add_scalar(f"val_{s}/{k}", v, step)
        writer.flush()
        val.clear()
        val.update(m)
        if primary:
            history[:] = [h for h in history if h["step"] < step] + [{"step": step, **m}]
            atomic_write_json(hist_path, history)
        write(f"step {step}: {val_summary(m)}")

    t0 = time.perf_counter()
    state = loop.run(loop.Loop(
        chunk=lambda s: chunk(s, data_key, train_banks), step_of=lambda s: int(s.step),
        total=pc.steps,
        eval_every=pc.eval_every, ckpt_every=pc.ckpt_every, label="pretraining loss",
        desc="pretrain f_B,f_M", ckpts=ckpts, writer=writer, validate=validate,
        postfix=lambda m, rate: dict(L_B=f"{m['L_B']:.3f}", L_M=f"{m['L_M']:.3f}",
                                     upd_s=f"{rate:.2f}"),
        progress=progress and primary,
    ), state)  # fmt: skip
    if not val:
        validate(int(state.step), state, write=lambda line: None)
    writer.close()
    if ckpts is not None:
        ckpts.close()
    out = {
        "step": int(state.step),
        "val": dict(val),
        "wall_seconds_this_session": time.perf_counter() - t0,
        "net_preset": cfg.nets.preset,
        "batch_size": pc.batch_size,
    }
    if pc.samples:
        b = jax.jit(pt.passive_batch, static_argnums=(1, 3))(
            eval_keys[0], env_val, val_banks, pc.batch_size
        )
        _, mono = jax.jit(lambda s, bb: pt.predict_batch(net_cfg, s, bb))(state, b)
        if primary:  # computed on every process (one jitted program), written by process 0
            b, mono = sharding.to_host((b, mono))
            out["samples"] = save_separation_samples(run_dir / "samples", b, mono, pc.samples)
    if primary:
        if history:
            plot_pretrain_curve(run_dir / "curve.png", history, pc.batch_size)
        atomic_write_json(run_dir / "pretrain_metrics.json", out)
    return out


def val_summary(m: dict) -> str:
    """A pretraining validation ({sounds: metrics}) as one line per sound condition."""
    return "; ".join(
        f"val {s}: SI-SDR {v['si_sdr']:.2f} dB (mixture {v['mixture_si_sdr']:.2f}), STFT "
        f"{v['stft_distance']:.3f} (mixture {v['mixture_stft_distance']:.3f}), at the "
        f"near-target start {v['near_si_sdr']:.2f} dB (mixture {v['near_mixture_si_sdr']:.2f})"
        for s, v in m.items())  # fmt: skip


def plot_pretrain_curve(path: Path, history: list[dict], batch_size: int) -> None:
    """Val SI-SDR of f_M (and the mixture's, at random poses and at the near-target start)
    over the pretraining steps."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4))
    ax = fig.subplots()
    steps = [h["step"] for h in history]
    for i, (key, label) in enumerate((("si_sdr", "f_M, random poses"),
                                      ("mixture_si_sdr", "mixture, random poses"),
                                      ("near_si_sdr", "f_M, near-target start"),
                                      ("near_mixture_si_sdr", "mixture, near-target start"))):
        for s, style in zip(SOUNDS, ("o-", "x--"), strict=True):  # heard solid, unheard dashed
            if key in history[0].get(s, {}):
                ax.plot(steps, [h[s][key] for h in history], style, color=f"C{i}", ms=3,
                        label=f"{label} ({s})")  # fmt: skip
    ax.set_xlabel(f"pretraining step (batch {batch_size})")
    ax.set_ylabel("val SI-SDR (dB)")
    ax.set_title("passive pretraining of f_B, f_M (val scenes; heard: train clips, unheard: "
                 "val clips)", fontsize=9)  # fmt: skip
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_save_figure(fig, path, dpi=110)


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
