"""Top-down pictures of a scene: walls, doorways, furniture, graph nodes and edges (bake half)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.patches as mpatches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from m2h_jax.errors import replacing  # noqa: E402
from m2h_jax.world.floorplan import Floorplan  # noqa: E402
from m2h_jax.world.materials import FURNITURE_KINDS, MATERIAL_COLOUR, MATERIAL_ID  # noqa: E402

HEADING_NAMES = ("+x (east)", "+y (north)", "-x (west)", "-y (south)")


def draw_floorplan(
    ax,
    fp: Floorplan,
    node_xy: np.ndarray | None = None,
    next_node: np.ndarray | None = None,
    room_kinds: list[str] | None = None,
    highlight: int | None = None,
) -> None:
    """Draw the plan on a matplotlib axis (metres, north up)."""
    for i, r in enumerate(fp.rooms):
        ax.add_patch(
            mpatches.Rectangle(
                (r.xmin, r.ymin),
                r.xmax - r.xmin,
                r.ymax - r.ymin,
                color=MATERIAL_COLOUR[r.floor_material],
                alpha=0.35,
                lw=0,
            )
        )
        label = room_kinds[i] if room_kinds else r.kind
        ax.text(
            (r.xmin + r.xmax) / 2,
            r.ymax - 0.35,
            label,
            ha="center",
            va="top",
            fontsize=7,
            color="0.25",
        )
    for b in fp.boxes:
        ax.add_patch(
            mpatches.Rectangle(
                (b.xmin, b.ymin),
                b.xmax - b.xmin,
                b.ymax - b.ymin,
                facecolor=MATERIAL_COLOUR[b.material],
                edgecolor="k",
                lw=0.5,
            )
        )
        ax.text(
            (b.xmin + b.xmax) / 2,
            (b.ymin + b.ymax) / 2,
            FURNITURE_KINDS[b.kind][:4],
            ha="center",
            va="center",
            fontsize=5,
            color="w",
        )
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
    if node_xy is not None:
        if next_node is not None:
            segs = []
            for n in range(len(node_xy)):
                for h in (0, 1):  # each undirected edge once
                    m = next_node[n, h]
                    if m != n:
                        segs.append((node_xy[n], node_xy[m]))
            if segs:
                from matplotlib.collections import LineCollection

                ax.add_collection(LineCollection(segs, colors="tab:green", lw=0.6, alpha=0.7))
        ax.scatter(node_xy[:, 0], node_xy[:, 1], s=6, c="tab:green", zorder=3)
        if highlight is not None:
            ax.scatter(*node_xy[highlight], s=60, marker="*", c="tab:red", zorder=4)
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
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    has_views = views is not None
    fig = plt.figure(figsize=(10, 12 if has_views else 10))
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
    with replacing(path, "writing a figure") as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path
