"""Bake command line: `python -m m2h_jax.bake {world,show,...}`.

world  bake the scene banks (floorplans, navigability graphs, views) of one or all splits,
       cached under $M2H_DATA/world/<config hash>/<split>.npz
show   write a top-down PNG of one scene (walls, doors, furniture, nodes, edges) with a
       strip of the four views from one node; optionally export its mesh (.glb/.ply)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from m2h_jax.acoustics.cli import add_acoustics_parser
from m2h_jax.acoustics.soundspaces_cli import add_soundspaces_parser
from m2h_jax.banks import SPLITS, load_cached, load_scene_bank
from m2h_jax.config import ConfigError
from m2h_jax.errors import exit_process, guard
from m2h_jax.paths import data_dir as data_root
from m2h_jax.report.scene import save_scene_png
from m2h_jax.runs import add_global_args, global_config, hoist_global_flags
from m2h_jax.sounds.cli import add_sounds_parser
from m2h_jax.world.floorplan import floorplan_from_arrays
from m2h_jax.world.mesh import build_mesh, export_mesh
from m2h_jax.world.scene import ensure_world, parse_scene, world_dir


def cmd_world(args: argparse.Namespace) -> int:
    cfg = args.cfg
    splits = SPLITS if args.split == "all" else (args.split,)
    t0 = time.perf_counter()
    paths = ensure_world(cfg, data_root(), splits, workers=args.workers)
    for split, path in paths.items():
        mb = path.stat().st_size / 2**20
        print(f"{split}: {path} ({mb:.1f} MB)")
    print(f"world ready in {time.perf_counter() - t0:.1f} s under {world_dir(data_root(), cfg)}")
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    import numpy as np

    cfg = args.cfg
    split, idx = parse_scene(args.scene)
    count = getattr(cfg.world.num_scenes, split)
    if idx >= count:
        raise ConfigError(f"SCENE: {split} has {count} scenes (0..{count - 1}), got index {idx}")
    path = ensure_world(cfg, data_root(), (split,))[split]
    bank, record = load_cached(path, load_scene_bank)
    meta = record["meta"]
    a = {k: np.asarray(v)[idx] for k, v in bank.arrays().items()}
    n = int(a["num_nodes"])
    kinds = meta["room_kinds"][idx]
    fp = floorplan_from_arrays(a, kinds)
    node_xy, next_node = a["node_xy"][:n], a["next_node"][:n]
    geo = a["geodesic"][:n, :n]
    node = args.node if args.node is not None else int(np.argmin(geo.sum(1)))  # most central
    if not 0 <= node < n:
        raise ConfigError(f"--node: scene {args.scene} has nodes 0..{n - 1}, got {node}")
    name = meta["scene_names"][idx]
    out = args.out or Path(f"scene_{name}.png")
    title = (
        f"{name}: {fp.width:.0f} x {fp.depth:.0f} m, {len(fp.rooms)} rooms, {n} nodes, "
        f"{meta['far_episodes'][idx]} far episodes; views from node {node}"
    )
    save_scene_png(out, fp, node_xy, next_node, a["rgb"][node], node, title, kinds)
    print(f"wrote {out}")
    if args.mesh:
        print(f"wrote {export_mesh(build_mesh(fp), args.mesh)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m m2h_jax.bake",
        description="Bake the world, acoustics and sound banks (cached by config hash under "
        "$M2H_DATA, default ~/.cache/m2h_jax). --preset, --config and --set may stand "
        "anywhere on the line.",
    )
    add_global_args(p)
    sub = p.add_subparsers(dest="command", required=True)
    pw = sub.add_parser("world", help="bake scene banks (floorplans, graphs, views)")
    pw.add_argument(
        "--split",
        choices=[*SPLITS, "all"],
        default="all",
        help="which split to bake (default: all)",
    )
    pw.add_argument(
        "--workers", type=int, default=None, help="parallel processes (default: one per CPU core)"
    )
    pw.set_defaults(func=cmd_world)
    ps = sub.add_parser("show", help="top-down PNG of one scene plus a strip of views")
    ps.add_argument("scene", help="scene to show: SPLIT-INDEX, e.g. train-003")
    ps.add_argument(
        "--node",
        type=int,
        default=None,
        help="node whose four views are shown (default: the most central node)",
    )
    ps.add_argument("--out", type=Path, default=None, help="PNG path (default: ./scene_<name>.png)")
    ps.add_argument(
        "--mesh",
        type=Path,
        default=None,
        help="also export the scene mesh to this .glb/.ply/.obj path",
    )
    ps.set_defaults(func=cmd_show)

    add_sounds_parser(sub).set_defaults(func=lambda a: a.handler(a))

    add_soundspaces_parser(sub)

    add_acoustics_parser(sub)
    return p


# Subcommands whose options are all their own flags (they read no config).
NO_CONFIG = ("soundspaces",)


INTERRUPTED = ("every bank already written is whole (each is written to a temporary file and "
               "renamed); run the command again to bake the rest")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(hoist_global_flags(argv))

    def bake() -> int:
        args.cfg = global_config(args, args.command not in NO_CONFIG, f"bake {args.command}")
        return args.func(args)

    return guard(bake, INTERRUPTED)


if __name__ == "__main__":
    exit_process(main())
