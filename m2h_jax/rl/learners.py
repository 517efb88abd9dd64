"""The learners: one small object per policy kind, declaring what the policy observes, its
network and its reward; and `LearnerSpec`, the static description of one policy's training.

    kind       policy                         observes                         reward
    quality    pi_Q (Move2Hear, near-target)   V_t, B~_t, M~_t, M''_t           quality
    nav        pi_N (Move2Hear, far-target)    V_t, B~_t, M~_t, M''_t           navigation
    novelty    Novelty (paper §4)              V_t                              novelty
    avnav      AV Navigator (supplement)       V_t, log1p |B_mix|, class         AV Navigator

"w/o vision" (Table 3) is a Move2Hear learner with `vision=False` (blank views); the
auxiliary direction head (`nav.aux_coef`) is `aux_dim=2` on pi_N or the AV Navigator.

Quality reward of pi_Q, index convention. Our episode has T actions a_0..a_{T-1} and T + 1
observations 0..T (observation 0 at reset); L^R_t is f_R's loss on observation t against M^G:
  r_t = L^R_t - L^R_{t+1}  (t = 0..T-1),   plus  -10 L^R_T  at t = T - 1,
so the return is L^R_0 - 11 L^R_T. This is the paper's equation with its t = 1..T-1 shifted to
0-based actions; the original code loses its last action to habitat's auto-reset (its final
prediction is on the T-th observation, after T - 1 moves), we keep it, and the final metric is
on observation T.

A learner's per-env memory beyond the GRU state (the AV Navigator's mixture and Stop flag,
Novelty's visit counts) is carried in `EnvCarry`'s optional fields `mix`, `stopped`, `visits`
(kept by those names so that checkpoints of earlier versions restore); the learner alone
fills and reads them.

The command line's `--learner NAME` is `LEARNERS[NAME]`, a `Recipe`: the policy learner it
trains on each task (Move2Hear: pi_Q near, pi_N far), or none for a heuristic baseline's own
f_R run. Training, the run folders, the evaluation, the agents and reproduce read every fact
about a learner from its recipe. To add a learner: subclass `Learner` (its inputs, module,
reward and, if any, memory) and add a `Recipe` to `LEARNERS`; a recipe of one's own, passed to
`training.policy.train_policy`, trains through the same driver without being listed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from m2h_jax import dsp
from m2h_jax.config import Config, PPOConfig
from m2h_jax.constants import NOOP
from m2h_jax.env import rewards
from m2h_jax.env.types import NUM_ACTIONS, EnvParams, env_params
from m2h_jax.nets import AVNavigatorPolicy, Move2HearPolicy, NetConfig, NoveltyPolicy
from m2h_jax.nets.encoders import binaural_input, monaural_input
from m2h_jax.rl import ppo

STOP = NUM_ACTIONS  # the AV Navigator's fourth action
AUX_DIM = 2  # the auxiliary head's (cos, sin) of the target's egocentric azimuth
TASKS = ("near", "far")


@dataclass(frozen=True)
class StepContext:
    """What a learner's reward reads after one env step ([N] arrays)."""

    loss_before: chex.Array  # L^R_t
    loss_after: chex.Array  # L^R_{t+1}
    nav_reward: chex.Array  # metres gained toward the target
    done: chex.Array  # [N] the episode ended with this step
    env_state: Any  # the new EnvState [N]
    memory: dict  # the learner's memory after the step
    active: chex.Array | None = None  # avnav: not stopped before this step
    stop_now: chex.Array | None = None  # avnav: Stop taken at this step


