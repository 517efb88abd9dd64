"""Navigability graph with SoundSpaces semantics (DESIGN §2), baked from a floorplan.

* Nodes: points of the 1 m grid (half-integer coordinates) where a disc of the agent's radius
  is clear of every wall piece that reaches the floor and of every furniture box.
* Edges: between 4-neighbours when the straight 1 m move (the disc swept along the segment)
  is clear.
* Headings h = 0..3 face +x, +y, -x, -y; `next_node[n, h]` is the neighbour in that direction
  or `n` itself when the move is blocked. TurnLeft/TurnRight always succeed.
* Only the largest connected component is kept (small islands, e.g. a corner boxed in by
  furniture, are dropped); geodesic distances are BFS hop counts times the grid spacing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, shortest_path

from m2h_jax.config import WorldConfig
from m2h_jax.constants import MOVE_FORWARD, TURN_LEFT, TURN_RIGHT
from m2h_jax.world.floorplan import Box, Floorplan

# Unit step per heading: +x, +y, -x, -y.
HEADING_STEP = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]], dtype=np.int64)
# Action ids (paper: MoveForward, TurnLeft, TurnRight).


@dataclass(frozen=True)
class NavGraph:
    node_xy: np.ndarray  # [n, 2] float32 metres
    next_node: np.ndarray  # [n, 4] int32
    geodesic: np.ndarray  # [n, n] float32 metres
    node_room: np.ndarray  # [n] int32
    dropped_islands: tuple[int, ...]  # sizes of the components that were dropped

    @property
    def num_nodes(self) -> int:
        return int(self.node_xy.shape[0])


def obstacle_rects(fp: Floorplan, below: float) -> np.ndarray:
    """2D footprints [m, 4] (xmin, ymin, xmax, ymax) of what blocks walking.

    A wall piece blocks if it starts below `below` (lintels over doorways do not);
    every furniture box blocks.
    """
    rects = [w.rect() for w in fp.walls if w.z0 < below]
    rects += [(b.xmin, b.ymin, b.xmax, b.ymax) for b in fp.boxes]
    return np.array(rects, dtype=np.float64).reshape(-1, 4)


def segment_rect_distance(p: np.ndarray, q: np.ndarray, rects: np.ndarray) -> np.ndarray:
    """Exact distance between axis-aligned segments p->q [k, 2] and rectangles [m, 4] -> [k, m].

    Valid because every segment is axis-aligned (a point is the degenerate case): the
    distance separates into the gaps between the two boxes' x and y extents.
    """
    lo = np.minimum(p, q)[:, None, :]
    hi = np.maximum(p, q)[:, None, :]
    rlo, rhi = rects[None, :, :2], rects[None, :, 2:]
    gap = np.maximum(np.maximum(rlo - hi, lo - rhi), 0.0)
    return np.hypot(gap[..., 0], gap[..., 1])


def build_navgraph(fp: Floorplan, agent_radius: float, block_below: float) -> NavGraph:
    """Bake the navigability graph of a floorplan."""
    nx, ny = int(round(fp.width)), int(round(fp.depth))
    gx, gy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
    cells = np.stack([gx.ravel(), gy.ravel()], axis=1)  # integer cell ids, row-major in y
    pts = cells + 0.5
    rects = obstacle_rects(fp, block_below)
    free = np.all(segment_rect_distance(pts, pts, rects) > agent_radius, axis=1)

    cell_index = -np.ones((nx, ny), dtype=np.int64)
    cell_index[cells[free, 0], cells[free, 1]] = np.arange(int(free.sum()))
    fpts = pts[free]
    fcells = cells[free]
    n = len(fpts)
    nbr = -np.ones((n, 4), dtype=np.int64)
    for h, step in enumerate(HEADING_STEP):
        c = fcells + step
        inside = (c[:, 0] >= 0) & (c[:, 0] < nx) & (c[:, 1] >= 0) & (c[:, 1] < ny)
        j = np.full(n, -1)
        j[inside] = cell_index[c[inside, 0], c[inside, 1]]
        ok = j >= 0
        if ok.any():
            d = segment_rect_distance(fpts[ok], fpts[ok] + step, rects)
            clear = np.all(d > agent_radius, axis=1)
            jj = j[ok]
            jj[~clear] = -1
            j[ok] = jj
        nbr[:, h] = j

    # Largest connected component only.
    rows = np.repeat(np.arange(n), 4)
    cols = nbr.ravel()
    keep_e = cols >= 0
    adj = csr_matrix((np.ones(int(keep_e.sum())), (rows[keep_e], cols[keep_e])), shape=(n, n))
    n_comp, labels = connected_components(adj, directed=False)
    sizes = np.bincount(labels, minlength=n_comp)
    main = int(np.argmax(sizes))
    keep = labels == main
    dropped = tuple(int(s) for k, s in enumerate(sizes) if k != main)
    remap = -np.ones(n, dtype=np.int64)
    remap[keep] = np.arange(int(keep.sum()))
    nbr = nbr[keep]
    nbr = np.where(nbr >= 0, remap[np.maximum(nbr, 0)], -1)
    m = len(nbr)
    self_idx = np.arange(m)[:, None]
    next_node = np.where(nbr >= 0, nbr, self_idx).astype(np.int32)

    rows = np.repeat(np.arange(m), 4)
    cols = nbr.ravel()
    e = cols >= 0
    adj = csr_matrix((np.ones(int(e.sum())), (rows[e], cols[e])), shape=(m, m))
    hops = shortest_path(adj, method="D", directed=False, unweighted=True)
    node_xy = fpts[keep].astype(np.float32)
    return NavGraph(
        node_xy=node_xy,
        next_node=next_node,
        geodesic=hops.astype(np.float32),  # 1 m grid: hops are metres
        node_room=room_of(fp, node_xy),
        dropped_islands=dropped,
    )


def room_of(fp: Floorplan, xy: np.ndarray) -> np.ndarray:
    """Index of the room containing each point (-1 if none)."""
    out = -np.ones(len(xy), dtype=np.int32)
    for i, r in enumerate(fp.rooms):
        inside = (
            (xy[:, 0] > r.xmin) & (xy[:, 0] < r.xmax) & (xy[:, 1] > r.ymin) & (xy[:, 1] < r.ymax)
        )
        out[inside] = i
    return out


def count_far_episodes(geo: np.ndarray, min_sep: float, far_lo: float, far_hi: float) -> int:
    """Distinct (source pair, start node) triples of the paper's far-target episodes.

    Sources are >= `min_sep` apart; the start is within [far_lo, far_hi] of both.
    """
    pair = np.triu(geo >= min_sep, k=1)
    near = ((geo >= far_lo) & (geo <= far_hi)).astype(np.int64)
    starts = near.T @ near  # [a, b] -> number of starts in range of both a and b
    return int(starts[pair].sum())


def step_pose(next_node: np.ndarray, node: int, heading: int, action: int) -> tuple[int, int]:
    """SoundSpaces pose transition (NumPy reference of the jitted env's step).

    TurnLeft/TurnRight rotate by +-90 degrees in place and always succeed; MoveForward goes
    to `next_node[node, heading]`, which is `node` itself when the move is blocked.
    """
    if action == MOVE_FORWARD:
        return int(next_node[node, heading]), heading
    if action == TURN_LEFT:
        return node, (heading + 1) % 4
    if action == TURN_RIGHT:
        return node, (heading - 1) % 4
    raise ValueError(
        f"action: expected 0 (MoveForward), 1 (TurnLeft) or 2 (TurnRight), got {action}"
    )


def keep_connected(fp: Floorplan, candidates: list[Box], cfg: WorldConfig) -> list[Box]:
    """Accept furniture one piece at a time, refusing a piece that would cut the free space
    (a sofa may block a path, but not wall off part of a room: SoundSpaces-like plans)."""
    accepted: list[Box] = []
    for box in candidates:
        g = build_navgraph(fp.replace(boxes=(*accepted, box)), cfg.agent_radius, cfg.door_height)
        if sum(g.dropped_islands) <= 1:
            accepted.append(box)
    return accepted
