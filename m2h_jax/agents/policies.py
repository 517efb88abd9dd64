"""Agents for evaluation: the learned Move2Hear policy (pi_Q), the far-target composite
(pi_N for the first T_N steps, then pi_Q; paper §3.2), and the Stand In-Place and Random
baselines (paper §4). Pure functions over batched envs, usable inside jit.

An agent acts on the carried observation: `act(agent, key, params, memory, carry, t) ->
(action [N], memory)`; `memory` is the agent's recurrent state (a dict of GRU states).
Stand In-Place outputs NOOP (-1), which the env's transition treats as neither a move nor a
turn, so the pose stays; f_A still runs every step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import chex
import jax
import jax.numpy as jnp

from m2h_jax.env.types import NUM_ACTIONS
from m2h_jax.nets import NetConfig
from m2h_jax.rl import ppo
from m2h_jax.rl.move2hear import EnvCarry, policy_step

NOOP = -1
AgentKind = Literal["move2hear", "composite", "stand", "random"]


@dataclass(frozen=True)
class Agent:
    """Static agent description. `params`: {"pi": ...} (move2hear) or {"pi_N", "pi_Q"}
    (composite); baselines take no parameters."""

    kind: AgentKind
    net: NetConfig
    switch_step: int = 80  # T_N
    deterministic: bool = False

    @property
    def policies(self) -> tuple[str, ...]:
        return {"move2hear": ("pi",), "composite": ("pi_N", "pi_Q")}.get(self.kind, ())


def init_memory(agent: Agent, n: int) -> dict:
    return {p: jnp.zeros((n, agent.net.gru_hidden), jnp.float32) for p in agent.policies}


def act(
    agent: Agent, key: chex.PRNGKey, params: dict, memory: dict, carry: EnvCarry, t: chex.Array
) -> tuple[chex.Array, dict]:
    """Actions for the current observation at episode step t."""
    n = carry.rgb.shape[0]
    if agent.kind == "stand":
        return jnp.full((n,), NOOP, jnp.int32), memory
    if agent.kind == "random":
        return jax.random.randint(key, (n,), 0, NUM_ACTIONS).astype(jnp.int32), memory
    actions, new = {}, {}
    keys = jax.random.split(key, len(agent.policies))
    for k, name in zip(keys, agent.policies, strict=True):
        # Every policy observes every step (its GRU keeps up); the switch picks who acts.
        h, logits, _ = policy_step(agent.net, params[name], carry.replace(h=memory[name]))
        actions[name], _ = ppo.sample_action(k, logits, agent.deterministic)
        new[name] = h
    if agent.kind == "move2hear":
        return actions["pi"], new
    return jnp.where(t < agent.switch_step, actions["pi_N"], actions["pi_Q"]), new


def describe(kind: str) -> str:
    return {
        "move2hear": "Move2Hear (pi_Q)",
        "composite": "Move2Hear (pi_N -> pi_Q)",
        "stand": "Stand In-Place",
        "random": "Random",
    }[kind]


Params = Any