@dataclass(frozen=True)
class Learner:
    """A policy kind. Subclasses set `kind`, the module and inputs, and the reward."""

    kind: ClassVar[str]  # identifier (the module table above)
    label: ClassVar[str]  # how messages name the policy
    input_names: ClassVar[tuple[str, ...]] = ("rgb",)  # the module's arguments after h0
    n_actions: ClassVar[int] = NUM_ACTIONS
    env_reward: ClassVar[str] = "none"  # EnvParams.reward: "nav" when the reward needs it
    default_entropy: ClassVar[float] = 0.2  # paper: 0.01 for pi_Q, 0.2 otherwise
    supports_aux: ClassVar[bool] = False
    # Reads the nav section (NavConfig.for_run): every far learner, and the near ones but pi_Q.
    reads_nav: ClassVar[bool] = True
    # Its episodes must carry its memory and action filter even when another spec runs them
    # (the AV Navigator's Stop): agents.policies.Policy.episode_learner.
    own_carry: ClassVar[bool] = False
    aux_dim: int = 0  # > 0: the GRU state also regresses the target's direction (training)
    vision: bool = True  # False: blank views (Table 3, "w/o vision")

    def policy_net(self, net: NetConfig) -> NetConfig:
        return net if self.n_actions == net.n_actions else net.replace(n_actions=self.n_actions)

    def module(self, net: NetConfig) -> nn.Module:
        raise NotImplementedError

    def inputs(self, carry) -> dict:
        """The policy's observation at the carried step ([N, ...] arrays)."""
        raise NotImplementedError

    def example_inputs(self, rgb_shape: tuple[int, int]) -> dict:
        """Zero inputs [1, 1, ...] in the module's argument order (for init)."""
        h, w = rgb_shape
        return {"rgb": jnp.zeros((1, 1, h, w, 3), jnp.uint8)}

    def prepare(self, inputs: dict) -> dict:
        """The inputs with the module's parameter-free transforms applied, for `call(...,
        prepared=True)`: the PPO epochs transform their rollout once per update (none here)."""
        return inputs

    def call(self, net: NetConfig, variables, h0, inputs: dict, episode_start,
             prepared: bool = False, **kw):  # fmt: skip
        """The module applied to time-major inputs [T, N, ...] (`prepared`: from `prepare`)."""
        args = [inputs[k] for k in self.input_names]
        return self.module(net).apply(variables, h0, *args, episode_start, **kw)

    def init_memory(self, obs, env_state, banks) -> dict:
        """The learner's EnvCarry fields at an episode's start."""
        return {}

    def filter_action(self, carry, action: chex.Array) -> tuple[chex.Array, dict, dict]:
        """(the env's action, memory updates, context for the reward) before the env step."""
        return action, {}, {}

    def update_memory(self, memory: dict, obs, env_state) -> dict:
        """Memory updates after the env step."""
        return {}

    def reward(self, ctx: StepContext, terminal_coef: float) -> chex.Array:
        raise NotImplementedError

    def episode_metrics(self, carry) -> dict:
        return {}


@dataclass(frozen=True)
class Move2HearLearner(Learner):
    """E_V, E_B, E_M + GRU actor-critic on the separators' outputs (paper §3.1)."""

    input_names: ClassVar[tuple[str, ...]] = ("rgb", "bin_sep", "mono", "refined")

    def module(self, net):
        return Move2HearPolicy(net, self.aux_dim)

    def inputs(self, carry):
        return {"rgb": carry.rgb, "bin_sep": carry.sep.bin_sep, "mono": carry.sep.mono,
                "refined": carry.sep.refined}  # fmt: skip

    def example_inputs(self, rgb_shape):
        z, f, t = jnp.zeros, dsp.N_BINS, dsp.N_FRAMES
        return {**super().example_inputs(rgb_shape), "bin_sep": z((1, 1, f, t, 2)),
                "mono": z((1, 1, f, t)), "refined": z((1, 1, f, t))}  # fmt: skip

    def prepare(self, inputs):
        return {"rgb": inputs["rgb"], "bin_sep": binaural_input(inputs["bin_sep"]),
                "mono": monaural_input(inputs["mono"], inputs["refined"]), "refined": None}

    def call(self, net, variables, h0, inputs, episode_start, prepared=False, **kw):
        sg = jax.lax.stop_gradient  # the separators are frozen; f_R trains on its own loss
        refined = None if prepared else sg(inputs["refined"])
        return Move2HearPolicy(net, self.aux_dim, prepared).apply(
            variables, h0, inputs["rgb"], sg(inputs["bin_sep"]), sg(inputs["mono"]),
            refined, episode_start, **kw,
        )  # fmt: skip


