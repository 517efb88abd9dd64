"""Benchmark: f_B U-Net forward and forward+backward samples/s, JAX (fast / plain) vs PyTorch CPU.

For each width preset (``paper``, ``cpu``) and batch size (16, 64) it times, in one process and
interleaved round-robin so that background load hits every column alike:
  * ``fwd``: inference (BatchNorm on running statistics), mixture in -> ratio mask out;
  * ``fwd+bwd``: a training step's gradient (BatchNorm on batch statistics, L1 loss), params only;
for our f_B (``impl=fast`` and ``impl=plain``) and the same U-Net written in PyTorch (same slicing,
class plane, layers, bias-free convs before BN). Each figure is the best of all timed calls
(min is the estimate least disturbed by other processes); the per-round spread is printed.

Achieved FLOP/s are the U-Net's analytic convolution FLOPs (2 * MACs; fwd+bwd = 3x fwd) per second,
as a fraction of the matmul peak measured in the same run (float32 jnp matmul, best of sizes).

    python benchmarks/nets.py [--presets paper cpu] [--batches 16 64] [--rounds 3] [--reps 3]
                              [--no-torch] [--no-plain]

Prints a table and one final JSON line with all figures, ours/torch ratios and the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.machine import machine_info  # noqa: E402
from m2h_jax import nets

N_BINS, N_FRAMES, N_CH = 512, 32, 2



def unet_flops(widths: tuple[int, ...], c_in: int = 33, c_out: int = 32, hw: int = 32) -> int:
    """Forward FLOPs (2 * MACs) of the f_B U-Net convolutions (dense count, padding taps too)."""
    flops, c, h = 0, c_in, hw
    for w in widths:
        h //= 2
        flops += 2 * h * h * 16 * c * w
        c = w
    skips = list(widths[:-1][::-1])
    for i, o in enumerate([*skips, c_out]):
        flops += 2 * h * h * 16 * c * o  # transposed conv: every input pixel x 16 taps
        h *= 2
        c = o + (skips[i] if i < len(skips) else 0)
    return flops + 2 * h * h * c * c_out  # final 1x1


def measure_peak(reps: int = 5) -> float:
    """Best float32 matmul FLOP/s over a few square sizes."""
    best = 0.0
    mm = jax.jit(lambda a, b: a @ b)
    for n in (1024, 2048, 3072):
        rng = np.random.default_rng(n)
        a = jnp.asarray(rng.standard_normal((n, n), np.float32))
        b = jnp.asarray(rng.standard_normal((n, n), np.float32))
        mm(a, b).block_until_ready()
        for _ in range(reps):
            t = time.perf_counter()
            mm(a, b).block_until_ready()
            best = max(best, 2 * n**3 / (time.perf_counter() - t))
    return best


# ----------------------------------------------------------------------------- JAX f_B


def jax_fns(cfg: nets.NetConfig, batch: int) -> tuple[Callable[[], Any], Callable[[], Any], float]:
    """(forward call, forward+backward call, compile seconds) for our f_B."""
    f_b = nets.BinauralSeparator(cfg)
    key = jax.random.key(0, impl="rbg")  # threefry compiles very slowly on XLA:CPU
    rng = np.random.default_rng(0)
    mix = jnp.asarray(rng.uniform(0, 3, (batch, N_BINS, N_FRAMES, N_CH)).astype(np.float32))
    cls = jnp.arange(batch) % 11
    target = jnp.asarray(rng.uniform(0, 1, mix.shape).astype(np.float32))
    variables = jax.jit(lambda: f_b.init(key, mix, cls, train=False))()

    @jax.jit
    def fwd(variables: Any, mix: jax.Array, cls: jax.Array) -> jax.Array:
        return f_b.apply(variables, mix, cls, train=False)

    @jax.jit
    def fwd_bwd(variables: Any, mix: jax.Array, cls: jax.Array, target: jax.Array) -> Any:
        def loss(params: Any) -> tuple[jax.Array, Any]:
            mask, upd = f_b.apply(
                {"params": params, "batch_stats": variables["batch_stats"]}, mix, cls,
                train=True, mutable=["batch_stats"],
            )
            return jnp.mean(jnp.abs(mask * jnp.expm1(mix) - target)), upd

        return jax.grad(loss, has_aux=True)(variables["params"])

    t0 = time.perf_counter()
    jax.block_until_ready(fwd(variables, mix, cls))
    jax.block_until_ready(fwd_bwd(variables, mix, cls, target))
    compile_s = time.perf_counter() - t0
    return (
        lambda: jax.block_until_ready(fwd(variables, mix, cls)),
        lambda: jax.block_until_ready(fwd_bwd(variables, mix, cls, target)),
        compile_s,
    )


# ----------------------------------------------------------------------------- PyTorch f_B


def torch_fns(widths: tuple[int, ...], batch: int) -> tuple[Callable[[], Any], Callable[[], Any]]:
    """The same f_B in PyTorch (NCHW, as the original code)."""
    import torch
    from torch import nn

    torch.set_num_threads(os.cpu_count() or 1)

    def down(i: int, o: int) -> nn.Module:
        return nn.Sequential(nn.Conv2d(i, o, 4, 2, 1, bias=False), nn.BatchNorm2d(o),
                             nn.LeakyReLU(0.2, True))

    def up(i: int, o: int) -> nn.Module:
        return nn.Sequential(nn.ConvTranspose2d(i, o, 4, 2, 1, bias=False), nn.BatchNorm2d(o),
                             nn.ReLU(True))

    class UNet(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            c, self.downs = 33, nn.ModuleList()
            for w in widths:
                self.downs.append(down(c, w))
                c = w
            skips = list(widths[:-1][::-1])
            self.ups = nn.ModuleList()
            for i, o in enumerate([*skips, 32]):
                self.ups.append(up(c, o))
                c = o + (skips[i] if i < len(skips) else 0)
            self.final = nn.Conv2d(32, 32, 1)

        def forward(self, mix: torch.Tensor, cls: torch.Tensor) -> torch.Tensor:
            b = mix.shape[0]
            x = mix.permute(0, 3, 1, 2).reshape(b, N_CH, 16, 32, N_FRAMES).reshape(b, 32, 32, -1)
            plane = (cls.float() + 1.0)[:, None, None, None].expand(b, 1, 32, N_FRAMES)
            x = torch.cat([x, plane], 1)
            feats = []
            for m in self.downs:
                x = m(x)
                feats.append(x)
            skips = feats[:-1][::-1]
            for i, m in enumerate(self.ups):
                x = m(x)
                if i < len(skips):
                    x = torch.cat([x, skips[i]], 1)
            y = torch.relu(self.final(x))
            return y.reshape(b, N_CH, 16, 32, N_FRAMES).reshape(b, N_CH, N_BINS, N_FRAMES).permute(
                0, 2, 3, 1
            )

    torch.manual_seed(0)
    model = UNet()
    mix = torch.rand(batch, N_BINS, N_FRAMES, N_CH) * 3
    cls = torch.arange(batch) % 11
    target = torch.rand(mix.shape)

    def fwd() -> Any:
        model.eval()
        with torch.no_grad():
            return model(mix, cls)

    def fwd_bwd() -> Any:
        model.train()
        model.zero_grad(set_to_none=True)
        loss = (model(mix, cls) * torch.expm1(mix) - target).abs().mean()
        loss.backward()
        return loss

    fwd()
    fwd_bwd()
    return fwd, fwd_bwd


# ----------------------------------------------------------------------------- driver


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--presets", nargs="+", default=["paper", "cpu"])
    ap.add_argument("--batches", nargs="+", type=int, default=[16, 64])
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds over all columns")
    ap.add_argument("--reps", type=int, default=3, help="timed calls per column per round")
    ap.add_argument("--no-torch", action="store_true")
    ap.add_argument("--no-plain", action="store_true", help="skip the (slow) plain XLA convs")
    args = ap.parse_args()
    load_start = os.getloadavg()[0]  # other processes slow both sides, torch's threads most

    torch_note = None
    if not args.no_torch:
        try:
            import torch

            torch_version: str | None = torch.__version__
        except ImportError:
            torch_version, torch_note = None, "torch not importable: torch columns skipped"
    else:
        torch_version, torch_note = None, "--no-torch: torch columns skipped"

    impls = ["fast"] + ([] if args.no_plain else ["plain"])
    fns: dict[tuple[str, int, str, str], Callable[[], Any]] = {}
    compile_s: dict[str, float] = {}
    for name in args.presets:
        widths = nets.preset(name).unet_widths
        for b in args.batches:
            for impl in impls:
                f, fb, cs = jax_fns(nets.preset(name, impl=impl), b)
                fns[(name, b, impl, "fwd")], fns[(name, b, impl, "fwd+bwd")] = f, fb
                compile_s[f"{name}/b{b}/{impl}"] = round(cs, 2)
            if torch_version:
                fns[(name, b, "torch", "fwd")], fns[(name, b, "torch", "fwd+bwd")] = torch_fns(
                    widths, b
                )
    peak = measure_peak()

    times: dict[tuple[str, int, str, str], list[float]] = {k: [] for k in fns}
    round_best: dict[tuple[str, int, str, str], list[float]] = {k: [] for k in fns}
    for _ in range(args.rounds):
        for key, fn in fns.items():
            ts = []
            reps = 1 if key[2] == "plain" and key[3] == "fwd+bwd" else args.reps  # plain is slow
            for _ in range(reps):
                t0 = time.perf_counter()
                fn()
                ts.append(time.perf_counter() - t0)
            times[key] += ts
            round_best[key].append(min(ts))
        peak = max(peak, measure_peak(reps=2))  # peak re-measured between rounds as well

    results: dict[str, Any] = {}
    cpu = machine_info()["cpu"]
    print(f"machine: {cpu}, {os.cpu_count()} cores; matmul peak {peak / 1e9:.1f} GFLOP/s; "
          f"load average {load_start:.2f} at start, {os.getloadavg()[0]:.2f} now")
    if torch_note:
        print(f"note: {torch_note}")
    hdr = f"{'preset':6s} {'batch':>5s} {'mode':8s} {'impl':6s} {'samples/s':>10s} "
    hdr += f"{'ms/sample':>9s} {'GFLOP/s':>8s} {'%peak':>6s} {'spread':>7s}"
    print(hdr)
    for (name, b, impl, mode), ts in times.items():
        best = min(ts)
        fl = unet_flops(nets.preset(name).unet_widths) * (3 if mode == "fwd+bwd" else 1) * b
        rb = round_best[(name, b, impl, mode)]
        spread = (max(rb) - min(rb)) / min(rb)
        entry = {
            "samples_per_s": round(b / best, 2),
            "ms_per_sample": round(best / b * 1e3, 3),
            "gflops": round(fl / best / 1e9, 2),
            "frac_peak": round(fl / best / peak, 4),
            "round_spread": round(spread, 3),
        }
        results[f"{name}/b{b}/{mode}/{impl}"] = entry
        print(f"{name:6s} {b:5d} {mode:8s} {impl:6s} {entry['samples_per_s']:10.1f} "
              f"{entry['ms_per_sample']:9.2f} {entry['gflops']:8.1f} "
              f"{100 * entry['frac_peak']:5.1f}% {100 * spread:6.1f}%")
    ratios: dict[str, float] = {}
    for name in args.presets:
        for b in args.batches:
            for mode in ("fwd", "fwd+bwd"):
                ours = results[f"{name}/b{b}/{mode}/fast"]["samples_per_s"]
                for other in ("torch", "plain"):
                    key = f"{name}/b{b}/{mode}/{other}"
                    if key in results:
                        ratios[f"{name}/b{b}/{mode}/fast_over_{other}"] = round(
                            ours / results[key]["samples_per_s"], 3
                        )
    print("ratios (samples/s, ours fast / other):")
    for k, v in ratios.items():
        print(f"  {k:40s} {v:6.3f}")
    print(json.dumps({
        "benchmark": "nets",
        "figures": results,
        "ratios": ratios,
        "flops_per_sample_fwd": {n: unet_flops(nets.preset(n).unet_widths) for n in args.presets},
        "matmul_peak_gflops": round(peak / 1e9, 2),
        "compile_s": compile_s,
        "torch": torch_version,
        "note": torch_note,
        "machine": machine_info(load_average_1min_at_start=round(load_start, 2)),
        "rounds": args.rounds, "reps": args.reps,
    }))


if __name__ == "__main__":
    main()
