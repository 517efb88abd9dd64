"""The one driver loop: a Python loop around a jitted chunk (pretraining and policy training
alike), with a progress bar, TensorBoard scalars, a non-finite check that keeps the last good
checkpoint, validation every `eval_every` updates and checkpoints every `ckpt_every`.

With several processes (m2h_jax.distributed) every process runs this loop over the same
global state; process 0 alone owns the run directory, so the others get `ckpts=None` and a
`NullLog` writer (checkpoints are still gathered on every process: that is a collective).

The chunk's own update counter (`step_of(state)`) drives the loop, so a resumed run continues
where its checkpoint stopped and, since chunks draw their randomness from that counter,
repeats the uninterrupted run exactly.
"""

from __future__ import annotations

import math
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from m2h_jax.errors import ConfigError
from m2h_jax.records import check_resume, record_run
from m2h_jax.rl.sharding import to_host
from m2h_jax.runlog import Checkpoints, DamagedCheckpoint


@dataclass
class Loop:
    """What differs between the pretraining and the policy loop.

    chunk(state) -> (state, metrics); `step_of(state)` its update counter; `x_of(step)` the
    TensorBoard x axis (env steps for policies); `postfix(metrics, rate)` the progress bar's
    fields (`rate` in x units per second); `validate(step, state, write)` runs every
    `eval_every` and at the end; `label` names the run in messages. `ckpts` is None on the
    processes other than process 0 of a multi-process run (they write nothing)."""

    chunk: Callable[[Any], tuple[Any, Any]]
    step_of: Callable[[Any], int]
    total: int
    eval_every: int
    ckpt_every: int
    label: str
    desc: str
    ckpts: Checkpoints | None
    writer: Any
    validate: Callable[[int, Any, Callable[[str], None]], None]  # (step, state, write a line)
    postfix: Callable[[dict, float], dict]
    x_of: Callable[[int], int] = lambda step: step
    progress: bool = True
    max_chunks: int | None = None  # stop early (tests: a run "killed" after a checkpoint)


class ScalarLog:
    """TensorBoard scalars under `folder`, written synchronously: after `flush()` every scalar
    added so far is in the events file. (tensorboardX's SummaryWriter queues them for a
    thread that writes every 2 minutes, and its flush misses what is still queued: a killed
    run lost its first scalars.)"""

    def __init__(self, folder: Path):
        from tensorboardX.event_file_writer import EventsWriter

        Path(folder).mkdir(parents=True, exist_ok=True)
        self._events = EventsWriter(str(Path(folder) / "events"))

    def add_scalar(self, tag: str, value: float, step: int) -> None:
        from tensorboardX.proto.event_pb2 import Event
        from tensorboardX.summary import scalar

        ev = Event(summary=scalar(tag, float(value)), step=int(step), wall_time=time.time())
        self._events.write_event(ev)

    def flush(self) -> None:
        self._events.flush()

    def close(self) -> None:
        self._events.close()


class NullLog:
    """The ScalarLog of a process that writes no logs (not process 0 of a multi-process run)."""

    def add_scalar(self, tag: str, value: float, step: int) -> None:
        pass

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


def scalar_log(folder: Path, primary: bool = True) -> ScalarLog | NullLog:
    """TensorBoard scalars under `folder` on the process that writes them, else a NullLog."""
    return ScalarLog(folder) if primary else NullLog()


def open_run(ckpts: Checkpoints, run_dir: Path, resume: bool, unit: str, current: dict,
             banks: dict, allow_changes: tuple[str, ...]) -> bool:  # fmt: skip
    """Refuse or record a run (process 0's job in a multi-process run): an existing run only
    with --resume, a resume under a changed config only for `allow_changes`; records this
    session (records.record_run). Returns whether it resumes from a checkpoint."""
    refuse_existing(ckpts, run_dir, resume, unit)
    resuming = resume and ckpts.latest_step() is not None
    changes = check_resume(run_dir, current, allow_changes) if resuming else {}
    record_run(run_dir, current, banks, allow_changes, changes)
    return resuming