@dataclass(frozen=True)
class QualityLearner(Move2HearLearner):
    """pi_Q: the quality reward on near-target episodes."""

    kind: ClassVar[str] = "quality"
    label: ClassVar[str] = "pi_Q"
    default_entropy: ClassVar[float] = 0.01
    reads_nav: ClassVar[bool] = False

    def reward(self, ctx, terminal_coef):
        return rewards.quality(ctx.loss_before, ctx.loss_after, ctx.done, terminal_coef)


@dataclass(frozen=True)
class NavLearner(Move2HearLearner):
    """pi_N: the navigation reward on far-target episodes."""

    kind: ClassVar[str] = "nav"
    label: ClassVar[str] = "pi_N"
    env_reward: ClassVar[str] = "nav"
    supports_aux: ClassVar[bool] = True

    def reward(self, ctx, terminal_coef):
        return ctx.nav_reward


@dataclass(frozen=True)
class NoveltyLearner(Learner):
    """Novelty: E_V-only policy, count reward over the episode's node visits."""

    kind: ClassVar[str] = "novelty"
    label: ClassVar[str] = "novelty"

    def module(self, net):
        return NoveltyPolicy(net)

    def inputs(self, carry):
        return {"rgb": carry.rgb}

    def init_memory(self, obs, env_state, banks):
        n = env_state.node.shape[0]
        counts = jnp.zeros((n, banks.scenes.node_mask.shape[1]), jnp.int32)
        return {"visits": counts.at[jnp.arange(n), env_state.node].set(1)}

    def update_memory(self, memory, obs, env_state):
        n = env_state.node.shape[0]
        return {"visits": memory["visits"].at[jnp.arange(n), env_state.node].add(1)}

    def reward(self, ctx, terminal_coef):
        node = ctx.env_state.node[:, None]
        return rewards.novelty(jnp.take_along_axis(ctx.memory["visits"], node, axis=1)[:, 0])


@dataclass(frozen=True)
class AVNavLearner(Learner):
    """AV Navigator: E_V + an encoder of the mixture and target class, a fourth action Stop;
    after Stop the agent holds its pose, gets no reward, and its actions are ignored."""

    kind: ClassVar[str] = "avnav"
    label: ClassVar[str] = "avnav"
    own_carry: ClassVar[bool] = True
    input_names: ClassVar[tuple[str, ...]] = ("rgb", "mix", "target_class")
    n_actions: ClassVar[int] = NUM_ACTIONS + 1
    env_reward: ClassVar[str] = "nav"
    supports_aux: ClassVar[bool] = True

    def module(self, net):
        return AVNavigatorPolicy(net, self.aux_dim)

    def inputs(self, carry):
        return {"rgb": carry.rgb, "mix": carry.mix,
                "target_class": carry.env_state.src_classes[:, 0]}  # fmt: skip

    def example_inputs(self, rgb_shape):
        z, f, t = jnp.zeros, dsp.N_BINS, dsp.N_FRAMES
        return {**super().example_inputs(rgb_shape), "mix": z((1, 1, f, t, 2)),
                "target_class": z((1, 1), jnp.int32)}  # fmt: skip

    def init_memory(self, obs, env_state, banks):
        return {"mix": obs.mix_mag, "stopped": jnp.zeros(env_state.node.shape, bool)}

    def filter_action(self, carry, action):
        active = ~carry.stopped
        stop_now = (action == STOP) & active
        env_action = jnp.where(active & ~stop_now, action, NOOP)
        return env_action, {"stopped": carry.stopped | stop_now}, {"active": active,
                                                                   "stop_now": stop_now}

    def update_memory(self, memory, obs, env_state):
        return {"mix": obs.mix_mag}

    def reward(self, ctx, terminal_coef):
        at_target = ctx.env_state.node == ctx.env_state.src_nodes[:, 0]
        return rewards.av_navigator(ctx.nav_reward, ctx.active, ctx.stop_now, at_target)

    def episode_metrics(self, carry):
        es = carry.env_state
        return {"success": jnp.mean(carry.stopped & (es.node == es.src_nodes[:, 0]))}


