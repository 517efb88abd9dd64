"""`python -m m2h_jax.bake soundspaces`: import SoundSpaces 1.0 scenes (bake).

See `acoustics.soundspaces` (RIRs, one scene) and `world.importers.soundspaces` (graph, views,
loader) for what is imported and how.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from m2h_jax.acoustics.soundspaces import ImportOptions, import_scene
from m2h_jax.paths import data_dir
from m2h_jax.world.importers.soundspaces_layout import DATASETS, SoundSpacesError, list_scenes


def add_soundspaces_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "soundspaces",
        help="import SoundSpaces 1.0 data (mp3d RIRs, graphs, cached views) into scene banks",
    )
    p.add_argument(
        "--root",
        type=Path,
        required=True,
        help="SoundSpaces data folder holding metadata/, binaural_rirs/, scene_observations/",
    )
    p.add_argument("--scenes", nargs="*", default=None, help="scene names (default: all)")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output folder (default: $M2H_DATA/soundspaces/<dataset>)",
    )
    p.add_argument("--dataset", default="mp3d", choices=sorted(DATASETS),
                   help="which SoundSpaces 1.0 dataset's scenes to import (default mp3d)")
    p.add_argument(
        "--observations",
        type=Path,
        default=None,
        help="folder of <scene>.pkl (default: ROOT/scene_observations/<dataset>)",
    )
    p.add_argument("--no-views", action="store_true", help="import without cached views")
    p.add_argument("--no-depth", action="store_true", help="do not store depth")
    p.add_argument(
        "--energy-db",
        type=float,
        default=60.0,
        help="truncate RIRs where the remaining energy is below -DB dB (default 60)",
    )
    p.add_argument(
        "--length",
        type=int,
        default=None,
        help="fixed RIR length in samples (overrides --energy-db)",
    )
    p.add_argument("--no-truncation", action="store_true", help="keep 1 s (folded) RIRs")
    p.add_argument("--dtype", default="float16", choices=("float16", "float32"),
                   help="how the dense RIRs are stored (float16 halves the size; default)")
    p.add_argument("--max-gb", type=float, default=64.0, help="refuse scenes above this size")
    p.add_argument("--workers", type=int, default=1, help="processes reading WAVs")
    p.add_argument("--rebuild", action="store_true", help="ignore cached imports")
    p.set_defaults(func=run_soundspaces)
    return p


def run_soundspaces(args: argparse.Namespace) -> int:
    opts = ImportOptions(
        dataset=args.dataset,
        energy_db=None if args.no_truncation else args.energy_db,
        length=args.length,
        dtype=args.dtype,
        depth=not args.no_depth,
        views=not args.no_views,
        max_gb=args.max_gb,
    )
    out = args.out or data_dir() / "soundspaces" / args.dataset
    scenes = args.scenes or list_scenes(args.root, args.dataset)  # faults: bake's main
    if not scenes:
        raise SoundSpacesError(f"{args.root / 'metadata' / args.dataset}: no scenes")
    t0 = time.perf_counter()
    reports = [
        import_scene(args.root, s, out, opts, args.workers, args.observations, args.rebuild)
        for s in scenes
    ]
    total = sum(r["rir_bytes"] for r in reports)
    print(
        f"imported {len(reports)} scenes into {out} in {time.perf_counter() - t0:.1f} s; "
        f"dense RIRs {total / 2**30:.2f} GiB in all. Load with "
        "m2h_jax.world.importers.soundspaces.load_soundspaces(OUT, scenes)"
    )
    return 0
