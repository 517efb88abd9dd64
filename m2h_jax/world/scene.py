"""One baked scene (floorplan + graph + views) and the world's scene banks (bake half).

Scene `index` of split `split` is drawn from the seed sequence (world.seed, split, index,
attempt); a draw that cannot host the paper's episodes (sources >= 8 m apart, far starts
4-12 m from both sources, at least `min_far_episodes` of them) or whose free space falls apart
into large islands is rejected and redrawn with the next attempt number.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from m2h_jax.banks import SPLITS, SceneBank, cached_bank, save_scene_bank, stack_padded
from m2h_jax.config import Config, ConfigError, config_hash, to_dict
from m2h_jax.errors import M2HError
from m2h_jax.workers import spawn_pool
from m2h_jax.world.floorplan import Floorplan, floorplan_arrays
from m2h_jax.world.layout import generate_floorplan
from m2h_jax.world.mesh import build_mesh
from m2h_jax.world.navgraph import NavGraph, build_navgraph, count_far_episodes, keep_connected
from m2h_jax.world.render import render_views

# Bump when the generator or renderer changes what a given config bakes (invalidates caches).
WORLD_VERSION = 1


class SceneGenerationError(M2HError, RuntimeError):
    """No hostable floorplan under these world.* limits (a config the user can relax)."""


@dataclass(frozen=True)
class BakedScene:
    name: str
    seed: tuple[int, ...]
    floorplan: Floorplan
    graph: NavGraph
    far_episodes: int
    rgb: np.ndarray  # [n, 4, H, W, 3]
    depth: np.ndarray | None  # [n, 4, H, W]


def scene_name(split: str, index: int) -> str:
    return f"{split}-{index:03d}"


def parse_scene(spec: str) -> tuple[str, int]:
    """'train-003', 'train/3' or 'train:3' -> ('train', 3) (the SCENE argument of bake show)."""
    for sep in ("-", "/", ":"):
        if sep in spec:
            split, idx = spec.split(sep, 1)
            if split in SPLITS and idx.isdigit():
                return split, int(idx)
    raise ConfigError(f"SCENE: expected SPLIT-INDEX such as train-003 or val/2, got {spec!r}")


def hostable(graph: NavGraph, cfg: Config) -> tuple[bool, int, str]:
    """Can this graph host the paper's episodes? Returns (ok, far episode count, reason)."""
    w = cfg.world
    big = [s for s in graph.dropped_islands if s >= w.min_component_nodes]
    if big:
        return False, 0, f"free space split into islands {big}"
    far = count_far_episodes(graph.geodesic, w.min_source_separation, *w.far_start_range)
    if far < w.min_far_episodes:
        return False, far, f"only {far} far-target episodes (< {w.min_far_episodes})"
    return True, far, ""


def generate_scene_layout(
    cfg: Config, split: str, index: int
) -> tuple[tuple[int, ...], Floorplan, NavGraph, int]:
    """Draw (and redraw) until a floorplan hosts the episodes; no rendering."""
    w = cfg.world
    split_id = SPLITS.index(split)
    reasons = []
    for attempt in range(w.max_redraws):
        seed = (w.seed, split_id, index, attempt)
        rng = np.random.default_rng(np.random.SeedSequence(list(seed)))
        fp = generate_floorplan(rng, w)
        if fp is None:
            reasons.append("rooms could not be connected by doors")
            continue
        fp = fp.replace(boxes=tuple(keep_connected(fp.replace(boxes=()), list(fp.boxes), w)))
        graph = build_navgraph(fp, w.agent_radius, w.door_height)
        ok, far, why = hostable(graph, cfg)
        if ok:
            return seed, fp, graph, far
        reasons.append(why)
    raise SceneGenerationError(
        f"scene {scene_name(split, index)}: no hostable floorplan in {w.max_redraws} draws "
        f"(last reasons: {'; '.join(reasons[-3:])}); relax world.* limits"
    )


def bake_scene(cfg: Config, split: str, index: int) -> BakedScene:
    seed, fp, graph, far = generate_scene_layout(cfg, split, index)
    rgb, depth = render_views(build_mesh(fp), graph.node_xy, cfg.render)
    return BakedScene(
        name=scene_name(split, index),
        seed=seed,
        floorplan=fp,
        graph=graph,
        far_episodes=far,
        rgb=rgb,
        depth=depth if cfg.render.store_depth else None,
    )