def refuse_existing(ckpts: Checkpoints, run_dir: Path, resume: bool, unit: str) -> None:
    """A run directory that already holds checkpoints is continued only with --resume."""
    if ckpts.latest_step() is not None and not resume:
        raise ConfigError(
            f"--run-dir: {run_dir} already holds checkpoints (latest {unit} "
            f"{ckpts.latest_step()}); pass --resume to continue or choose another --run-dir"
        )


def restore_intact(ckpts: Checkpoints, like: Any, set_aside: bool = False,
                   warn: Callable[[str], None] = print) -> tuple[Any, int]:  # fmt: skip
    """(state, step) of the newest checkpoint that reads back whole, into the structure of
    `like`. A damaged one (a truncated or missing file) is named in one warning line and
    skipped; with `set_aside` (a run that writes on) it is moved to `<ckpt>.damaged/<step>`,
    so the run saves that step again. None intact: ConfigError naming the folder."""
    steps = sorted(ckpts.mngr.all_steps(), reverse=True)
    notes = []  # printed once a checkpoint reads back: with none, the error alone says it
    for step in steps:
        try:
            state = ckpts.restore(like, step)
        except Exception as e:  # orbax / tensorstore report damage with many types
            # A structure mismatch (runlog's own message) is a wrong run, not a damaged one.
            if str(e).startswith(f"{ckpts.folder}: checkpoint {step} "):
                raise
            notes.append((step, str(e) if isinstance(e, DamagedCheckpoint) else
                          e.__class__.__name__))  # fmt: skip
            continue
        for bad, why in notes:
            note = f"{ckpts.folder}/{bad}: damaged checkpoint ({why})"
            if set_aside:
                dest = ckpts.folder.with_name(ckpts.folder.name + ".damaged") / str(bad)
                dest.parent.mkdir(exist_ok=True)
                shutil.rmtree(dest, ignore_errors=True)
                (ckpts.folder / str(bad)).rename(dest)
                note += f", moved to {dest}"
            warn(f"warning: {note}; using step {step}")
        if set_aside and notes:
            ckpts.mngr.reload()
        return state, step
    raise ConfigError(
        f"{ckpts.folder}: no intact checkpoint (steps {sorted(steps)} all damaged); "
        "start the run afresh in another --run-dir"
    )


def host_metrics(metrics) -> dict[str, float]:
    return {k: float(v) for k, v in to_host(metrics).items()}


def run(loop: Loop, state):
    """Chunks until `loop.total` updates; returns the final state. A non-finite metric (or an
    `all_finite` flag of 0) raises FloatingPointError naming the kept checkpoint."""
    step = loop.step_of(state)
    bar = tqdm(total=loop.total, initial=step, desc=loop.desc, unit="upd",
               disable=not loop.progress, dynamic_ncols=True)  # fmt: skip
    n0, t0, chunks = step, time.perf_counter(), 0
    while step < loop.total:
        new_state, m = loop.chunk(state)
        m = host_metrics(m)
        finite = m.pop("all_finite", 1.0) >= 1.0 and all(math.isfinite(v) for v in m.values())
        if not finite:
            bar.close()
            kept = ("by process 0" if loop.ckpts is None else
                    f"in {loop.ckpts.folder} (latest update {loop.ckpts.latest_step()})")
            raise FloatingPointError(
                f"non-finite {loop.label} at update {step} ({m}); the last good checkpoint is "
                f"kept {kept}"
            )  # fmt: skip
        state, step = new_state, loop.step_of(new_state)
        chunks += 1
        for k, v in m.items():
            loop.writer.add_scalar(f"train/{k}", v, loop.x_of(step))
        loop.writer.flush()  # on disk now: a killed run keeps every logged step
        rate = (loop.x_of(step) - loop.x_of(n0)) / (time.perf_counter() - t0)
        bar.set_postfix(**loop.postfix(m, rate))
        bar.update(step - bar.n)
        if step % loop.eval_every == 0 or step == loop.total:
            loop.validate(step, state, bar.write)
        if step % loop.ckpt_every == 0 or step == loop.total:
            host = to_host(state)  # jax.device_get; with several processes, a collective
            if loop.ckpts is not None:
                loop.ckpts.save(step, host)
        if loop.max_chunks is not None and chunks >= loop.max_chunks:
            break
    bar.close()
    return state
