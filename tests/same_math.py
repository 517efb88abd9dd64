"""Same math as f81d6f4 (issue 25): one policy chunk per case, its losses and updated parameters.

The throughput work may reformulate how a chunk computes, never what: for fixed seeds on the
golden digest's explicit config (tests/golden/config.yaml) with 128x128 views (so E_V takes
the cpu preset's conv paths), one chunk of near-target pi_Q and one of far-target pi_N, each
with `nets.impl=fast` (what the backend choice picks on CPU) and `plain` (what it picks on GPU
and TPU), must give the losses and the updated policy and f_R parameters that f81d6f4 gave,
per leaf ||new - ref|| / ||ref|| <= RTOL.

The reference was recorded once, from a worktree of 94bf9cd (its m2h_jax/ is byte-identical to
f81d6f4's, and its tests/golden_digest.py names that revision's functions):

    git worktree add /tmp/ref94 94bf9cd
    python tests/same_math.py --record /tmp/ref94

It is never re-recorded (once more per vector ISA: `reference()` picks the AVX-512 file on an
AVX-512 CPU, recorded there from the same worktree). `python tests/same_math.py` (or
`pytest -m slow tests/test_same_math.py`) compares the working tree against it.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from isa import for_this_cpu

HERE = Path(__file__).resolve().parent
REFERENCE = HERE / "golden" / "same_math_f81d6f4.npz"
# Recorded the same way on an AVX-512 CPU (Intel Xeon, 2026-12-20), where the bake's last bits
# differ (golden_digest.DIGEST_AVX512 says how).
REFERENCE_AVX512 = HERE / "golden" / "same_math_f81d6f4_avx512.npz"
RTOL = 1e-5
CASES = (("pi_Q", "near"), ("pi_N", "far"))
IMPLS = ("fast", "plain")


def overrides(impl: str) -> tuple[str, ...]:
    return ("render.width=128", "render.height=128", f"nets.impl={impl}")


def compute(tree: Path) -> dict[str, np.ndarray]:
    """Every case's chunk outputs, flat {case/impl/kind/path: array}, computed by the code of
    `tree` (its m2h_jax/ and its tests/golden_digest.py adapter)."""
    sys.path[:0] = [str(tree), str(tree / "tests")]
    import golden_digest as gd
    import jax

    import m2h_jax

    for mod, where in ((gd, tree / "tests"), (m2h_jax, tree / "m2h_jax")):
        assert Path(mod.__file__).resolve().parent == where.resolve(), mod.__file__
    out: dict[str, np.ndarray] = {}
    for impl in IMPLS:
        cfg = gd.golden_config(overrides(impl))
        t0 = time.perf_counter()
        banks = gd.golden_banks(cfg)
        _, seps = gd.pretraining(cfg, banks)
        for name, task in CASES:
            run, _ = gd.policy_chunk(cfg, task, "move2hear", seps, banks)
            st = run["state"]
            parts = {"metrics": run["metrics"], "policy": st.policy.params,
                     "refiner": st.refiner.params, "refiner_stats": st.refiner.batch_stats}
            for kind, sub in parts.items():
                for path, leaf in jax.tree_util.tree_flatten_with_path(sub)[0]:
                    out[f"{name}/{impl}/{kind}/{jax.tree_util.keystr(path)}"] = np.asarray(leaf)
        print(f"  {impl}: {time.perf_counter() - t0:.0f} s", flush=True)
    return out


def compare(got: dict[str, np.ndarray], want: dict[str, np.ndarray]) -> list[str]:
    """Problems: missing or extra leaves, shape changes, ||got - want|| / ||want|| > RTOL (for
    scalars a relative error with a floor of 1e-6 on |want|)."""
    problems = [f"{k}: missing" for k in sorted(set(want) - set(got))]
    problems += [f"{k}: not in the reference" for k in sorted(set(got) - set(want))]
    for k in sorted(set(got) & set(want)):
        a, b = np.asarray(got[k], np.float64), np.asarray(want[k], np.float64)
        if a.shape != b.shape:
            problems.append(f"{k}: shape {a.shape} != {b.shape}")
            continue
        err = np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-6)
        if not err <= RTOL:
            problems.append(f"{k}: relative error {err:.2e} > {RTOL}")
    return problems


def reference() -> Path:
    """The recorded reference this CPU's vector ISA can reproduce."""
    return for_this_cpu(REFERENCE, REFERENCE_AVX512)


def main(argv: list[str]) -> int:
    ref = reference()
    if argv[:1] == ["--record"]:
        got = compute(Path(argv[1]).resolve())
        tmp = ref.with_suffix(".tmp.npz")
        np.savez_compressed(tmp, **got)
        tmp.replace(ref)
        print(f"wrote {ref} ({len(got)} leaves)")
        return 0
    got = compute(HERE.parent)
    print(f"comparing with {ref.name}")
    want = dict(np.load(ref))
    problems = compare(got, want)
    print(f"{len(want)} reference leaves, {len(problems)} problems")
    for p in problems[:40]:
        print("  " + p)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
