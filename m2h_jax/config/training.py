"""Config sections of training: passive pretraining, PPO with cyclic f_R
training, the far learners' research options, and the policies' evaluation (DESIGN §6-7)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

from m2h_jax.errors import require as _require

# Field metadata of a key that leaves the training math alone (cadences, sample counts,
# evaluation settings): `--resume` accepts a change of it (runs.check_resume); every other key
# changes the math, `ppo.updates` too (it sets the lr decay).
FREE = {"math": False}


@dataclass(frozen=True)
class PretrainConfig:
    """Passive pretraining of f_B and f_M (paper supplement; Adam 5e-4, eps 1e-5, batch 64)."""

    steps: int = 3000
    batch_size: int = 64
    lr: float = 5e-4
    adam_eps: float = 1e-5
    chunk: int = 25  # updates per jitted call (one progress-bar tick)
    eval_every: int = field(default=250, metadata=FREE)
    # val batches per validation; 0: no validation (benchmarks, tests), `val` stays empty
    eval_batches: int = field(default=4, metadata=FREE)
    ckpt_every: int = field(default=500, metadata=FREE)
    num_sources: int = 2
    # Share of each batch with the agent on the target's node, the near-target start (ours;
    # paper: 0, agent and sources placed at random). The rest are placed at random.
    near_fraction: float = 0.0
    # Where that share stands: 0, on the target's node; r > 0, at any node within r m
    # geodesic of the target (the poses a near-target agent listens from, not its start alone).
    # r = 2 was measured at mini and rejected (docs/calibration.md, M1): f_M falls below the
    # mixture within 1 m and the oracle does not rise.
    near_radius: float = field(default=0.0, metadata={"hash": "omit_default"})
    # L_M's gradient stops at f_B's output: f_B learns from L_B alone, f_M from L_M alone
    # (**orig** passive_trainer detaches f_B's masks before f_M; the paper is silent). Measured
    # on val against L_M also training f_B, as every run before this field did (False): the
    # same calibration statistics within their noise (docs/calibration.md, E11 against E9).
    detach_binaural: bool = field(default=True, metadata={"hash": "omit_legacy", "legacy": False})
    seed: int = 0
    # val examples drawn as PNG and written as WAV at the end
    samples: int = field(default=4, metadata=FREE)

    def __post_init__(self) -> None:
        _require(self.steps >= 1, "steps", "must be >= 1")
        _require(self.batch_size >= 2, "batch_size", "must be >= 2 (BatchNorm statistics)")
        _require(self.lr > 0, "lr", "must be > 0")
        _require(self.adam_eps > 0, "adam_eps", "must be > 0")
        _require(self.chunk >= 1, "chunk", "must be >= 1")
        _require(0.0 <= self.near_fraction <= 1.0, "near_fraction", "must be in [0, 1]")
        _require(0.0 <= self.near_radius <= 4.0, "near_radius", "must be in [0, 4] m")
        for name in ("steps", "eval_every", "ckpt_every"):
            _require(
                getattr(self, name) % self.chunk == 0,
                name,
                f"must be a multiple of chunk ({self.chunk})",
            )
        _require(self.eval_every >= 1, "eval_every", "must be >= 1")
        _require(self.eval_batches >= 0, "eval_batches", "must be >= 0 (0: no validation)")
        _require(self.ckpt_every >= 1, "ckpt_every", "must be >= 1")
        _require(self.num_sources in (2, 3), "num_sources", "must be 2 or 3")
        _require(0 <= self.samples <= 16, "samples", "must be in [0, 16]")


@dataclass(frozen=True)
class PPOConfig:
    """Policy training: PPO with cyclic f_R training (paper §3.3, supplement; DESIGN §7).

    Units: an *update* is one rollout of `rollout` steps over `num_envs` envs followed by one
    PPO update of the policy; a *cycle* is `cycle` (U) updates followed by U refiner updates on
    the cycle's stored rollouts (**orig**). A jitted chunk runs `chunk_cycles` cycles.
    """

    num_envs: int = 16
    rollout: int = 20  # paper: trajectory rollouts of 20 steps
    near_steps: int = 20  # T, near-target (paper)
    far_steps: int = 100  # T, far-target (paper)
    num_sources: int = 2
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.1  # orig clip_param
    clip_value_loss: bool = True  # orig (habitat PPO)
    normalize_advantage: bool = True  # orig
    epochs: int = 4
    minibatches: int = 1  # orig num_mini_batch; splits the env axis (GRU sequences kept whole)
    value_coef: float = 0.5
    # None: 0.01 for pi_Q, 0.2 for pi_N (paper supplement); a value applies to every policy
    entropy_coef: float | None = None
    lr: float = 1e-4
    refiner_lr: float = 5e-4
    adam_eps: float = 1e-5
    max_grad_norm: float = 0.5
    linear_decay: bool = True  # orig: lr and clip decay linearly to 0 over `updates`
    cycle: int = 6  # U
    refiner_epochs: int = 4  # orig (ppo_epoch): passes over the cycle's rollouts per update
    refiner_minibatches: int = 1  # orig num_mini_batch
    # 0: every stored step (orig); n > 0: each pass uses a random n of them (CPU budgets)
    refiner_batch: int = 0
    reward: Literal["l1", "nmse"] = "l1"  # L^R: paper L1, or orig normalized MSE
    terminal_coef: float = 10.0  # the -10 L^R_T term
    updates: int = 600  # PPO updates in total (env steps = updates * rollout * num_envs)
    chunk_cycles: int = 1  # cycles per jitted call
    eval_every: int = field(default=60, metadata=FREE)  # updates between val evaluations
    ckpt_every: int = field(default=60, metadata=FREE)  # updates between checkpoints
    seed: int = 0

    @property
    def chunk_updates(self) -> int:
        return self.cycle * self.chunk_cycles

    def __post_init__(self) -> None:
        _require(self.num_envs >= 2, "num_envs", "must be >= 2 (BatchNorm statistics of f_R)")
        _require(self.rollout >= 1, "rollout", "must be >= 1")
        for name in ("near_steps", "far_steps"):
            _require(
                getattr(self, name) % self.rollout == 0,
                name,
                f"must be a multiple of rollout ({self.rollout}): episodes end at rollout ends",
            )
        _require(self.num_sources in (2, 3), "num_sources", "must be 2 or 3")
        _require(0 < self.gamma <= 1, "gamma", "must be in (0, 1]")
        _require(0 <= self.gae_lambda <= 1, "gae_lambda", "must be in [0, 1]")
        _require(0 < self.clip < 1, "clip", "must be in (0, 1)")
        _require(self.epochs >= 1, "epochs", "must be >= 1")
        _require(self.minibatches >= 1, "minibatches", "must be >= 1")
        _require(
            self.num_envs % self.minibatches == 0,
            "minibatches",
            f"must divide num_envs ({self.num_envs})",
        )
        _require(self.value_coef >= 0, "value_coef", "must be >= 0")
        _require(self.entropy_coef is None or self.entropy_coef >= 0, "entropy_coef",
                 "must be >= 0 (or null: the paper's value)")  # fmt: skip
        for name in ("lr", "refiner_lr", "adam_eps", "max_grad_norm"):
            _require(getattr(self, name) > 0, name, "must be > 0")
        _require(self.cycle >= 1, "cycle", "must be >= 1")
        _require(self.refiner_epochs >= 1, "refiner_epochs", "must be >= 1")
        _require(self.refiner_minibatches >= 1, "refiner_minibatches", "must be >= 1")
        _require(self.refiner_batch >= 0, "refiner_batch", "must be >= 0")
        _require(self.terminal_coef >= 0, "terminal_coef", "must be >= 0")
        _require(self.chunk_cycles >= 1, "chunk_cycles", "must be >= 1")
        for name in ("updates", "eval_every", "ckpt_every"):
            v = getattr(self, name)
            _require(
                v >= 1 and v % self.chunk_updates == 0,
                name,
                f"must be a positive multiple of cycle * chunk_cycles ({self.chunk_updates})",
            )


@dataclass(frozen=True)
class NavConfig:
    """Research options of the far-target learners (not in the paper; docs/results/history.md,
    rounds 3-8).

    One rule says which runs read each option (`scope`): "far" options are read by far-target
    runs only; "learners" options also by the near-target learned baselines (Novelty), never by
    pi_Q. A run's folder hashes exactly the options it reads (`for_run`), and only those that
    differ from their defaults, so runs trained before an option existed keep their folders.
    The keys were `ppo.nav_<name>` before they had a section; those spellings stay accepted
    (ALIASES).
    """

    # pi_N's (and the other learners') own entropy coefficient; wins over ppo.entropy_coef.
    entropy_coef: float | None = field(default=None, metadata={"scope": "learners"})
    # Far-target training starts within this range (m) of every source; unset: the world's
    # far_start_range. Validation and evaluation always use the world's range, so a run
    # trained on closer starts (a curriculum where the direction cue exists) is judged on the
    # task itself.
    start_range: tuple[float, float] | None = field(default=None, metadata={"scope": "far"})
    # > 0: pi_N (and the AV Navigator) also learn to predict the target's egocentric
    # direction (cos, sin) from their GRU state, weighted by this in the PPO loss: a
    # training-only goal descriptor (privileged: the simulator's geometry), never an input.
    # 0: the paper.
    aux_coef: float = field(default=0.0, metadata={"scope": "far"})
    # A far-target run directory: pi_N (or the far learner) and its f_R start from that
    # run's latest checkpoint instead of random weights; Adam, the update count and the
    # linear lr decay start afresh (a warm start: a curriculum's next stage, or more updates
    # for a finished run). The path is part of this run's hash.
    init_from: str | None = field(default=None, metadata={"scope": "far"})
    # pi_N's (and the other learners') own policy learning rate; unset: ppo.lr (the paper's
    # 1e-4 for every policy).
    lr: float | None = field(default=None, metadata={"scope": "learners"})

    def __post_init__(self) -> None:
        _require(self.aux_coef >= 0, "aux_coef", "must be >= 0 (0: no auxiliary head)")
        _require(self.entropy_coef is None or self.entropy_coef >= 0, "entropy_coef",
                 "must be >= 0 (or null: the paper's value)")  # fmt: skip
        if self.start_range is not None:
            lo, hi = self.start_range
            _require(0 <= lo <= hi, "start_range", "must satisfy 0 <= lo <= hi (or null)")
        _require(self.lr is None or self.lr > 0, "lr", "must be > 0 (or null: ppo.lr)")

    def for_run(self, env: str, reads: bool) -> NavConfig:
        """The options a run of `env` reads, the others at their defaults. `reads`: whether
        its learner reads the section at all (rl.learners.Recipe.reads_nav: not pi_Q, not a
        heuristic baseline's f_R run); far-target runs then read every option, near-target
        ones the "learners" options."""
        if not reads:
            return NavConfig()
        keep = lambda f: env == "far" or f.metadata["scope"] == "learners"
        return dataclasses.replace(self, **{f.name: f.default for f in dataclasses.fields(self)
                                            if not keep(f)})  # fmt: skip


ALIASES = {f"ppo.nav_{f.name}": f"nav.{f.name}" for f in dataclasses.fields(NavConfig)}
"""Earlier spellings of config keys, still accepted (in YAML files and --set)."""


@dataclass(frozen=True)
class PolicyEvalConfig:
    """Evaluation of the policies on the val split (curves during training, the final table)."""

    # Every field evaluates the policies; none changes what training does (FREE).
    episodes: int = field(default=64, metadata=FREE)  # val episodes per evaluation
    final_episodes: int = field(default=128, metadata=FREE)  # val episodes of the final table
    # argmax actions instead of sampling (orig samples)
    deterministic: bool = field(default=False, metadata=FREE)
    switch_step: int = field(default=80, metadata=FREE)  # T_N of the far-target composite (paper)
    # Refiner updates that adapt each baseline's own f_R (initialised from Move2Hear's) on its
    # own trajectories before the final table (paper: every agent trains its own f_R).
    baseline_refiner_updates: int = field(default=24, metadata=FREE)
    seed: int = field(default=12345, metadata=FREE)

    def __post_init__(self) -> None:
        _require(self.episodes >= 1, "episodes", "must be >= 1")
        _require(self.final_episodes >= 1, "final_episodes", "must be >= 1")
        _require(self.switch_step >= 0, "switch_step", "must be >= 0")
        _require(self.baseline_refiner_updates >= 0, "baseline_refiner_updates", "must be >= 0")