def _bake_scene_job(args: tuple[Config, str, int]) -> BakedScene:
    return bake_scene(*args)


def assemble_bank(scenes: list[BakedScene]) -> SceneBank:
    """Pad scenes to a common node count and stack them into a SceneBank."""
    n_max = max(s.graph.num_nodes for s in scenes)
    per = []
    for s in scenes:
        g = s.graph
        n = g.num_nodes
        pad = n_max - n
        nxt = np.concatenate([g.next_node, np.repeat(np.arange(n, n_max)[:, None], 4, 1)]).astype(
            np.int32
        )
        geo = -np.ones((n_max, n_max), np.float32)
        geo[:n, :n] = g.geodesic
        arrays = {
            "num_nodes": np.int32(n),
            "node_mask": np.arange(n_max) < n,
            "node_xy": np.pad(g.node_xy, ((0, pad), (0, 0))),
            "node_room": np.pad(g.node_room, (0, pad), constant_values=-1),
            "next_node": nxt,
            "geodesic": geo,
            "rgb": np.pad(s.rgb, ((0, pad),) + ((0, 0),) * 4),
        }
        if s.depth is not None:
            arrays["depth"] = np.pad(s.depth, ((0, pad),) + ((0, 0),) * 3)
        arrays.update(floorplan_arrays(s.floorplan))
        per.append(arrays)
    out = {}
    for key in per[0]:
        items = [np.asarray(p[key]) for p in per]
        if key in ("wall_mask", "box_mask", "room_mask", "door_mask"):
            out[key] = stack_padded(items, (0,), False)
        elif key in (
            "walls",
            "boxes",
            "rooms",
            "doors",
            "wall_material",
            "box_material",
            "box_kind",
            "room_material",
        ):
            out[key] = stack_padded(items, (0,), 0)
        else:
            out[key] = np.stack(items)
    out.setdefault("depth", None)
    return SceneBank(**out)


def world_hash(cfg: Config) -> str:
    return config_hash(cfg.world, cfg.render, extra=f"world-v{WORLD_VERSION}")


def world_dir(data_root: Path, cfg: Config) -> Path:
    return data_root / "world" / world_hash(cfg)


def bake_split(
    cfg: Config, split: str, workers: int | None = None, progress: bool = True
) -> tuple[SceneBank, dict]:
    """Bake every scene of one split (in parallel processes) into a SceneBank and metadata."""
    count = getattr(cfg.world.num_scenes, split)
    jobs = [(cfg, split, i) for i in range(count)]
    workers = workers if workers is not None else min(os.cpu_count() or 1, count)
    bar = tqdm(total=count, desc=f"bake world/{split}", unit="scene", disable=not progress)
    scenes: list[BakedScene] = []
    if workers <= 1:
        for job in jobs:
            scenes.append(_bake_scene_job(job))
            bar.update()
    else:
        # spawn, never fork: a process that has loaded JAX (train, eval) is multithreaded.
        with spawn_pool(workers) as ex:
            for s in ex.map(_bake_scene_job, jobs):
                scenes.append(s)
                bar.update()
    bar.close()
    bank = assemble_bank(scenes)
    meta = {
        "split": split,
        "scene_names": [s.name for s in scenes],
        "scene_seeds": [list(s.seed) for s in scenes],
        "room_kinds": [[r.kind for r in s.floorplan.rooms] for s in scenes],
        "far_episodes": [s.far_episodes for s in scenes],
        "config": {"world": to_dict(cfg.world), "render": to_dict(cfg.render)},
        "world_version": WORLD_VERSION,
    }
    return bank, meta


def ensure_world(
    cfg: Config,
    data_root: Path,
    splits: tuple[str, ...] = SPLITS,
    progress: bool = True,
    workers: int | None = None,
) -> dict[str, Path]:
    """Bake (if not cached) the scene bank of each split; return their paths."""
    folder, h = world_dir(data_root, cfg), world_hash(cfg)
    out = {}
    for split in splits:
        out[split] = cached_bank(
            folder / f"{split}.npz",
            "scene_bank",
            h,
            lambda split=split: bake_split(cfg, split, workers=workers, progress=progress),
            save_scene_bank,
        )
    return out
