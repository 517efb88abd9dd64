"""Benchmark: build seconds of the default sound bank and clips/s (prints one JSON line).

    python benchmarks/sounds.py [--workers N] [--set sounds.clips_per_class=100]
Builds into a temporary folder (never reuses a cache) so the figure is a real build.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from benchmarks.machine import machine_info  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    args = ap.parse_args()
    from m2h_jax.config import load_config
    from m2h_jax.sounds.build import default_workers, load_or_build

    cfg = load_config(None, args.overrides).sounds
    workers = args.workers or default_workers()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "sound_bank.npz"
        t0 = time.perf_counter()
        bank, record, _, _ = load_or_build(cfg, path, workers, rebuild=True)
        total = time.perf_counter() - t0
        size = path.stat().st_size
    n = int(bank.clips.shape[0])
    print(json.dumps({
        "benchmark": "sounds",
        "clips": n,
        "build_seconds": round(total, 2),
        "synth_seconds": record["meta"]["build_seconds"],
        "clips_per_s": round(n / total, 1),
        "bank_mb": round(size / 2**20, 1),
        "workers": workers,
        "machine": machine_info(),
    }))


if __name__ == "__main__":
    main()
