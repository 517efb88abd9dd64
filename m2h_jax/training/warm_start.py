"""A policy run's weights (the tree a publication keeps and a warm start reads) and the warm
start itself: `nav.init_from` names a far-target run whose latest policy and f_R weights a
new run starts from (its Adam states, update count and lr decay start afresh)."""

from __future__ import annotations

from pathlib import Path

from m2h_jax import published
from m2h_jax.config import ConfigError, NavConfig, key_name
from m2h_jax.rl.learners import Recipe
from m2h_jax.runlog import Checkpoints
from m2h_jax.training import loop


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


def source(nav: NavConfig, task: str, learner: Recipe) -> Path | None:
    """The run `nav.init_from` names, for the runs that read it (far-target ones)."""
    init_from = nav.for_run(task, learner.reads_nav(task)).init_from
    return None if init_from is None else Path(init_from)


def _has_checkpoint(run_dir: Path) -> bool:
    ckpt = Path(run_dir) / "ckpt"
    return ckpt.is_dir() and any(p.name.isdigit() for p in ckpt.iterdir())


def check_source(run_dir: Path) -> None:
    """`nav.init_from` must name a run directory holding a checkpoint, or a published run
    (checked before any work; creates nothing)."""
    if _has_checkpoint(run_dir):
        return
    if published.open_published(run_dir, None) is None:
        raise ConfigError(
            f"{key_name('nav.init_from')}: {run_dir} holds no checkpoint (expected "
            "a far-target run directory with ckpt/ inside, or a published one; train that "
            "run first)"
        )


def warm_start(state, run_dir: Path):
    """`state` with the policy's and f_R's weights (and f_R's BatchNorm statistics) of the
    latest checkpoint in run directory `run_dir` (nav.init_from), or of its publication;
    Adam states, the update count and the env carry stay `state`'s own, so the new run
    starts its schedule afresh."""
    check_source(run_dir)
    like = policy_weights(state)
    pub = None if _has_checkpoint(run_dir) else published.open_published(run_dir, None)
    try:
        if pub is not None:
            got = published.load_published_weights(pub, like)
            step, run_dir = int(got["update"]), pub
        else:
            ckpts = Checkpoints(Path(run_dir) / "ckpt")
            try:
                like.pop("update")
                got, step = loop.restore_intact(ckpts, like)
            finally:
                ckpts.close()
    except ConfigError:  # no intact checkpoint: named as such
        raise
    except ValueError as e:
        raise ConfigError(
            f"{key_name('nav.init_from')}: {run_dir}'s networks do not match this run's ({e}); "
            f"the nets.* settings and {key_name('nav.aux_coef')} (> 0 or not) must agree"
        ) from e
    print(f"warm start: policy and f_R weights from update {step} of {run_dir}")
    got.pop("update", None)
    return with_weights(state, got)
