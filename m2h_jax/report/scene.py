"""Top-down pictures of a scene: walls, doorways, furniture, graph nodes and edges (the bake's
scene previews and the evaluation's trajectories draw on `draw_floorplan`). matplotlib Agg
through ``Figure``: no pyplot, no global backend."""

from __future__ import annotations

from pathlib import Path

import matplotlib.patches as mpatches
import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

from m2h_jax.files import atomic_save_figure
from m2h_jax.report.plots import save_figure
from m2h_jax.world.floorplan import Floorplan
from m2h_jax.world.materials import FURNITURE_KINDS, MATERIAL_COLOUR, MATERIAL_ID

HEADING_NAMES = ("+x (east)", "+y (north)", "-x (west)", "-y (south)")


def _draw_rooms(ax, fp: Floorplan, room_kinds: list[str] | None) -> None:
    """Each room's floor, tinted by its material, and its label."""
    for i, r in enumerate(fp.rooms):
        ax.add_patch(mpatches.Rectangle((r.xmin, r.ymin), r.xmax - r.xmin, r.ymax - r.ymin,
                                        color=MATERIAL_COLOUR[r.floor_material], alpha=0.35,
                                        lw=0))  # fmt: skip
        label = room_kinds[i] if room_kinds else r.kind
        ax.text((r.xmin + r.xmax) / 2, r.ymax - 0.35, label, ha="center", va="top", fontsize=7,
                color="0.25")  # fmt: skip


def _draw_boxes(ax, fp: Floorplan) -> None:
    """Furniture and columns, labelled with their kind."""
    for b in fp.boxes:
        ax.add_patch(mpatches.Rectangle((b.xmin, b.ymin), b.xmax - b.xmin, b.ymax - b.ymin,
                                        facecolor=MATERIAL_COLOUR[b.material], edgecolor="k",
                                        lw=0.5))  # fmt: skip
        ax.text((b.xmin + b.xmax) / 2, (b.ymin + b.ymax) / 2, FURNITURE_KINDS[b.kind][:4],
                ha="center", va="center", fontsize=5, color="w")  # fmt: skip


def _draw_walls(ax, fp: Floorplan) -> None:
    """Full-height walls (exterior thicker), windows as glass, doorways dotted."""
    for w in fp.walls:
        if w.z0 > 0.0 and w.material != MATERIAL_ID["glass"]:
            continue  # lintels and window heads are drawn by what lies under them
        if w.material == MATERIAL_ID["glass"]:
            colour, lw = "deepskyblue", 3.0
        elif w.z1 < fp.wall_height - 1e-3:
            continue  # window sill: drawn as glass
        else:
            colour, lw = "k", 2.5 if w.material == MATERIAL_ID["wall_exterior"] else 1.6
        ax.plot([w.x0, w.x1], [w.y0, w.y1], color=colour, lw=lw, solid_capstyle="butt")
    for d in fp.doors:
        ax.plot([d.x0, d.x1], [d.y0, d.y1], color="tab:orange", lw=1.2, ls=":")


def _draw_graph(ax, node_xy: np.ndarray, next_node: np.ndarray | None,
                highlight: int | None) -> None:  # fmt: skip
    """The navigability graph: nodes, each undirected edge once, a highlighted node."""
    if next_node is not None:
        segs = [(node_xy[n], node_xy[m]) for n in range(len(node_xy)) for h in (0, 1)
                if (m := next_node[n, h]) != n]  # fmt: skip
        if segs:
            ax.add_collection(LineCollection(segs, colors="tab:green", lw=0.6, alpha=0.7))
    ax.scatter(node_xy[:, 0], node_xy[:, 1], s=6, c="tab:green", zorder=3)
    if highlight is not None:
        ax.scatter(*node_xy[highlight], s=60, marker="*", c="tab:red", zorder=4)


