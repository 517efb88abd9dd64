"""What each choice of the mini preset buys: env-steps/s of the full training chunk (as
benchmarks/train_throughput.py measures it) for the cpu preset, then adding mini's choices one
at a time, and three alternatives to mini's choices. Every row runs in this one process,
the rows alternating in order over `--rounds` rounds (reversed every other round), so that a
slower or faster phase of a shared machine falls on every row alike; prints one JSON line of
medians.

    python benchmarks/mini_levers.py [--rounds 2]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import train_throughput as tt  # noqa: E402

from benchmarks.machine import machine_info  # noqa: E402

TAPS = ("nets.conv_taps=smallest",)
CONTROLLER = ("nets.refiner_width=16", "nets.enc_channels=[8,16,8]", "nets.embed=128",
              "nets.gru_hidden=128")  # fmt: skip
VIEWS = ("render.width=64", "render.height=64")
# (row, preset, --set overrides): cumulative up to mini, then alternatives to mini's choices.
ROWS = (
    ("cpu", "cpu", ()),
    ("+ conv_taps=smallest", "cpu", TAPS),
    ("+ quarter-width controller and f_R", "cpu", TAPS + CONTROLLER),
    ("+ 64x64 views", "cpu", TAPS + CONTROLLER + VIEWS),
    ("+ 32 envs (= mini)", "mini", ()),
    ("mini with 64 envs", "mini", ("ppo.num_envs=64",)),
    ("mini with refiner_batch 256", "mini", ("ppo.refiner_batch=256",)),
    ("mini with quarter-width U-Nets", "mini", ("nets.unet_widths=[16,32,64,128,128]",)),
)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=2, help="runs of every row (medians)")
    p.add_argument("--chunks", type=int, default=2, help="timed chunks per run")
    args = p.parse_args()
    if args.rounds < 1:
        p.error("--rounds must be >= 1")
    runs: dict[str, list[dict]] = {name: [] for name, _, _ in ROWS}
    for k in range(args.rounds):
        for name, preset, sets in ROWS if k % 2 == 0 else ROWS[::-1]:
            peak = tt.matmul_peak()
            r = tt.bench(preset, args.chunks, peak, False, sets)
            runs[name].append({**r, "peak_gflops": peak / 1e9})
            print(f"round {k + 1}: {name}: {r['env_steps_per_s']:.1f} env-steps/s "
                  f"(peak {peak / 1e9:.0f} GFLOP/s)", file=sys.stderr, flush=True)
    base = float(np.median([r["env_steps_per_s"] for r in runs["cpu"]]))
    rows = []
    for name, preset, sets in ROWS:
        eps = float(np.median([r["env_steps_per_s"] for r in runs[name]]))
        rows.append({"row": name, "preset": preset, "set": list(sets),
                     "env_steps_per_s": eps, "over_cpu": eps / base,
                     "minutes_per_1m_env_steps": 1e6 / eps / 60,
                     "fraction_of_matmul_peak": float(np.median(
                         [r["fraction_of_matmul_peak"] for r in runs[name]])),
                     "runs": [round(r["env_steps_per_s"], 1) for r in runs[name]],
                     "peaks_gflops": [round(r["peak_gflops"]) for r in runs[name]]})  # fmt: skip
    print(json.dumps({"benchmark": "mini_levers", "machine": machine_info(),
                      "rounds": args.rounds, "rows": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
