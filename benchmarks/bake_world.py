"""Benchmark: seconds to bake the default world (all splits) from scratch.

Prints a human-readable summary and one JSON line: bake seconds (total and per scene),
nodes per scene, bank size in MB, and the machine. Bakes into a fresh temporary folder
(never the cache) unless --data is given.

    python benchmarks/bake_world.py [--config configs/default.yaml] [--set KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.machine import machine_info  # noqa: E402
from m2h_jax.banks import SPLITS, load_scene_bank
from m2h_jax.config import add_config_args, load_config
from m2h_jax.world.scene import ensure_world


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    add_config_args(p)
    p.add_argument(
        "--data",
        type=Path,
        default=None,
        help="bake into this folder (default: a fresh temporary folder)",
    )
    p.add_argument("--workers", type=int, default=None, help="processes (default: CPU cores)")
    args = p.parse_args()
    cfg = load_config(args.config, args.overrides)
    with tempfile.TemporaryDirectory() as tmp:
        root = args.data or Path(tmp)
        t0 = time.perf_counter()
        paths = ensure_world(cfg, root, SPLITS, workers=args.workers)
        seconds = time.perf_counter() - t0
        nodes, size = [], 0
        for path in paths.values():
            bank, _ = load_scene_bank(path)
            nodes += np.asarray(bank.num_nodes).tolist()
            size += path.stat().st_size
    n_scenes = len(nodes)
    result = {
        "benchmark": "bake_world",
        "scenes": n_scenes,
        "bake_seconds": round(seconds, 2),
        "seconds_per_scene": round(seconds / n_scenes, 3),
        "target_seconds": 180,
        "within_target": seconds < 180,
        "nodes_per_scene": {
            "mean": float(np.mean(nodes)),
            "min": int(min(nodes)),
            "max": int(max(nodes)),
        },
        "bank_mb": round(size / 2**20, 1),
        "render": f"{cfg.render.width}x{cfg.render.height}",
        "store_depth": cfg.render.store_depth,
        "machine": machine_info(),
    }
    print(
        f"baked {n_scenes} scenes in {seconds:.1f} s ({seconds / n_scenes:.2f} s/scene), "
        f"{result['nodes_per_scene']} nodes/scene, {result['bank_mb']} MB"
    )
    print(json.dumps(result))


if __name__ == "__main__":
    main()
