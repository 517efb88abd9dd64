"""Same math as f81d6f4 (issue 25): the faster chunk computes what the old one did.

tests/same_math.py runs one near-target pi_Q chunk and one far-target pi_N chunk with
`nets.impl=fast` and `plain` on the golden digest's explicit config (128x128 views) and compares
their losses and updated parameters, per leaf ||new - ref|| / ||ref|| <= 1e-5, with the values
recorded once from f81d6f4's code (tests/golden/same_math_f81d6f4.npz). Four chunk compiles:
about five minutes on the CI machine, so slow.
"""

from __future__ import annotations

import numpy as np
import pytest
import same_math


def test_compare_catches_a_moved_leaf() -> None:
    ref = {"a": np.ones(1000, np.float32), "b": np.float32(2.0)}
    assert same_math.compare(dict(ref), ref) == []
    moved = {**ref, "a": ref["a"] * (1 + 3e-5)}
    assert [p.split(":")[0] for p in same_math.compare(moved, ref)] == ["a"]
    assert same_math.compare({"a": ref["a"]}, ref) == ["b: missing"]


@pytest.mark.parametrize("path", [same_math.REFERENCE, same_math.REFERENCE_AVX512])
def test_reference_covers_every_case(path) -> None:
    want = np.load(path)
    for name, _ in same_math.CASES:
        for impl in same_math.IMPLS:
            kinds = {k.split("/")[2] for k in want.files if k.startswith(f"{name}/{impl}/")}
            assert kinds == {"metrics", "policy", "refiner", "refiner_stats"}, (name, impl)


@pytest.mark.slow
def test_one_chunk_equals_f81d6f4() -> None:
    got = same_math.compute(same_math.HERE.parent)
    problems = same_math.compare(got, dict(np.load(same_math.reference())))
    assert not problems, "\n".join(problems[:20])
