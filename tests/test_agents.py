"""Heuristic baselines (m2h_jax.agents.heuristics through the agents' act) on real lock-step
episodes of the tiny fixture scenes, driven by core.reset / core.step: Rotate In-Place, DoA,
Proximity Prior and Move Forward behave as the paper defines them, the privileged Shortest Path
follows a breadth-first search's distances to the target, every agent's act jits and is
deterministic per key, and evaluate.agent_episode runs the new agents with smoke nets."""

from __future__ import annotations

from collections import deque

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from m2h_jax.agents.heuristics import NOOP, proximity, shortest_path
from m2h_jax.agents.policies import HEURISTICS, Agent, Proximity, heuristic
from m2h_jax.env import core
from m2h_jax.env.types import MOVE_FORWARD, TURN_LEFT, TURN_RIGHT, far_params, near_params
from m2h_jax.nets import preset
from m2h_jax.rl.rollout import EnvCarry

jax.config.update("jax_compilation_cache_dir", "/tmp/m2h_jax_test_cache")
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)

N_ENVS, STEPS = 16, 20
NET = preset("smoke", impl="plain")  # compiles faster at smoke widths
PARAMS = near_params()


def carry_of(state) -> EnvCarry:
    """A carry with only the env state: all the heuristics read."""
    return EnvCarry(env_state=state, rgb=None, sep=None, h=None, episode_start=None,
                    ep_return=None, t=state.t[0])  # fmt: skip


@pytest.fixture(scope="module")
def env_fns():
    reset = jax.jit(lambda k, b: jax.vmap(core.reset, (0, None, None))(
        jax.random.split(k, N_ENVS), PARAMS, b))  # fmt: skip
    step = jax.jit(lambda k, s, a, b: jax.vmap(core.step, (0, 0, 0, None, None))(
        jax.random.split(k, N_ENVS), s, a, PARAMS, b))  # fmt: skip
    return reset, step


def jit_act(agent: Agent):
    return jax.jit(lambda k, m, s, b: agent.act(k, {}, m, carry_of(s), s.t[0], b))


def run_episodes(agent, banks, env_fns, seed=0):
    """Lock-step near-target episodes; per-step arrays [T, N] of pose before/after and action."""
    reset, step = env_fns
    key = jax.random.PRNGKey(seed)
    _, state = reset(key, banks)
    start = state
    memory = agent.init_memory(N_ENVS)
    fn = jit_act(agent)
    rec = {k: [] for k in ("node", "heading", "action", "next_node", "next_heading")}
    for i in range(STEPS):
        k_act, k_env = jax.random.split(jax.random.fold_in(key, i + 1))
        action, memory = fn(k_act, memory, state, banks)
        _, new, _, _, _ = step(k_env, state, action, banks)
        for k, v in (("node", state.node), ("heading", state.heading), ("action", action),
                     ("next_node", new.node), ("next_heading", new.heading)):  # fmt: skip
            rec[k].append(np.asarray(v))
        state = new
    return jax.device_get(start), {k: np.stack(v) for k, v in rec.items()}


def test_rotate_in_place(banks, env_fns):
    start, r = run_episodes(heuristic("rotate", NET), banks, env_fns)
    assert (r["action"] == TURN_RIGHT).all()
    assert (r["next_node"] == np.asarray(start.node)[None]).all()
    assert (r["next_heading"] == (r["heading"] - 1) % 4).all()
    assert (r["next_heading"] != r["heading"]).all()


def test_doa_moves_once_then_faces_the_start(banks, env_fns):
    start, r = run_episodes(heuristic("doa", NET), banks, env_fns, seed=1)
    nxt = np.asarray(banks.scenes.next_node)
    assert (start.node == start.src_nodes[:, 0]).all()  # near-target: starts at the target
    for e in range(N_ENVS):
        sc, s0, h0 = int(start.scene[e]), int(start.node[e]), int(start.heading[e])
        k = next(i for i in range(4) if nxt[sc, s0, (h0 - i) % 4] != s0)  # turns to a free front
        h = (h0 - k) % 4
        expected = [TURN_RIGHT] * k + [MOVE_FORWARD, TURN_RIGHT, TURN_RIGHT]
        expected += [NOOP] * (STEPS - len(expected))
        np.testing.assert_array_equal(r["action"][:, e], expected)
        moved = r["next_node"][:, e] != r["node"][:, e]
        assert moved.sum() == 1 and moved[k]
        n1 = int(nxt[sc, s0, h])
        assert r["next_node"][k, e] == n1 != s0
        final_h = int(r["next_heading"][-1, e])
        assert final_h == (h - 2) % 4 and nxt[sc, n1, final_h] == s0  # faces the start
        hold = slice(k + 3, None)  # after the two turns: the pose holds
        assert (r["node"][hold, e] == n1).all() and (r["heading"][hold, e] == final_h).all()
        assert (r["next_heading"][hold, e] == final_h).all()


