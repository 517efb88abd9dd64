"""The driver skeleton every training command fills in: the policies (training.policy), the
separators (training.separators) and a heuristic baseline's own f_R (training.baseline_refiner).

`drive` opens or resumes the run folder (loop.open_run: refused without --resume, config
checked and recorded), lets the driver `build` its `Parts` (banks, jitted chunk, fresh state),
then restores the newest intact checkpoint (or warm-starts a fresh run), reads history.json
back to the restored step, validates, runs the chunk loop (training.loop.run) and closes the
checkpoints and the TensorBoard log, whatever happens.

Several processes (m2h_jax.distributed): every process drives the same global state; process
0 alone reads and writes the run folder (what it restores is broadcast).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from m2h_jax import distributed
from m2h_jax.env.types import SOUNDS
from m2h_jax.errors import ConfigError
from m2h_jax.files import atomic_write_json
from m2h_jax.runlog import Checkpoints
from m2h_jax.training import loop

Metrics = dict[str, dict[str, float]]  # {"heard" | "unheard": {metric: value}}


def _same(x: Any) -> Any:
    return x


@dataclass
class Parts:
    """What one driver fills in. `state` is the fresh state (its structure is what a
    checkpoint restores into); `evaluate(state)` the validation's metrics per sound condition
    (None: no validation); `extra(step)` the fields each history record holds beside them
    (env steps, wall time); `line(step, record)` the line a validation prints; `warm_start`
    turns a fresh run's state into its first one (not on resume); `place` puts a restored
    state onto the devices. The rest is what training.loop.Loop reads."""

    label: str  # messages: what trains ("near-target policy", "separators f_B, f_M")
    state: Any
    chunk: Callable[[Any], tuple[Any, Any]]
    step_of: Callable[[Any], int]
    total: int
    eval_every: int
    ckpt_every: int
    desc: str
    loop_label: str  # the non-finite message's subject
    postfix: Callable[[dict, float], dict]
    evaluate: Callable[[Any], Metrics] | None = None
    line: Callable[[int, dict], str] = lambda step, rec: f"step {step}"
    extra: Callable[[int], dict] = lambda step: {}
    x_of: Callable[[int], int] = _same
    warm_start: Callable[[Any], Any] | None = None
    place: Callable[[Any], Any] = _same
    first_validation: bool = False  # validate a fresh run before its first chunk
    last_validation: bool = False  # validate at the end when this session validated nothing


@dataclass
class Outcome:
    """A session's end: the final state, the run's validation history (this session's and
    the restored ones) and this session's last validation metrics ({} if none)."""

    state: Any
    history: list[dict]
    last: Metrics


def check_divisible(key: str, n: int, devices: int) -> None:
    """A batch sharded over `devices` devices must split evenly (ConfigError naming `key`)."""
    if n % devices:
        raise ConfigError(f"{key}: {n} is not divisible by {devices} devices (--devices)")


def read_history(path: Path, unit: str, upto: int) -> list[dict]:
    """The validation records of history.json up to the restored step `upto`."""
    if not path.is_file():
        return []
    return [h for h in json.loads(path.read_text()) if h[unit] <= upto]


def drive(unit: str, build: Callable[[], Parts], run_dir: Path, resume: bool, current: dict,
          banks: dict, allow_changes: tuple[str, ...] = (), progress: bool = True,
          max_chunks: int | None = None) -> Outcome:  # fmt: skip
    """Open `run_dir` (recording `current`, the run's flattened config, and `banks`, the bank
    hashes it reads), `build` the driver's parts, restore or warm-start, validate and run the
    chunks until `total` (or `max_chunks`, tests: a run "killed" after a checkpoint). `unit`
    names the checkpoints' counter ("update" or "step": history key, messages)."""
    run_dir = Path(run_dir)
    primary = distributed.is_primary()
    ckpts = Checkpoints(run_dir / "ckpt") if primary else None
    writer = None
    try:
        resuming = distributed.on_primary_flag(lambda: loop.open_run(
            ckpts, run_dir, resume, unit, current, banks, allow_changes))  # fmt: skip
        p = build()
        state, history = _start(p, unit, ckpts, run_dir / "history.json", resuming)
        writer = loop.scalar_log(run_dir / "tb", primary)
        last: Metrics = {}

        def validate(step: int, st, write: Callable[[str], None]) -> None:
            if p.evaluate is None:
                return
            m = p.evaluate(st)
            rec = {**m, unit: step, **p.extra(step)}
            for s in SOUNDS:  # on the x axis of the train/ scalars (loop.run)
                for k, v in m[s].items():
                    writer.add_scalar(f"val_{s}/{k}", v, p.x_of(step))
            writer.flush()
            history[:] = [h for h in history if h[unit] < step] + [rec]
            if primary:
                atomic_write_json(run_dir / "history.json", history)
            last.clear()
            last.update(m)
            write(p.line(step, rec))

        if p.first_validation and p.step_of(state) == 0 and not history:
            validate(0, state, print)
        state = loop.run(loop.Loop(
            chunk=p.chunk, step_of=p.step_of, total=p.total, eval_every=p.eval_every,
            ckpt_every=p.ckpt_every, label=p.loop_label, desc=p.desc, ckpts=ckpts,
            writer=writer, validate=validate, postfix=p.postfix, x_of=p.x_of,
            progress=progress and primary, max_chunks=max_chunks,
        ), state)  # fmt: skip
        if p.last_validation and not last:
            validate(p.step_of(state), state, lambda line: None)
        return Outcome(state, history, dict(last))
    finally:
        if writer is not None:
            writer.close()
        if ckpts is not None:
            ckpts.close()


def _start(p: Parts, unit: str, ckpts: Checkpoints | None, hist_path: Path, resuming: bool):
    """(first state, restored history): the newest intact checkpoint on resume (a damaged
    one set aside), else the fresh state, warm-started where the driver says."""
    state, history = p.state, []
    if p.warm_start is not None and not resuming:  # a resumed run continues its own weights
        fresh = state
        state = distributed.on_primary(lambda: p.warm_start(fresh), like=fresh)
    if resuming:
        fresh = state
        state = distributed.on_primary(
            lambda: loop.restore_intact(ckpts, fresh, set_aside=True)[0], like=fresh
        )
        step = p.step_of(state)
        if ckpts is not None:
            history = read_history(hist_path, unit, step)
        where = ckpts.folder if ckpts is not None else "process 0's run directory"
        print(f"resumed {p.label} from {unit} {step} in {where}")
    return p.place(state), history
