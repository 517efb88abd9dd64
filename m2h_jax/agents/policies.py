"""Agents for evaluation: the learned Move2Hear policy (pi_Q), the far-target composite
(pi_N for the first T_N steps, then pi_Q; paper §3.2), the Stand In-Place and Random baselines
and the heuristic baselines of m2h_jax.agents.heuristics (Rotate In-Place, DoA, Proximity Prior,
paper §4; Move Forward, supp. AV navigation), and the privileged `oracle_nav` bound: the
composite with pi_N replaced by the shortest path to the target. Pure functions over batched
envs, usable inside jit.

An agent acts on the carried observation: `act(agent, key, params, memory, carry, t, banks) ->
(action [N], memory)`; `memory` is the agent's per-env state (a dict: GRU states of learned
policies, DoA's phase); `banks` gives the heuristics the scene graph. Stand In-Place outputs
NOOP (-1), which the env's transition treats as neither a move nor a turn, so the pose stays;
f_A still runs every step.

Adding a kind: list it in AgentKind and `describe`; a learned one names its parameter sets in
`Agent.policies` (and its step in `_learned_actions`), a heuristic one gets a branch in
`heuristic_actions` (and its memory in `init_memory`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import chex
import jax
import jax.numpy as jnp

from m2h_jax.agents import heuristics
from m2h_jax.agents.heuristics import NOOP
from m2h_jax.env.types import NUM_ACTIONS, Banks, EnvState
from m2h_jax.nets import NetConfig
from m2h_jax.rl import ppo
from m2h_jax.rl.learners import Kind, Learner, make_learner
from m2h_jax.rl.rollout import EnvCarry, initial_gru_state, policy_step

AgentKind = Literal[
    "move2hear", "composite", "novelty", "avnav", "stand", "random", "rotate", "doa", "proximity",
    "forward", "oracle_nav",
]
HEURISTIC_KINDS = ("stand", "random", "rotate", "doa", "proximity", "forward")
LEARNED_KINDS = ("move2hear", "composite", "novelty", "avnav", "oracle_nav")


@dataclass(frozen=True)
class Agent:
    """Static agent description. `params`: {"pi": ...} (move2hear) or {"pi_N", "pi_Q"}
    (composite), {"pi_Q"} (oracle_nav); heuristic baselines take no parameters (pass {}).
    `radius`: Proximity Prior's circle around the target (m; paper: 2 m, selected via
    validation)."""

    kind: AgentKind
    net: NetConfig
    switch_step: int = 80  # T_N
    deterministic: bool = False
    radius: float = 2.0

    @property
    def policies(self) -> tuple[str, ...]:
        if self.kind in LEARNED_KINDS:
            return {"composite": ("pi_N", "pi_Q"), "oracle_nav": ("pi_Q",)}.get(self.kind, ("pi",))
        return ()

    def policy_kind(self, name: str) -> Kind:
        """The learner kind (m2h_jax.rl.learners) of one of `policies`."""
        if self.kind in ("composite", "oracle_nav"):
            return "nav" if name == "pi_N" else "quality"
        return {"move2hear": "quality"}.get(self.kind, self.kind)  # type: ignore[return-value]

    def learner(self, name: str) -> Learner:
        """The learner that trained one of `policies` (its inputs and network)."""
        return make_learner(self.policy_kind(name))

    @property
    def policy_net(self) -> NetConfig:
        """The NetConfig of its policies (the AV Navigator's has a fourth action, Stop)."""
        return self.learner(self.policies[0]).policy_net(self.net) if self.policies else self.net


def init_memory(agent: Agent, n: int) -> dict:
    """Per-env memory at an episode's start: zero GRU states of learned policies, DoA's phase."""
    memory = {p: initial_gru_state(agent.net, n) for p in agent.policies}
    if agent.kind == "doa":
        memory.update(heuristics.doa_init_memory(n))
    return memory


def act(
    agent: Agent,
    key: chex.PRNGKey,
    params: dict,
    memory: dict,
    carry: EnvCarry,
    t: chex.Array,
    banks: Banks,
) -> tuple[chex.Array, dict]:
    """Actions [N] for the current observation at episode step t, and the new memory.

    Heuristic kinds read only `carry.env_state` (and `banks`), so a carry with placeholder
    observation fields serves them."""
    if agent.kind in HEURISTIC_KINDS:
        return heuristic_actions(agent, key, memory, carry.env_state, banks)
    action, memory = _learned_actions(agent, key, params, memory, carry, t)
    if agent.kind == "oracle_nav":  # the composite with pi_N's actions replaced
        nav = heuristics.shortest_path(carry.env_state, banks)
        action = jnp.where(t < agent.switch_step, nav, action)
    return action, memory


def heuristic_actions(
    agent: Agent, key: chex.PRNGKey, memory: dict, state: EnvState, banks: Banks
) -> tuple[chex.Array, dict]:
    """Actions [N] of a heuristic agent from the env state alone (and its new memory)."""
    n = state.node.shape[0]
    if agent.kind == "stand":
        return jnp.full((n,), NOOP, jnp.int32), memory
    if agent.kind == "random":
        return jax.random.randint(key, (n,), 0, NUM_ACTIONS).astype(jnp.int32), memory
    if agent.kind == "rotate":
        return heuristics.rotate(state, banks), memory
    if agent.kind == "doa":
        return heuristics.doa(state, banks, memory)
    if agent.kind == "proximity":
        return heuristics.proximity(key, state, banks, agent.radius), memory
    if agent.kind == "forward":
        return heuristics.move_forward(state, banks), memory
    raise ValueError(f"not a heuristic agent kind: {agent.kind!r}")


def _learned_actions(
    agent: Agent, key: chex.PRNGKey, params: dict, memory: dict, carry: EnvCarry, t: chex.Array
) -> tuple[chex.Array, dict]:
    if agent.kind not in LEARNED_KINDS:
        raise ValueError(f"unknown agent kind: {agent.kind!r}")
    actions, new = {}, {}
    keys = jax.random.split(key, len(agent.policies))
    for k, name in zip(keys, agent.policies, strict=True):
        # Every policy observes every step (its GRU keeps up); the switch picks who acts.
        c = carry.replace(h=memory[name])
        h, logits, _ = policy_step(agent.learner(name), agent.policy_net, params[name], c)
        actions[name], _ = ppo.sample_action(k, logits, agent.deterministic)
        new[name] = h
    if agent.kind != "composite":
        return actions[agent.policies[0]], new
    return jnp.where(t < agent.switch_step, actions["pi_N"], actions["pi_Q"]), new


def describe(kind: str) -> str:
    return {
        "move2hear": "Move2Hear (pi_Q)",
        "composite": "Move2Hear (pi_N -> pi_Q)",
        "novelty": "Novelty",
        "avnav": "AV Navigator",
        "stand": "Stand In-Place",
        "random": "Random",
        "rotate": "Rotate In-Place",
        "doa": "DoA",
        "proximity": "Proximity Prior",
        "forward": "Move Forward",
        "oracle_nav": "oracle pi_N (privileged)",
    }[kind]