@dataclass(frozen=True)
class Recipe:
    """What one `--learner` name trains: an entry of `LEARNERS` (or a user's own, passed to
    training.policy.train_policy). `near` / `far`: the policy learner of each task (None: the
    task has none); a recipe with neither is a heuristic baseline's own f_R run (the agent
    of the same name, m2h_jax.agents.policies.HEURISTICS). `baseline_in`: the tasks whose
    evaluation tables list it among the baselines (paper §4)."""

    name: str
    near: type[Learner] | None = None
    far: type[Learner] | None = None
    vision: bool = True  # False: blank views (Table 3, "w/o vision")
    baseline_in: tuple[str, ...] = ()
    # The --learner default: its run folders carry no learner name (runs/<env>-<preset>-...).
    default: bool = False
    # Its finished runs end with the table against Stand In-Place and Random (far: the
    # composite with its near run's pi_Q; training.final_table).
    final_table: bool = False
    note: str = ""  # what it trains, for the command line's help

    @property
    def trains_policy(self) -> bool:
        return self.near is not None or self.far is not None

    def tasks(self) -> tuple[str, ...]:
        """The tasks it trains on: those with a policy, or a baseline's tables."""
        if not self.trains_policy:
            return self.baseline_in
        return tuple(t for t in TASKS if self._cls(t) is not None)

    def _cls(self, task: str) -> type[Learner] | None:
        return self.near if task == "near" else self.far

    def learner(self, task: str, aux_dim: int = 0) -> Learner:
        """Its policy learner on `task` (an auxiliary head of `aux_dim` where it has one)."""
        cls = self._cls(task)
        if cls is None:
            raise ValueError(f"learner {self.name}: no {task}-target policy")
        return cls(aux_dim=aux_dim if cls.supports_aux else 0, vision=self.vision)

    def reads_nav(self, task: str) -> bool:
        """Whether its `task` runs read the nav section (NavConfig.for_run)."""
        cls = self._cls(task)
        return cls is not None and cls.reads_nav

    def run_name(self, env: str) -> str:
        """Its run folder's name before the preset (runs.policy_run_dir)."""
        return env if self.default else f"{self.name}-{env}"

    def hash_extra(self, env: str) -> str:
        """What its run folder's hash adds to the config (runs.policy_run_dir)."""
        return env if self.default else f"{env}/{self.name}"

    @property
    def train_flag(self) -> str:
        """The train command's flag that names it (none for the default)."""
        return "" if self.default else f" --learner {self.name}"


def _baseline(name: str, tasks: tuple[str, ...] = TASKS) -> Recipe:
    only = "" if tasks == TASKS else f", {'/'.join(tasks)}-target only"
    return Recipe(name, baseline_in=tasks, note=f"its own f_R (a heuristic baseline{only})")


# In the order of the paper's tables (baselines first; Move2Hear, then its ablation).
LEARNERS: dict[str, Recipe] = {r.name: r for r in (
    _baseline("stand"), _baseline("rotate"), _baseline("doa", ("near",)), _baseline("random"),
    _baseline("proximity"),
    Recipe("novelty", NoveltyLearner, NoveltyLearner, baseline_in=TASKS,
           note="count reward 1/sqrt(n(s)), vision only, with its own f_R"),
    Recipe("avnav", AVNavLearner, AVNavLearner, baseline_in=("far",),
           note="mixture + class, Stop action, navigation reward, with its own f_R"),
    Recipe("move2hear", QualityLearner, NavLearner, default=True, final_table=True,
           note="pi_Q near or pi_N far, and f_R (the default)"),
    Recipe("novision", QualityLearner, NavLearner, vision=False,
           note="Move2Hear with blank views (Table 3's ablation)"),
)}  # fmt: skip
MOVE2HEAR = LEARNERS["move2hear"]  # the paper's: pi_Q near, pi_N far