def _distance(banks, start, nodes):
    xy = np.asarray(banks.scenes.node_xy)
    sc = np.asarray(start.scene)
    tgt = xy[sc, np.asarray(start.src_nodes)[:, 0]]  # [N, 2]
    return np.linalg.norm(xy[sc[None], nodes] - tgt[None], axis=-1)  # [T, N]


@pytest.mark.parametrize("radius", [2.0, 1.0])
def test_proximity_prior_stays_within_radius(banks, env_fns, radius):
    start, r = run_episodes(Proximity(NET, radius=radius), banks, env_fns, seed=2)
    for nodes in (r["node"], r["next_node"]):
        assert (_distance(banks, start, nodes) <= radius + 1e-6).all()
    assert (r["next_node"] != r["node"]).sum() > 0  # it does move
    assert set(np.unique(r["action"])) <= {MOVE_FORWARD, TURN_LEFT, TURN_RIGHT}


def _pose(banks, env_fns, scene, node, heading, target):
    """A one-env state (batched to 256 copies) at a hand-picked pose."""
    st = jax.tree.map(lambda x: x[0], env_fns[0](jax.random.PRNGKey(0), banks)[1])
    st = st.replace(scene=jnp.int32(scene), node=jnp.int32(node), heading=jnp.int32(heading),
                    src_nodes=st.src_nodes.at[0].set(target))  # fmt: skip
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (256, *jnp.shape(x))), st)


def _free_edge(banks):
    """(scene, node a, heading h, node b = next_node[a, h] != a, b's next node c along h != b)."""
    nxt = np.asarray(banks.scenes.next_node)[0]
    for a in range(int(banks.scenes.num_nodes[0])):
        for h in range(4):
            b = nxt[a, h]
            if b != a and nxt[b, h] != b:
                return 0, a, h, int(b), int(nxt[b, h])
    raise AssertionError("no straight free path of two edges")


def test_proximity_prior_hand_picked_boundary(banks, env_fns):
    sc, a, h, b, c = _free_edge(banks)  # a -> b -> c straight, 1 m apart
    key = jax.random.PRNGKey(3)
    fn = jax.jit(proximity, static_argnums=3)
    # At the target a facing b (1 m away): forward allowed with r = 1, never with r = 0.5.
    at_target = _pose(banks, env_fns, sc, a, h, a)
    acts = np.asarray(fn(key, at_target, banks, 1.0))
    assert set(np.unique(acts)) == {MOVE_FORWARD, TURN_LEFT, TURN_RIGHT}
    acts = np.asarray(fn(key, at_target, banks, 0.5))
    assert MOVE_FORWARD not in acts and set(np.unique(acts)) == {TURN_LEFT, TURN_RIGHT}
    # On the boundary (b, 1 m from the target a) facing away toward c (2 m): never forward.
    acts = np.asarray(fn(key, _pose(banks, env_fns, sc, b, h, a), banks, 1.0))
    assert MOVE_FORWARD not in acts and set(np.unique(acts)) == {TURN_LEFT, TURN_RIGHT}
    # Outside the circle (far-target start at c, 2 m) facing the target: it may approach.
    acts = np.asarray(fn(key, _pose(banks, env_fns, sc, c, (h + 2) % 4, a), banks, 1.0))
    assert MOVE_FORWARD in acts


def test_move_forward(banks, env_fns):
    start, r = run_episodes(heuristic("forward", NET), banks, env_fns, seed=4)
    sc = np.asarray(start.scene)
    blocked = np.asarray(banks.scenes.next_node)[sc[None], r["node"], r["heading"]] == r["node"]
    assert blocked.any() and (~blocked).any()
    assert (r["action"][~blocked] == MOVE_FORWARD).all()
    assert (r["next_node"][~blocked] != r["node"][~blocked]).all()
    assert (r["next_heading"][~blocked] == r["heading"][~blocked]).all()
    assert (r["action"][blocked] == TURN_RIGHT).all()
    assert (r["next_heading"][blocked] == (r["heading"][blocked] - 1) % 4).all()


def bfs_hops(next_node: np.ndarray, target: int) -> np.ndarray:
    """Hop counts to `target` over the scene graph's moves (our own BFS, not the baked table)."""
    hops = np.full(len(next_node), -1)
    hops[target], todo = 0, deque([target])
    while todo:
        u = todo.popleft()
        for v in next_node[u]:  # the graph is undirected: u's neighbours reach u in one hop
            if hops[v] < 0:
                hops[v] = hops[u] + 1
                todo.append(v)
    return hops


