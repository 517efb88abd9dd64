"""Policy training (the driver around m2h_jax.rl.cyclic's jitted chunk): pi_Q / pi_N with their
f_R, or a learned baseline with its own f_R, and the final table.

Per chunk (m2h_jax.training.loop): TensorBoard scalars, a non-finite check (stop with a
message; the last good checkpoint stays), val evaluation every `ppo.eval_every` updates
(history.json, curve.png), checkpoints every `ppo.ckpt_every` updates. At the end: the final
table on val against Stand In-Place and Random, whose f_R start from Move2Hear's and are
adapted on their own episodes. Every val figure comes twice, on the same episodes: heard
(train clips) and unheard (val clips), on val scenes (env.types.sound_split).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import numpy as np
from matplotlib.figure import Figure

from m2h_jax import distributed, published
from m2h_jax.agents import episodes as ev
from m2h_jax.agents.policies import Agent, describe
from m2h_jax.config import Config, ConfigError, key_name
from m2h_jax.data import load_env_banks
from m2h_jax.env.types import SOUNDS, describe_sounds
from m2h_jax.rl import cyclic, learners, sharding
from m2h_jax.runlog import Checkpoints, atomic_save_figure, atomic_write_json, run_lock
from m2h_jax.runs import policy_run_dir, run_config
from m2h_jax.training import loop
from m2h_jax.training.separators import bank_hashes, ensure_separators, load_separators
from m2h_jax.world.navgraph import count_far_episodes


def _plot_curve(path: Path, history: list[dict], baselines: dict, title: str) -> None:
    """Val SI-SDR over training, heard and unheard (solid / dashed), and f_M alone; the
    baselines' final heard values as dotted lines."""
    fig = Figure(figsize=(6, 4))  # no pyplot: importing this module sets no global backend
    ax = fig.subplots()
    xs = [h["env_steps"] for h in history]
    for s, ls in zip(SOUNDS, ("-", "--"), strict=True):
        ax.plot(xs, [h[s]["si_sdr"] for h in history], "o" + ls, color="C0",
                label=f"Move2Hear M''_T ({s})")  # fmt: skip
        ax.plot(xs, [h[s]["si_sdr_passive"] for h in history], "x" + ls, color="C1",
                label=f"f_M alone M~_T ({s})")  # fmt: skip
    for i, (name, v) in enumerate(baselines.items()):
        ax.axhline(v, color=f"C{i + 2}", ls=":", label=f"{name} (heard)")
    ax.set_xlabel("env steps")
    ax.set_ylabel("final-step SI-SDR (dB)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_save_figure(fig, path, dpi=110)


def format_table(rows: dict[str, dict[str, dict]], episodes: int) -> str:
    """rows: sounds -> agent -> metrics; one block per sound condition."""
    lines = [f"final-step separation ({episodes} episodes, GT phase)"]
    for sounds, block in rows.items():
        lines.append(f"{describe_sounds(sounds, 'val')}:")
        lines.append(f"{'agent':<28}{'SI-SDR dB':>11}{'STFT dist':>11}{'f_M SI-SDR':>12}"
                     f"{'dist m':>8}")  # fmt: skip
        for name, m in block.items():
            lines.append(
                f"{name:<28}{m['si_sdr']:>11.2f}{m['stft_distance']:>11.3f}"
                f"{m['si_sdr_passive']:>12.2f}{m['distance_to_target']:>8.2f}"
            )
    return "\n".join(lines)


def check_start_range(spec, banks) -> None:
    """Refuse a far-target start range (nav.start_range) under which some train scene
    hosts no episode: rejection sampling would fall back to rule-breaking episodes there."""
    env = spec.env
    geo, mask = np.asarray(banks.scenes.geodesic), np.asarray(banks.scenes.node_mask)
    empty = [i for i in range(geo.shape[0])
             if count_far_episodes(geo[i][np.ix_(mask[i], mask[i])], env.min_source_separation,
                                   *env.far_start_range) == 0]  # fmt: skip
    if empty:
        lo, hi = env.far_start_range
        raise ConfigError(
            f"{key_name('nav.start_range')}: [{lo:g}, {hi:g}] m leaves train scenes {empty} "
            f"with no far-target episode (sources >= {env.min_source_separation:g} m apart, "
            f"the start within the range of both); widen it"
        )


def warm_start_source(nav, task: str, learner: str) -> Path | None:
    """The run `nav.init_from` names, for the runs that read it (far-target ones)."""
    init_from = nav.for_run(task, learner).init_from
    return None if init_from is None else Path(init_from)


def check_warm_start_source(source: Path) -> None:
    """`nav.init_from` must name a run directory holding a checkpoint, or a published run
    (checked before any work; creates nothing)."""
    ckpt = Path(source) / "ckpt"
    if ckpt.is_dir() and any(p.name.isdigit() for p in ckpt.iterdir()):
        return
    if published.open_published(source, None) is None:
        raise ConfigError(
            f"{key_name('nav.init_from')}: {source} holds no checkpoint (expected "
            "a far-target run directory with ckpt/ inside, or a published one; train that "
            "run first)"
        )


def warm_start(state, source: Path):
    """`state` with the policy's and f_R's weights (and f_R's BatchNorm statistics) of the
    latest checkpoint in run directory `source` (nav.init_from), or of its publication;
    Adam states, the update count and the env carry stay `state`'s own, so the new run
    starts its schedule afresh."""
    key = key_name("nav.init_from")
    check_warm_start_source(source)
    like = policy_weights(state)
    ckpt = Path(source) / "ckpt"
    pub = None
    if not (ckpt.is_dir() and any(p.name.isdigit() for p in ckpt.iterdir())):
        pub = published.open_published(source, None)
    try:
        if pub is not None:
            got = published.load_published_weights(pub, like)
            step, source = int(got["update"]), pub
        else:
            ckpts = Checkpoints(ckpt)
            try:
                like.pop("update")
                got, step = loop.restore_intact(ckpts, like)
            finally:
                ckpts.close()
    except ConfigError:  # no intact checkpoint: named as such
        raise
    except ValueError as e:
        aux = key_name("nav.aux_coef")
        raise ConfigError(
            f"{key}: {source}'s networks do not match this run's ({e}); the "
            f"nets.* settings and {aux} (> 0 or not) must agree"
        ) from e
    print(f"warm start: policy and f_R weights from update {step} of {source}")
    got.pop("update", None)
    return with_weights(state, got)


def train_policy(
    cfg: Config,
    task: str,
    run_dir: Path,
    resume: bool,
    seps,
    train_banks,
    val_banks,
    progress: bool = True,
    devices: int | None = None,
    max_chunks: int | None = None,
    learner: str = "move2hear",
    allow_changes: tuple[str, ...] = (),
):
    """Train pi_Q (task near) or pi_N (task far) with its f_R, or a learned baseline
    (`learner` novelty / avnav) with its own f_R; returns (state, spec, history).

    The run directory records its config (a resume under another one is refused unless
    `allow_changes` names the keys) and each session's versions and banks (runs.record_run).
    `max_chunks` stops early (tests: a run "killed" after a checkpoint).

    Several processes (m2h_jax.distributed): every process calls this with the same
    arguments; the env batch is sharded over all their devices, process 0 alone reads and
    writes `run_dir` (what it restores is broadcast), and the returned state is global
    (its carry sharded: `sharding.to_host` gathers it)."""
    pc = cfg.ppo
    net = cfg.nets
    spec = learners.spec_from_config(cfg, task, net, learner)
    # Validation, the final table and the evaluation use `spec` (the world's start range).
    train_spec = learners.training_spec(cfg, spec)
    if train_spec is not spec:
        check_start_range(train_spec, train_banks)
    mesh = sharding.make_mesh(devices)
    if spec.num_envs % mesh.size:
        raise ConfigError(f"ppo.num_envs: {spec.num_envs} is not divisible by {mesh.size} devices")
    # Several processes: process 0 alone reads and writes the run directory (m2h_jax.distributed).
    primary = distributed.is_primary()
    ckpts = Checkpoints(run_dir / "ckpt") if primary else None
    current = run_config(cfg, task, learner)

    resuming = distributed.on_primary_flag(lambda: loop.open_run(
        ckpts, run_dir, resume, "update", current, bank_hashes(cfg), allow_changes))  # fmt: skip
    base = jax.random.PRNGKey(pc.seed)
    seps = sharding.replicate(seps, mesh)
    train_banks = sharding.replicate(train_banks, mesh)
    val_banks = sharding.replicate(val_banks, mesh)
    init, chunk = cyclic.make_train(train_spec, sharding.make_constrain(mesh))
    state = init(jax.random.fold_in(base, 0), seps, train_banks)
    hist_path = run_dir / "history.json"
    history: list[dict] = []
    source = warm_start_source(cfg.nav, task, learner)
    if source is not None and not resuming:  # a resumed run continues its own weights
        fresh = state
        state = distributed.on_primary(lambda: warm_start(fresh, source), like=fresh)
    if resuming:
        fresh = state
        state = distributed.on_primary(
            lambda: loop.restore_intact(ckpts, fresh, set_aside=True)[0], like=fresh
        )
        if primary and hist_path.is_file():
            history = [h for h in json.loads(hist_path.read_text())
                       if h["update"] <= int(state.update)]  # fmt: skip
        where = ckpts.folder if primary else "process 0's run directory"
        print(f"resumed {task} policy from update {int(state.update)} in {where}")
    state = sharding.place_train_state(state, mesh)
    run_key = jax.random.fold_in(base, 1)

    val_spec = spec.with_env(sound_split=0)  # unheard: clips swapped in (ev.evaluate_sounds)
    agent = Agent("move2hear" if learner in ("move2hear", "novision") else learner, net,
                  deterministic=cfg.policy_eval.deterministic)  # fmt: skip
    n_eval = min(spec.num_envs, cfg.policy_eval.episodes)
    evaluate = ev.make_evaluator(val_spec, agent, n_eval)
    n_eval_batches = max(1, cfg.policy_eval.episodes // n_eval)
    eval_key = jax.random.PRNGKey(cfg.policy_eval.seed)
    writer = loop.scalar_log(run_dir / "tb", primary)
    steps_per_update = spec.rollout * spec.num_envs
    label = {"quality": "pi_Q", "nav": "pi_N"}.get(spec.kind, learner)

    def evaluate_val(update: int, st) -> dict:
        m = ev.evaluate_sounds(evaluate, eval_key, n_eval_batches, {"pi": st.policy.params},
                               st.refiner, seps, val_banks, "val")  # fmt: skip
        rec: dict = {s: {k: float(v) for k, v in m[s].items() if np.ndim(v) == 0} for s in m}
        rec.update(update=update, env_steps=update * steps_per_update,
                   wall_s=time.perf_counter() - t0)  # fmt: skip
        for s in SOUNDS:
            for k, v in rec[s].items():
                writer.add_scalar(f"val_{s}/{k}", v, rec["env_steps"])
        writer.flush()
        history.append(rec)
        if primary:
            atomic_write_json(hist_path, history)
        return rec

    def validate(update: int, st, write) -> None:
        v = evaluate_val(update, st)
        h = v["heard"]
        write(f"update {update} ({update * steps_per_update} steps): {ev.val_line(v)}, L_R "
              f"{h['L_R']:.3f}, return {h['return']:.3f} (heard)")  # fmt: skip

    def postfix(m: dict, rate: float) -> dict:
        aux = {"aux": f"{m['aux_loss']:.3f}"} if "aux_loss" in m else {}
        return dict(ret=f"{m['episode_return']:.2f}", L_R=f"{m['episode_L_R']:.3f}",
                    sdr=f"{m['episode_si_sdr']:.2f}", sps=f"{rate:.0f}", **aux)  # fmt: skip

    t0 = time.perf_counter()
    if int(state.update) == 0 and not history:
        print(f"update 0: {ev.val_line(evaluate_val(0, state))}")
    state = loop.run(loop.Loop(
        chunk=lambda s: chunk(s, run_key, seps, train_banks), step_of=lambda s: int(s.update),
        total=pc.updates,
        eval_every=pc.eval_every, ckpt_every=pc.ckpt_every, label=f"{label} training",
        desc=f"train {label}", ckpts=ckpts, writer=writer, validate=validate, postfix=postfix,
        x_of=lambda update: update * steps_per_update, progress=progress and primary,
        max_chunks=max_chunks,
    ), state)  # fmt: skip
    writer.close()
    if ckpts is not None:
        ckpts.close()
    return state, spec, history


def policy_weights(state) -> dict:
    """What a published policy run keeps (m2h_jax.published): the policy's parameters, f_R's
    parameters and BatchNorm statistics and the update count; no Adam state, no env carry.
    The same tree a warm start (nav.init_from) reads."""
    return {"policy": {"params": state.policy.params},
            "refiner": {"params": state.refiner.params, "batch_stats": state.refiner.batch_stats},
            "update": state.update}  # fmt: skip


def with_weights(state, w: dict):
    """`state` with the weights `w` (policy_weights' tree; its update count where present)."""
    state = state.replace(
        policy=state.policy.replace(params=w["policy"]["params"]),
        refiner=state.refiner.replace(params=w["refiner"]["params"],
                                      batch_stats=w["refiner"]["batch_stats"]),
    )  # fmt: skip
    return state.replace(update=w["update"]) if "update" in w else state


def load_finished(cfg: Config, task: str, run_dir: Path, seps, train_banks,
                  learner: str = "move2hear"):  # fmt: skip
    """(final state, spec) of a finished policy run, or None (read by process 0 of a
    multi-process run and broadcast). Where `run_dir` holds no finished run, its publication
    (published/<name>, verified and compared with this config) stands in; its Adam states
    are fresh (a published run is for evaluation and warm starts, not for --resume)."""
    has_ckpt = (Path(run_dir) / "ckpt").is_dir()  # (a lookup creates no folder)
    ck = Checkpoints(run_dir / "ckpt") if distributed.is_primary() and has_ckpt else None
    try:
        local = distributed.on_primary_flag(
            lambda: ck is not None and ck.latest_step() == cfg.ppo.updates)
        pub = None if local else published.open_published(run_dir,
                                                          run_config(cfg, task, learner))
        if not local and pub is None:
            return None
        spec = learners.spec_from_config(cfg, task, cfg.nets, learner)

        def like():
            return cyclic.init_train_state(jax.random.PRNGKey(0), spec, seps, train_banks)

        def read():
            if pub is not None:
                fresh = like()
                state = with_weights(fresh, published.load_published_weights(
                    pub, policy_weights(fresh)))  # fmt: skip
                return np.bool_(int(state.update) == cfg.ppo.updates), state
            state, step = loop.restore_intact(ck, like())
            return np.bool_(step == cfg.ppo.updates), state

        done, state = distributed.on_primary(read, like=lambda: (np.bool_(False), like()))
        if pub is not None and done:
            print(f"{task}-target {learner} policy: update {int(state.update)} from {pub}")
        return (state, spec) if done else None
    finally:
        if ck is not None:
            ck.close()


def publish_policy(cfg: Config, preset: str, task: str, run_dir: Path,
                   learner: str = "move2hear") -> Path:  # fmt: skip
    """Publish the finished policy run `run_dir` (published/<name>/): its final weights and
    record (m2h_jax.published)."""
    seps = load_separators(cfg, preset)
    train_banks = jax.device_put(load_env_banks(cfg, "train", False))
    ck = Checkpoints(run_dir / "ckpt")
    try:
        spec = learners.spec_from_config(cfg, task, cfg.nets, learner)
        state, step = loop.restore_intact(
            ck, cyclic.init_train_state(jax.random.PRNGKey(0), spec, seps, train_banks))
    finally:
        ck.close()
    if step != cfg.ppo.updates or not (run_dir / "final_eval.json").is_file():
        raise ConfigError(f"{run_dir}: not a finished run (update {step} of "
                          f"ppo.updates={cfg.ppo.updates}); only finished runs are published")
    dest = published.publish(run_dir, "policy", policy_weights(state))
    print(f"published {run_dir} -> {dest}")
    return dest


def final_table(cfg: Config, task: str, states: dict, spec, seps, train_banks, val_banks,
                progress: bool = True) -> tuple[dict, str]:  # fmt: skip
    """Move2Hear vs Stand In-Place and Random on val, heard and unheard ({sounds: {agent:
    metrics}}); each baseline adapts its own f_R
    (from Move2Hear's) for `policy_eval.baseline_refiner_updates` updates on train episodes."""
    pe = cfg.policy_eval
    net = spec.net
    if task == "near":
        main = Agent("move2hear", net, deterministic=pe.deterministic)
        params = {"pi": states["near"].policy.params}
        refiner = states["near"].refiner
    else:
        main = Agent("composite", net, switch_step=pe.switch_step, deterministic=pe.deterministic)
        params = {"pi_N": states["far"].policy.params, "pi_Q": states["near"].policy.params}
        refiner = states["far"].refiner  # f_R trained on far-target episodes
    n = min(spec.num_envs, pe.final_episodes)
    batches = max(1, pe.final_episodes // n)
    key = jax.random.PRNGKey(pe.seed + 1)
    rows: dict = {s: {} for s in SOUNDS}
    for agent in (main, Agent("stand", net), Agent("random", net)):
        r = refiner
        if agent.kind in ("stand", "random") and pe.baseline_refiner_updates:
            r = ev.adapt_refiner(spec, agent, refiner, seps, train_banks, key,
                                 pe.baseline_refiner_updates, first=10_000)  # fmt: skip
        evaluate = ev.make_evaluator(spec.with_env(sound_split=0), agent, n)
        m = ev.evaluate_sounds(evaluate, key, batches, params if agent.policies else {}, r,
                               seps, val_banks, "val")  # fmt: skip
        for s in SOUNDS:
            rows[s][describe(agent.kind)] = {
                k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in m[s].items()
            }
        if progress:
            print(f"  evaluated {describe(agent.kind)}: SI-SDR "
                  + ", ".join(f"{s} {float(m[s]['si_sdr']):.2f} dB" for s in SOUNDS))
    return rows, format_table(rows, batches * n)


def run_policy(
    cfg: Config,
    preset_name: str,
    task: str,
    run_dir: Path,
    resume: bool,
    progress: bool = True,
    devices: int | None = None,
    max_chunks: int | None = None,
    learner: str = "move2hear",
    with_table: bool = True,
    allow_changes: tuple[str, ...] = (),
) -> dict:
    """`--env near|far`: separators (pretrained if needed), policy training, final table.
    A learned baseline (`learner` novelty / avnav) trains alone; `python -m m2h_jax.eval`
    compares it with the others. `with_table=False` (`--no-final-table`) ends a finished run
    without the table, and a far run without waiting for pi_Q: for a budget whose weights only
    seed a warm start (`nav.init_from`)."""
    seps = ensure_separators(cfg, preset_name, progress, devices)
    train_banks = jax.device_put(load_env_banks(cfg, "train", progress))
    val_banks = jax.device_put(load_env_banks(cfg, "val", progress))
    run_dir = Path(run_dir)
    states: dict = {}
    t0 = time.perf_counter()
    with run_lock(run_dir):
        state, spec, history = train_policy(
            cfg, task, run_dir, resume, seps, train_banks, val_banks, progress, devices,
            max_chunks, learner, allow_changes,
        )  # fmt: skip
    finished = int(state.update) == cfg.ppo.updates
    if task == "far" and learner == "move2hear" and finished and with_table:
        # pi_N trains on its own reward; pi_Q is needed only for the composite's final table,
        # so a near run may train alongside in another process (we then wait for it).
        near_dir = policy_run_dir(cfg, preset_name, "near")
        with run_lock(near_dir, wait=True):
            done = load_finished(cfg, "near", near_dir, seps, train_banks)
            if done is None:
                print(f"far-target needs pi_Q: training it in {near_dir}")
                near_resume = (near_dir / "ckpt").is_dir() and any((near_dir / "ckpt").iterdir())
                states["near"], _, _ = train_policy(
                    cfg, "near", near_dir, near_resume, seps, train_banks, val_banks, progress,
                    devices,
                )  # fmt: skip
            else:
                states["near"] = done[0]
    states[task] = state
    out: dict = {"task": task, "learner": learner, "update": int(state.update),
                 "history": history}  # fmt: skip
    if int(state.update) < cfg.ppo.updates:
        out["table"] = f"stopped at update {int(state.update)} of {cfg.ppo.updates}"
        return out
    if learner != "move2hear" or not with_table:
        last = history[-1] if history else {}
        skipped = "" if with_table else ", final table skipped (--no-final-table)"
        line = ev.val_line(last) if last else "no val record"
        out["table"] = f"{learner} ({task}): final {line}{skipped} (see m2h_jax.eval)"
        out["env_steps"] = int(state.update) * spec.rollout * spec.num_envs
        if distributed.is_primary():
            if history and learner == "move2hear":
                _plot_curve(run_dir / "curve.png", history, {},
                            f"{task}-target, {preset_name} preset")  # fmt: skip
            atomic_write_json(run_dir / "final_eval.json", out)
        return out
    rows, table = final_table(cfg, task, states, spec, seps, train_banks, val_banks, progress)
    out.update(
        final=rows,
        table=table,
        env_steps=int(state.update) * spec.rollout * spec.num_envs,
        wall_seconds_this_session=time.perf_counter() - t0,
    )
    if not distributed.is_primary():  # the run directory is process 0's
        return out
    if history:
        base = {k: v["si_sdr"] for k, v in rows["heard"].items()
                if not k.startswith("Move2Hear")}  # fmt: skip
        _plot_curve(run_dir / "curve.png", history, base, f"{task}-target, {preset_name} preset")
    atomic_write_json(run_dir / "final_eval.json", out)
    return out
