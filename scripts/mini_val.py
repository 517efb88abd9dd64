"""docs/results/mini_val.json: the mini preset's quality floor on val, with the calibration
statistics of mini and cpu side by side, and where the mini pretraining's val curve reached
its plateau.

    python -m m2h_jax.diagnostics.calibrate --preset mini \
        --out docs/results/calibration_val_mini.json
    python -m m2h_jax.diagnostics.calibrate --preset cpu --out docs/results/calibration_val_cpu.json
    python scripts/mini_val.py --mini docs/results/calibration_val_mini.json \\
        --cpu docs/results/calibration_val_cpu.json --pretrain published/separators-mini-<hash>

Both calibrations must come from the same command (split, sounds, seed and episode counts),
so that they score the same episodes; they are refused otherwise. The plateau: the first
validation step s (at least `--window` steps in) where least-squares lines through the val
SI-SDR of f_M over [s - window, s], at random poses and at the near-target start, both rise
by less than `--slope` dB per 1000 steps.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

SAME = ("split", "sounds", "seed", "episodes")
STATS = ("oracle_gain_2m_db", "near_stand_db", "far_stand_db", "near_minus_far_stand_db",
         "moving_minus_stand_db", "separator_minus_mixture_db_by_band",
         "far_cue_accuracy_by_distance", "targets", "wall_s", "separators", "world_hash")
FLOOR_DB = 0.5  # f_M above the raw mixture in every distance band (issue 40)


CURVES = ("si_sdr", "near_si_sdr")  # f_M at random poses and at the near-target start


def value(h: dict, key: str) -> float:
    """A curve's value in one validation record: the heard one (as calibrate measures); a
    record from before issue 41 holds one curve, on val clips."""
    return h["heard"][key] if "heard" in h else h[key]


def plateau(history: list[dict], window: int, slope: float) -> dict:
    """Where both val SI-SDR curves of f_M flatten (module docstring), with their slopes."""
    steps = np.array([h["step"] for h in history], float)
    for s in steps:
        sel = (steps >= s - window) & (steps <= s)
        if s < window or sel.sum() < 3:
            continue
        vals = {k: [value(h, k) for h, m in zip(history, sel, strict=True) if m] for k in CURVES}
        rise = {k: float(np.polyfit(steps[sel], vals[k], 1)[0] * 1000.0) for k in CURVES}
        if all(r < slope for r in rise.values()):
            return {"step": int(s), "window": window, "criterion_db_per_1000_steps": slope,
                    "rise_db_per_1000_steps": {k: round(r, 3) for k, r in rise.items()},
                    "val_db_over_window": {k: round(float(np.mean(vals[k])), 3)
                                           for k in CURVES}}  # fmt: skip
    return {"step": None, "window": window, "criterion_db_per_1000_steps": slope,
            "note": "not reached within the run"}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--mini", type=Path, required=True, help="calibrate's JSON at --preset mini")
    p.add_argument("--cpu", type=Path, required=True, help="calibrate's JSON at --preset cpu")
    p.add_argument("--pretrain", type=Path, required=True,
                   help="the mini separator run (or its publication): history.json, "
                   "pretrain_metrics.json, run.json")  # fmt: skip
    p.add_argument("--pretrain-wall-s", type=float, default=None,
                   help="the pretraining's measured wall time (s), bake excluded")
    p.add_argument("--window", type=int, default=3000, help="plateau window (steps)")
    p.add_argument("--slope", type=float, default=0.1,
                   help="plateau criterion: rise below this many dB per 1000 steps")
    p.add_argument("--note", default="", help="a line on where the inputs come from")
    p.add_argument("--out", type=Path, default=Path("docs/results/mini_val.json"))
    args = p.parse_args(argv)
    runs = {}
    for name in ("mini", "cpu"):
        path = getattr(args, name)
        if not path.is_file():
            p.error(f"--{name}: {path} is not a file")
        runs[name] = json.loads(path.read_text())
    differ = [k for k in SAME if runs["mini"].get(k) != runs["cpu"].get(k)]
    if differ:
        p.error(f"--mini and --cpu come from different calibrate commands ({', '.join(differ)} "
                "differ): they would not score the same episodes")  # fmt: skip
    hist_path = args.pretrain / "history.json"
    if not hist_path.is_file():
        p.error(f"--pretrain: {hist_path} is not a file")
    history = json.loads(hist_path.read_text())
    bands = runs["mini"]["separator_minus_mixture_db_by_band"]
    floor = {"target": f"f_M - mixture >= {FLOOR_DB} dB in every distance band",
             "met": all(b["mean_db"] >= FLOOR_DB for b in bands),
             "by_band": [{"lo": b["lo"], "hi": b["hi"], "mini_db": round(b["mean_db"], 3),
                          "cpu_db": round(c["mean_db"], 3), "n": b["n"]}
                         for b, c in zip(bands, runs["cpu"]["separator_minus_mixture_db_by_band"],
                                         strict=True)]}  # fmt: skip
    metrics = json.loads((args.pretrain / "pretrain_metrics.json").read_text())
    out = {
        "split": runs["mini"]["split"], "sounds": runs["mini"]["sounds"],
        "seed": runs["mini"]["seed"], "episodes": runs["mini"]["episodes"],
        "quality_floor": floor,
        "pretraining": {"run": str(args.pretrain), "steps": metrics["step"],
                        "batch_size": metrics["batch_size"], "final_val": metrics["val"],
                        "wall_s": args.pretrain_wall_s,
                        "plateau": plateau(history, args.window, args.slope)},
        "calibration": {name: {k: r.get(k) for k in STATS} for name, r in runs.items()},
        "sources": {"mini": str(args.mini), "cpu": str(args.cpu)},
        **({"note": args.note} if args.note else {}),
    }  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps({"floor_met": floor["met"], "plateau": out["pretraining"]["plateau"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