def baselines(task: str, learned: bool) -> tuple[Recipe, ...]:
    """The baselines of `task`'s tables in table order: the learned ones (a policy of their
    own) or the heuristic ones (their own f_R only)."""
    return tuple(r for r in LEARNERS.values()
                 if task in r.baseline_in and r.trains_policy == learned)  # fmt: skip


# --------------------------------------------------------------------------------------------
# Static specification
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LearnerSpec:
    """Static description of one policy's training (hashable: it fixes shapes and loops).

    `ppo` is the config section itself; `entropy_coef`, `lr` and `aux_coef` are this
    learner's resolved values of the options that differ between pi_Q and the far learners.
    """

    net: NetConfig
    env: EnvParams
    learner: Learner
    ppo: PPOConfig
    entropy_coef: float
    lr: float
    aux_coef: float = 0.0

    def __post_init__(self) -> None:
        assert self.env.max_steps % self.ppo.rollout == 0, "episodes must end at rollout ends"

    @property
    def kind(self) -> str:
        return self.learner.kind

    @property
    def num_envs(self) -> int:
        return self.ppo.num_envs

    @property
    def rollout(self) -> int:
        return self.ppo.rollout

    @property
    def policy_net(self) -> NetConfig:
        """The policy's NetConfig (the AV Navigator has a fourth action, Stop)."""
        return self.learner.policy_net(self.net)

    @property
    def aux_dim(self) -> int:
        return self.learner.aux_dim

    @property
    def refiner_examples(self) -> int:
        return self.ppo.cycle * (self.ppo.rollout + 1) * self.ppo.num_envs

    @property
    def refiner_pass(self) -> int:
        return self.ppo.refiner_batch or self.refiner_examples

    def with_env(self, **kw) -> LearnerSpec:
        return dataclasses.replace(self, env=self.env.replace(**kw))


def spec_from_config(
    cfg: Config, task: Literal["near", "far"], net: NetConfig, learner: Recipe = MOVE2HEAR
) -> LearnerSpec:
    """pi_Q trains on near-target episodes, pi_N on far-target ones (paper §3.2); the learned
    baselines (novelty, avnav) on the task's episodes; novision is Move2Hear with blank views
    (the paper's Table 3 ablation "w/o vision"). A heuristic baseline's f_R run reads
    Move2Hear's spec (training.baseline_refiner)."""
    p = cfg.ppo
    nav = cfg.nav.for_run(task, learner.reads_nav(task))  # what this run reads of the options
    cls = type(learner.learner(task))
    # Paper: 0.01 for pi_Q, 0.2 for pi_N; ppo.entropy_coef sets both, nav.entropy_coef pi_N's.
    ent = p.entropy_coef if p.entropy_coef is not None else cls.default_entropy
    if nav.entropy_coef is not None:
        ent = nav.entropy_coef
    aux = nav.aux_coef if cls.supports_aux else 0.0
    lr = nav.lr if nav.lr is not None else p.lr
    return LearnerSpec(
        net=net, env=env_params(cfg, task, reward=cls.env_reward), ppo=p, entropy_coef=ent,
        lr=lr, aux_coef=aux, learner=learner.learner(task, AUX_DIM if aux > 0 else 0),
    )  # fmt: skip


def training_spec(cfg: Config, spec: LearnerSpec) -> LearnerSpec:
    """The spec that training episodes are drawn with: far-target starts within
    `nav.start_range` of every source when it is set (a curriculum of closer starts),
    else `spec` itself. Validation and evaluation keep `spec`, the world's range."""
    r = cfg.nav.start_range
    if spec.env.task != "far" or r is None:
        return spec
    return spec.with_env(far_start_range=tuple(r))


def policy_optimizer(spec: LearnerSpec) -> optax.GradientTransformation:
    p = spec.ppo
    steps = p.updates * p.epochs * p.minibatches if p.linear_decay else None
    return ppo.make_optimizer(spec.lr, p.adam_eps, p.max_grad_norm, steps)