def test_shortest_path_reaches_the_target(banks):
    """From far-target starts every step moves one hop closer or turns toward such a hop (at
    most two turns per hop), so the agent arrives within 3 d steps and then holds (NOOP)."""
    params = far_params(min_source_separation=3.0, far_start_range=(1.0, 6.0))
    reset = jax.jit(lambda k: jax.vmap(core.reset, (0, None, None))(
        jax.random.split(k, N_ENVS), params, banks))  # fmt: skip
    step = jax.jit(lambda k, s, a: jax.vmap(core.step, (0, 0, 0, None, None))(
        jax.random.split(k, N_ENVS), s, a, params, banks))  # fmt: skip
    policy = jax.jit(lambda s: shortest_path(s, banks))
    _, state = reset(jax.random.PRNGKey(11))
    sc, tgt = np.asarray(state.scene), np.asarray(state.src_nodes[:, 0])
    nn = np.asarray(banks.scenes.next_node)
    hops = np.stack([bfs_hops(nn[s], t) for s, t in zip(sc, tgt, strict=True)])
    d0 = hops[np.arange(N_ENVS), np.asarray(state.node)]
    assert (d0 >= 1).all() and len(set(d0.tolist())) > 1
    d, turns = d0.copy(), np.zeros(N_ENVS, int)
    for i in range(3 * int(d0.max()) + 2):
        action = np.asarray(policy(state))
        _, state, _, _, _ = step(jax.random.PRNGKey(i), state, jnp.asarray(action))
        new = hops[np.arange(N_ENVS), np.asarray(state.node)]
        at = d == 0
        assert (action[at] == NOOP).all() and (new[at] == 0).all()
        moved = action == MOVE_FORWARD
        np.testing.assert_array_equal(new[moved], d[moved] - 1)  # never a wasted move
        assert np.isin(action[~moved & ~at], [TURN_LEFT, TURN_RIGHT]).all()
        np.testing.assert_array_equal(new[~moved], d[~moved])
        turns = np.where(moved, 0, turns + ~at)
        assert (turns <= 2).all()
        d = new
    np.testing.assert_array_equal(d, 0)


@pytest.mark.parametrize("kind", ["stand", "random", "rotate", "doa", "proximity", "forward"])
def test_act_jits_and_is_deterministic(banks, env_fns, kind):
    agent = heuristic(kind, NET)
    _, state = env_fns[0](jax.random.PRNGKey(5), banks)
    memory = agent.init_memory(N_ENVS)
    key = jax.random.PRNGKey(6)
    fn = jit_act(agent)
    a1, m1 = fn(key, memory, state, banks)
    a2, m2 = fn(key, memory, state, banks)
    a3, m3 = agent.act(key, {}, memory, carry_of(state), state.t[0], banks)  # eager
    assert a1.shape == (N_ENVS,) and a1.dtype == jnp.int32
    for a in (a2, a3):
        np.testing.assert_array_equal(a1, a)
    for m in (m2, m3):
        jax.tree.map(np.testing.assert_array_equal, m1, m)
    assert fn._cache_size() == 1
    assert agent.id == kind and isinstance(agent, HEURISTICS[kind])


def _random_like(tree, seed: int):
    """Finite random values shaped like `tree` (BatchNorm variances 1, integers 0): smoke
    parameters without compiling the nets' initializers (tens of seconds on a loaded CPU)."""
    rng = np.random.default_rng(seed)

    def fill(path, x):
        if not jnp.issubdtype(x.dtype, jnp.floating):
            return jnp.zeros(x.shape, x.dtype)
        if getattr(path[-1], "key", None) == "var":
            return jnp.ones(x.shape, x.dtype)
        return jnp.asarray(0.1 * rng.standard_normal(x.shape), x.dtype)

    return jax.tree_util.tree_map_with_path(fill, tree)


@pytest.fixture(scope="module")
def smoke_world(banks):
    from m2h_jax.config import load_config
    from m2h_jax.rl import learners, refiner
    from m2h_jax.rl import pretrain as pt

    rgb = np.asarray(banks.scenes.rgb).repeat(3, -3).repeat(3, -2)  # E_V needs >= 36 px
    b = banks.replace(scenes=banks.scenes.replace(rgb=jnp.asarray(rgb)))
    spec = learners.spec_from_config(load_config(None, ["nets.preset=smoke"]), "near", NET)
    opt = pt.make_optimizer(1e-3, 1e-5)
    key = jax.random.PRNGKey(0)
    st = _random_like(jax.eval_shape(lambda k: pt.init_separators(k, NET, opt), key), 0)
    seps = st.replace(opt_state=None)
    ropt = refiner.refiner_optimizer(spec)
    refiner = _random_like(jax.eval_shape(lambda k: refiner.init_refiner(k, NET, ropt), key), 1)
    return spec, seps, refiner, b


@pytest.mark.parametrize("kind", ["rotate", "doa"])
def test_agent_episode_runs_heuristics(smoke_world, kind):
    from m2h_jax.agents import episodes as ev

    spec, seps, refiner, b = smoke_world
    evaluate = ev.make_evaluator(spec, heuristic(kind, NET), 2)
    m = jax.device_get(evaluate(jax.random.PRNGKey(2), {}, refiner, seps, b))
    for k in ("si_sdr", "stft_distance", "L_R", "L_R_per_step", "distance_to_target"):
        assert np.isfinite(np.asarray(m[k])).all(), (k, m[k])
    assert np.asarray(m["L_R_per_step"]).shape == (spec.env.max_steps + 1,)
    if kind == "rotate":
        assert float(m["distance_to_target"]) == 0.0  # never left the target
    else:
        assert float(m["distance_to_target"]) > 0.0  # one step away from it
