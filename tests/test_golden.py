"""The golden digest (tests/golden_digest.py) recomputed and compared with the one recorded at
f81d6f4, before the upper floors were redesigned: no refactor may change a number.

The names and hashes (run directories of the README's commands and of reproduce.py's steps,
world / acoustics / sound bank and config hashes) take a fraction of a second and run in CI.
The math (a tiny world, pretraining, a chunk of every learner kind, an f_R adaptation, an
evaluation batch) compiles eleven programs, about four minutes on the 2-core machine, so it
is marked slow: run it with `pytest -m slow tests/test_golden.py` (or `python
tests/golden_digest.py`) before landing any change to rl/, agents/, nets/, env/ or the drivers.
On a CPU with AVX-512 it compares with `golden/digest_avx512.json` (gd.DIGEST_AVX512 says why).
"""

from __future__ import annotations

import json

import golden_digest as gd
import pytest


def _want(path=gd.DIGEST) -> dict:
    return gd.flatten_names(json.loads(path.read_text()))


def test_run_directories_and_bank_hashes_unchanged():
    want = {k: v for k, v in _want().items() if k.startswith("names/")}
    got = gd.flatten_names({"names": gd.names_and_hashes()})
    problems, _, _ = gd.compare(got, want)
    assert not problems, "\n".join(problems)
    assert len(want) >= 15  # README commands and reproduce steps were all recorded


def test_compare_catches_a_changed_leaf():
    """The comparison itself: bit-identical passes, a 1e-7 relative change passes within
    tolerance, a 1e-3 change and an integer change fail."""
    import numpy as np

    x = np.linspace(-1, 1, 1000, dtype=np.float32)
    ref = {"a": gd._leaf_summary(x), "i": gd._leaf_summary(np.arange(5))}
    assert gd.compare({"a": gd._leaf_summary(x), "i": ref["i"]}, ref) == ([], 2, 0)
    near = x * np.float32(1 + 1e-7) + np.float32(1e-9)
    assert gd.compare({"a": gd._leaf_summary(near), "i": ref["i"]}, ref)[0] == []
    far = x.copy()
    far[10] += 1e-3 * 10
    assert gd.compare({"a": gd._leaf_summary(far), "i": ref["i"]}, ref)[0]
    assert gd.compare({"a": ref["a"], "i": gd._leaf_summary(np.arange(5) + 1)}, ref)[0]


@pytest.mark.slow
def test_golden_math_unchanged():
    got = gd.flatten_names(gd.compute())
    problems, exact, close = gd.compare(got, _want(gd.math_digest_path()))
    assert not problems, f"{len(problems)} leaves differ:\n" + "\n".join(problems[:40])
    assert exact + close > 1000


def test_both_isa_digests_record_the_same_names_and_leaves():
    """The AVX-512 digest is the same run on another ISA: same names, same leaves, same shapes."""
    a, b = json.loads(gd.DIGEST.read_text()), json.loads(gd.DIGEST_AVX512.read_text())
    assert a["names"] == b["names"]
    assert sorted(a) == sorted(b)
    assert all(a[k].get("shape") == b[k].get("shape") for k in a if k != "names")