def draw_floorplan(
    ax,
    fp: Floorplan,
    node_xy: np.ndarray | None = None,
    next_node: np.ndarray | None = None,
    room_kinds: list[str] | None = None,
    highlight: int | None = None,
) -> None:
    """Draw the plan on a matplotlib axis (metres, north up)."""
    _draw_rooms(ax, fp, room_kinds)
    _draw_boxes(ax, fp)
    _draw_walls(ax, fp)
    if node_xy is not None:
        _draw_graph(ax, node_xy, next_node, highlight)
    ax.set_xlim(-0.5, fp.width + 0.5)
    ax.set_ylim(-0.5, fp.depth + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def save_scene_png(
    path: str | Path,
    fp: Floorplan,
    node_xy: np.ndarray,
    next_node: np.ndarray,
    views: np.ndarray | None = None,
    node: int | None = None,
    title: str = "",
    room_kinds: list[str] | None = None,
) -> Path:
    """Top-down plan plus (optionally) a strip of the 4 views [4, H, W, 3] from `node`."""
    has_views = views is not None
    fig = Figure(figsize=(10, 12 if has_views else 10))
    if has_views:
        gs = fig.add_gridspec(2, 4, height_ratios=[4, 1.1])
        ax = fig.add_subplot(gs[0, :])
    else:
        ax = fig.add_subplot(1, 1, 1)
    draw_floorplan(ax, fp, node_xy, next_node, room_kinds, highlight=node)
    if has_views and node is not None:
        x, y = node_xy[node]
        for h, (dx, dy) in enumerate(((1, 0), (0, 1), (-1, 0), (0, -1))):
            ax.annotate(
                "",
                xy=(x + 0.6 * dx, y + 0.6 * dy),
                xytext=(x, y),
                arrowprops=dict(arrowstyle="->", color="tab:red", lw=1.0),
            )
            axv = fig.add_subplot(gs[1, h])
            axv.imshow(views[h])
            axv.set_title(f"heading {h}: {HEADING_NAMES[h]}", fontsize=8)
            axv.axis("off")
    ax.set_title(title)
    fig.tight_layout()
    return save_figure(fig, path, 110)


def save_level_map(path: str | Path, fp: Floorplan, node_xy: np.ndarray, level: np.ndarray,
                   src: int, source_xy: np.ndarray, facing: np.ndarray | None,
                   nodes, title: str) -> Path:  # fmt: skip
    """The acoustics preview (`bake acoustics show`): every node coloured by the level it
    receives from source node `src` (dB), the walls and furniture, the source's node (star),
    its position beside the node (dot) and, for a directional source, its facing (arrow);
    the listened-to `nodes` labelled."""
    fig = Figure(figsize=(8, 8 * fp.depth / max(fp.width, 1)))
    ax = fig.add_subplot()
    sc = ax.scatter(node_xy[:, 0], node_xy[:, 1], c=level, s=170, marker="s", cmap="inferno")
    for w in fp.walls:
        ax.plot([w.x0, w.x1], [w.y0, w.y1], color="cyan" if w.z0 > 0 else "w", lw=2)
    for b in fp.boxes:
        ax.add_patch(mpatches.Rectangle((b.xmin, b.ymin), b.xmax - b.xmin, b.ymax - b.ymin,
                                        fill=False, ec="lime", lw=1))  # fmt: skip
    ax.plot(*node_xy[src], "c*", ms=18, mec="k")
    ax.plot(*source_xy[:2], "o", color="w", ms=6, mec="k")
    if facing is not None:
        ax.annotate("", xy=source_xy[:2] + 1.2 * facing[:2], xytext=source_xy[:2],
                    arrowprops={"arrowstyle": "->", "color": "w", "lw": 2})  # fmt: skip
    for k in nodes:
        ax.annotate(str(k), node_xy[k], color="cyan", ha="center", va="center", fontsize=8)
    ax.set_facecolor("0.3")
    ax.set_aspect("equal")
    fig.colorbar(sc, ax=ax, label="received level (dB re 1/r at 1 m)")
    ax.set_title(title)
    return atomic_save_figure(fig, Path(path), dpi=110, bbox_inches="tight")
