"""The CPU's vector ISA, for the recorded references that depend on it (golden digest, same math).

Only numpy here: same_math.compute() imports the golden adapter of whichever tree it runs, so
this must not import it first."""

from __future__ import annotations

from pathlib import Path


def has_avx512() -> bool:
    """True where numpy dispatches its AVX-512 (X86_V4) kernels."""
    from numpy._core._multiarray_umath import __cpu_features__ as f

    return bool(f.get("X86_V4") or f.get("AVX512_SKX"))


def for_this_cpu(avx2: Path, avx512: Path) -> Path:
    """The reference recorded on this CPU's ISA."""
    return avx512 if has_avx512() else avx2
