"""Agents for evaluation: a trained policy (pi_Q, Novelty, the AV Navigator, a user's own), the
far-target composite (pi_N for the first T_N steps, then pi_Q; paper §3.2), the heuristic
baselines of m2h_jax.agents.heuristics (Stand In-Place, Random, Rotate In-Place, DoA,
Proximity Prior, paper §4; Move Forward, supp. AV navigation), and the privileged `OracleNav`
bound: the composite with pi_N replaced by the shortest path to the target. Pure functions
over batched envs, usable inside jit.

An agent acts on the carried observation: `agent.act(key, params, memory, carry, t, banks) ->
(action [N], memory)`; `memory` is its per-env state (a dict: GRU states of learned policies,
DoA's phase); `banks` gives the heuristics the scene graph. Stand In-Place outputs NOOP (-1),
which the env's transition treats as neither a move nor a turn, so the pose stays; f_A still
runs every step. Agents are frozen dataclasses: static arguments of the jitted episodes.

Learned agents take their learners from a recipe of m2h_jax.rl.learners.LEARNERS (its
inputs and network per task). Adding a heuristic: a function in heuristics.py and a small
`Heuristic` subclass listed in `HEURISTICS`; its `id` names it in tables (report.names).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import ClassVar

import chex
import jax
import jax.numpy as jnp

from m2h_jax.agents import heuristics
from m2h_jax.agents.heuristics import NOOP
from m2h_jax.config import PolicyEvalConfig
from m2h_jax.env.types import NUM_ACTIONS, Banks, EnvState
from m2h_jax.nets import NetConfig
from m2h_jax.rl import ppo
from m2h_jax.rl.learners import MOVE2HEAR, Learner, Recipe
from m2h_jax.rl.rollout import EnvCarry, initial_gru_state, policy_step

SWITCH_STEP = PolicyEvalConfig().switch_step  # T_N's default: the policy_eval section's


@dataclass(frozen=True)
class Agent:
    """An evaluated agent (static: a jit and cache key). `params` of `act` holds one
    parameter set per name in `policies` ({} for a heuristic)."""

    net: NetConfig
    ID: ClassVar[str] = ""

    @property
    def id(self) -> str:
        """Its identifier: tables look its display name up (m2h_jax.report.names)."""
        return self.ID

    @property
    def policies(self) -> tuple[str, ...]:
        return ()

    def learner(self, name: str) -> Learner:
        """The learner that trained one of `policies` (its inputs and network)."""
        raise KeyError(f"{type(self).__name__} has no policy {name!r}")

    @property
    def policy_net(self) -> NetConfig:
        """The NetConfig of its policies (the AV Navigator's has a fourth action, Stop)."""
        return self.learner(self.policies[0]).policy_net(self.net) if self.policies else self.net

    def init_memory(self, n: int) -> dict:
        """Per-env memory at an episode's start: zero GRU states of its policies."""
        return {p: initial_gru_state(self.net, n) for p in self.policies}

    def act(self, key: chex.PRNGKey, params: dict, memory: dict, carry: EnvCarry,
            t: chex.Array, banks: Banks) -> tuple[chex.Array, dict]:  # fmt: skip
        """Actions [N] for the current observation at episode step t, and the new memory."""
        raise NotImplementedError

    def episode_learner(self, learner: Learner) -> Learner:
        """The learner whose carry (memory, action filter) its episodes need, given the one of
        the spec they run under."""
        return learner


def _policy_actions(agent: Agent, key: chex.PRNGKey, params: dict, memory: dict,
                    carry: EnvCarry, deterministic: bool) -> tuple[dict, dict]:  # fmt: skip
    """Every policy's actions on the carried observation and its new GRU state: every policy
    observes every step (its GRU keeps up), whichever acts."""
    actions, new = {}, {}
    keys = jax.random.split(key, len(agent.policies))
    for k, name in zip(keys, agent.policies, strict=True):
        c = carry.replace(h=memory[name])
        h, logits, _ = policy_step(agent.learner(name), agent.policy_net, params[name], c)
        actions[name], _ = ppo.sample_action(k, logits, deterministic)
        new[name] = h
    return actions, new


@dataclass(frozen=True)
class Policy(Agent):
    """One trained policy ("pi"): `recipe`'s learner on `task` (pi_Q for Move2Hear near)."""

    recipe: Recipe = MOVE2HEAR
    task: str = "near"
    deterministic: bool = False

    @property
    def id(self) -> str:
        return self.recipe.name

    @property
    def policies(self) -> tuple[str, ...]:
        return ("pi",)

    def learner(self, name: str) -> Learner:
        return self.recipe.learner(self.task)

    def act(self, key, params, memory, carry, t, banks):
        actions, new = _policy_actions(self, key, params, memory, carry, self.deterministic)
        return actions["pi"], new

    def episode_learner(self, learner: Learner) -> Learner:
        own = self.learner("pi")
        if not own.own_carry or isinstance(learner, type(own)):
            return learner
        return replace(own, vision=learner.vision)


@dataclass(frozen=True)
class Composite(Agent):
    """The far-target composite (paper §3.2): `recipe`'s pi_N for the first `switch_step`
    (T_N) steps, then its pi_Q."""

    recipe: Recipe = MOVE2HEAR
    switch_step: int = SWITCH_STEP
    deterministic: bool = False
    ID: ClassVar[str] = "composite"

    @property
    def policies(self) -> tuple[str, ...]:
        return ("pi_N", "pi_Q")

    def learner(self, name: str) -> Learner:
        return self.recipe.learner("far" if name == "pi_N" else "near")

    def act(self, key, params, memory, carry, t, banks):
        a, new = _policy_actions(self, key, params, memory, carry, self.deterministic)
        return jnp.where(t < self.switch_step, a["pi_N"], a["pi_Q"]), new


@dataclass(frozen=True)
class OracleNav(Composite):
    """The composite with pi_N's actions replaced by the shortest path to the target
    (privileged: the bound a better pi_N could reach), then the same pi_Q."""

    ID: ClassVar[str] = "oracle_nav"

    @property
    def policies(self) -> tuple[str, ...]:
        return ("pi_Q",)

    def act(self, key, params, memory, carry, t, banks):
        a, new = _policy_actions(self, key, params, memory, carry, self.deterministic)
        nav = heuristics.shortest_path(carry.env_state, banks)
        return jnp.where(t < self.switch_step, nav, a["pi_Q"]), new


@dataclass(frozen=True)
class Heuristic(Agent):
    """A baseline without parameters: it reads only `carry.env_state` (and `banks`), so a
    carry with placeholder observation fields serves it."""

    def act(self, key, params, memory, carry, t, banks):
        return self.rule(key, memory, carry.env_state, banks)

    def rule(self, key: chex.PRNGKey, memory: dict, state: EnvState,
             banks: Banks) -> tuple[chex.Array, dict]:  # fmt: skip
        """Actions [N] from the env state alone, and the new memory."""
        raise NotImplementedError


@dataclass(frozen=True)
class Stand(Heuristic):
    ID: ClassVar[str] = "stand"

    def rule(self, key, memory, state, banks):
        return jnp.full(state.node.shape, NOOP, jnp.int32), memory


@dataclass(frozen=True)
class RandomActions(Heuristic):
    ID: ClassVar[str] = "random"

    def rule(self, key, memory, state, banks):
        return jax.random.randint(key, state.node.shape, 0, NUM_ACTIONS).astype(jnp.int32), memory


@dataclass(frozen=True)
class Rotate(Heuristic):
    ID: ClassVar[str] = "rotate"

    def rule(self, key, memory, state, banks):
        return heuristics.rotate(state, banks), memory


@dataclass(frozen=True)
class DoA(Heuristic):
    ID: ClassVar[str] = "doa"

    def init_memory(self, n: int) -> dict:
        return heuristics.doa_init_memory(n)

    def rule(self, key, memory, state, banks):
        return heuristics.doa(state, banks, memory)


@dataclass(frozen=True)
class Proximity(Heuristic):
    """Proximity Prior: random within `radius` m of the target (paper: 2 m, selected via
    validation; oracle distance)."""

    radius: float = 2.0
    ID: ClassVar[str] = "proximity"

    def rule(self, key, memory, state, banks):
        return heuristics.proximity(key, state, banks, self.radius), memory


@dataclass(frozen=True)
class MoveForward(Heuristic):
    ID: ClassVar[str] = "forward"

    def rule(self, key, memory, state, banks):
        return heuristics.move_forward(state, banks), memory


HEURISTICS: dict[str, type[Heuristic]] = {
    c.ID: c for c in (Stand, RandomActions, Rotate, DoA, Proximity, MoveForward)
}


def heuristic(name: str, net: NetConfig) -> Heuristic:
    """The heuristic agent `name` (a key of HEURISTICS; ValueError otherwise)."""
    if name not in HEURISTICS:
        raise ValueError(f"not a heuristic agent: {name!r} (known: {', '.join(HEURISTICS)})")
    return HEURISTICS[name](net)
