"""DenseRIRBank: one binaural RIR per (scene, receiver node, heading, source node), as
SoundSpaces ships them -- the pytree, its schema, validation, save / load (issue 9).

It is what an importer of real SoundSpaces data produces (`acoustics.soundspaces`), what the
reference env convolves with (`acoustics.dense.dense_rir_spectrum`), and what tests use to
drive the env with hand-made RIRs. Memory is S*N*4*N*2*L floats, so it is for small scenes or
a few scenes at a time; the default world uses the compact path tables of `acoustics.synth`.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from flax import struct

from m2h_jax.banks.io import (
    BankError,
    FieldSpec,
    check_specs,
    load_bank,
    read_bank_meta,
    require,
    save_bank,
)
from m2h_jax.banks.scene import NUM_HEADINGS


@struct.dataclass
class DenseRIRBank:
    """rir [S, N, 4, N, 2, L] float32: (scene, receiver node, heading, source node, ear, t).

    Ear 0 is the left ear. RIRs longer than 1 s are folded modulo 16000 samples at load, since
    a periodic 1-s source only ever sees the RIR modulo its period. `rir` may also be stored
    as float16 (half the memory; imported SoundSpaces banks use it) and with any L, e.g.
    truncated to the energy-decay length: each gathered RIR is cast to float32 and
    zero-padded to 1 s before its FFT.
    """

    rir: Any


DENSE_RIR_KIND = "dense_rir_bank"
DENSE_RIR_DTYPES = ("float16", "float32")


def dense_rir_specs(dtype: str) -> dict[str, FieldSpec]:
    """rir [S,N,4,N,2,L] (scene, receiver, heading, source, ear 0 = left, t) + node_mask [S,N]."""
    return {
        "rir": FieldSpec(dtype, ("S", "N", NUM_HEADINGS, "N", 2, "L")),
        "node_mask": FieldSpec("bool", ("S", "N")),
    }


def validate_dense_rir_arrays(a: Mapping[str, np.ndarray], where: str) -> None:
    """Storage dtype, shapes, finiteness, and silence on padded receivers/sources."""
    dtype = str(np.asarray(a["rir"]).dtype) if "rir" in a else DENSE_RIR_DTYPES[0]
    require(dtype in DENSE_RIR_DTYPES, where, "rir", f"dtype {dtype} not in {DENSE_RIR_DTYPES}")
    check_specs(a, dense_rir_specs(dtype), where)
    rir, mask = a["rir"], a["node_mask"]
    require(bool(np.all(mask[:, 0])), where, "node_mask", "every scene needs node 0")
    for s in range(mask.shape[0]):
        pad = ~mask[s]
        if not pad.any():  # per-scene files have no padding: skip the scan
            continue
        ok = not (np.any(rir[s][pad]) or np.any(rir[s][:, :, pad]))
        require(ok, where, "rir", f"scene {s}: padded nodes must hold silence")


def save_dense_rir_bank(
    path: str | Path,
    rir: np.ndarray,
    node_mask: np.ndarray,
    config_hash: str,
    meta: Mapping[str, Any] | None = None,
) -> Path:
    arrays = {"rir": np.asarray(rir), "node_mask": np.asarray(node_mask, bool)}
    validate_dense_rir_arrays(arrays, str(path))
    meta = {**dict(meta or {}), "rir_dtype": str(arrays["rir"].dtype)}
    return save_bank(path, DENSE_RIR_KIND, arrays, config_hash, meta)


def load_dense_rir_bank(
    path: str | Path, expected_hash: str | None = None
) -> tuple[dict[str, np.ndarray], dict]:
    """Load a dense RIR bank file -> ({'rir', 'node_mask'}, record); wrap the rir array in
    `DenseRIRBank` for the env."""
    dtype = str(read_bank_meta(path).get("meta", {}).get("rir_dtype", "float32"))
    if dtype not in DENSE_RIR_DTYPES:
        raise BankError(f"{path}: field 'rir' has dtype {dtype}, expected {DENSE_RIR_DTYPES}")
    arrays, record = load_bank(path, DENSE_RIR_KIND, dense_rir_specs(dtype), expected_hash,
                               validate=validate_dense_rir_arrays)  # fmt: skip
    return arrays, record
