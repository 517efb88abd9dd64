"""Heuristic baselines (paper §4 "Baselines", supp. "Baselines" and "AV Navigation with
Distractors"): Rotate In-Place, DoA, Proximity Prior and Move Forward.

Pure JAX functions over a batch of envs, usable inside jit and vmap. Each reads the env state
(EnvState [N]) and the scene graph (Banks.scenes: next_node, node_xy) and returns
`(action [N] int32, memory)`; `memory` is a dict of per-env arrays the heuristic carries across
steps (only DoA needs one: its phase). Actions follow the env: 0 MoveForward, 1 TurnLeft
(heading + 1), 2 TurnRight (heading - 1), -1 NOOP (pose kept).

Rotate In-Place and DoA are "audio-only"/passive baselines of the separation task; Proximity
Prior uses an oracle distance to the target that Move2Hear never gets; Move Forward is the
navigation-literature baseline of the supplement's AV-navigation table. Shortest Path is not a
baseline: it follows the geodesic to the target (privileged), the upper bound of what a
navigation policy pi_N could do (far-target ablations).
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp

from m2h_jax.constants import MOVE_FORWARD, NOOP, NUM_ACTIONS, TURN_LEFT, TURN_RIGHT
from m2h_jax.env.core import direction_labels
from m2h_jax.env.types import Banks, EnvState

# DoA phases: search (turn right until a move is possible, then move), the two turns back,
# and hold.
DOA_SEARCH, DOA_TURN_1, DOA_TURN_2, DOA_HOLD = 0, 1, 2, 3


def front_node(state: EnvState, banks: Banks) -> chex.Array:
    """The node MoveForward would reach from each env's pose [N] (its own node when blocked)."""
    return banks.scenes.next_node[state.scene, state.node, state.heading]


def front_free(state: EnvState, banks: Banks) -> chex.Array:
    """Whether MoveForward would move [N]."""
    return front_node(state, banks) != state.node


def euclidean_to_target(state: EnvState, banks: Banks, node: chex.Array) -> chex.Array:
    """Euclidean distance (m) from `node` [N] to the target source's node (source 0) [N]."""
    xy = banks.scenes.node_xy
    return jnp.linalg.norm(xy[state.scene, node] - xy[state.scene, state.src_nodes[:, 0]], axis=-1)


def rotate(state: EnvState, banks: Banks) -> chex.Array:
    """Rotate In-Place (paper §4): "the agent stays at the starting location and keeps rotating
    in place, i.e., sampling acoustic cues from different orientations". TurnRight every step,
    so the heading changes every step and the node never does."""
    return jnp.full(state.node.shape, TURN_RIGHT, jnp.int32)


def doa_init_memory(n: int) -> dict:
    return {"phase": jnp.full((n,), DOA_SEARCH, jnp.int32)}


def doa(state: EnvState, banks: Banks, memory: dict) -> tuple[chex.Array, dict]:
    """DoA (paper §4, near-target only): the agent "faces the audio direction of arrival, i.e.,
    it directs its microphones at the target sound from one step away". Supplement: it "starts
    rotating to the right from its initial pose until it finds an orientation that allows it to
    move to a neighboring node. Once it has moved to a neighboring node, it rotates twice to
    face the agent [the start, i.e. the target] and make its first prediction."

    Phases (memory["phase"] [N]): SEARCH: MoveForward if the node in front differs from the
    current one, else TurnRight; TURN_1, TURN_2: TurnRight (two turns = 180 degrees, facing
    back along the edge just taken, toward the start); HOLD: NOOP for the rest of the episode.
    A node with no free heading keeps rotating (never happens on a connected scene graph).
    """
    phase = memory["phase"]
    free = front_free(state, banks)
    search_action = jnp.where(free, MOVE_FORWARD, TURN_RIGHT)
    action = jnp.where(
        phase == DOA_SEARCH, search_action, jnp.where(phase == DOA_HOLD, NOOP, TURN_RIGHT)
    ).astype(jnp.int32)
    advance = (phase != DOA_SEARCH) | free
    new_phase = jnp.where(advance, jnp.minimum(phase + 1, DOA_HOLD), phase).astype(jnp.int32)
    return action, {**memory, "phase": new_phase}


def proximity(key: chex.PRNGKey, state: EnvState, banks: Banks, radius: float) -> chex.Array:
    """Proximity Prior (paper §4): "selects random actions but stays within a radius of 2 m
    (selected via validation) of the target so it cannot wander far from locations that are
    likely better for separation. Note that this baseline assumes an oracle for distance to
    target". Supplement: "Whenever this agent tries to cross the boundary of the circle within
    which it is supposed to stay, it is forced to randomly choose an action from
    {TurnLeft, TurnRight}".

    A uniform action from {MoveForward, TurnLeft, TurnRight}; a MoveForward whose destination
    lies outside the circle (Euclidean distance from the target's node_xy > `radius`) and
    farther from the target than the current node is replaced by a uniform TurnLeft/TurnRight.
    Inside the circle (near-target starts at the target) this is exactly the paper's rule and
    the agent never leaves it; the "and farther" clause only matters for an agent that starts
    outside (far-target), which may then still move toward the circle instead of being frozen.
    """
    n = state.node.shape[0]
    k_act, k_turn = jax.random.split(key)
    action = jax.random.randint(k_act, (n,), 0, NUM_ACTIONS).astype(jnp.int32)
    turn = jnp.where(jax.random.bernoulli(k_turn, 0.5, (n,)), TURN_LEFT, TURN_RIGHT)
    d_new = euclidean_to_target(state, banks, front_node(state, banks))
    d_now = euclidean_to_target(state, banks, state.node)
    crosses = (action == MOVE_FORWARD) & (d_new > radius) & (d_new > d_now)
    return jnp.where(crosses, turn, action).astype(jnp.int32)


def move_forward(state: EnvState, banks: Banks) -> chex.Array:
    """Move Forward (supp. "AV Navigation with Distractors"): "always moves forward unless
    faced with an obstacle, then it turns right" (blocked: next_node is the current node)."""
    return jnp.where(front_free(state, banks), MOVE_FORWARD, TURN_RIGHT).astype(jnp.int32)


def shortest_path(state: EnvState, banks: Banks) -> chex.Array:
    """Follows the geodesic to the target (privileged: reads the target's node and the
    all-pairs distances). MoveForward when the node in front is a nearest neighbour to the
    target, else turn toward one (left when the best is behind: two turns); NOOP on the
    target's node. Every step either moves one hop closer or turns toward such a hop, so an
    agent d hops away arrives within about 3d steps."""
    lab = direction_labels(state, banks)
    turn = jnp.where(lab["best_dir"] == 3, TURN_RIGHT, TURN_LEFT)  # offsets: 1 left, 2 back
    action = jnp.where(lab["best_dir"] == 0, MOVE_FORWARD, turn)
    return jnp.where(lab["distance"] > 0, action, NOOP).astype(jnp.int32)
