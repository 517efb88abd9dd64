"""Bank pytrees and their on-disk contract: schema, atomic save, validated load.

A *bank* is a pytree of dense NumPy/JAX arrays that the jitted run half receives as an
argument (never closed over). On disk a bank is one `.npz` file (uncompressed zip, no pickle)
holding its arrays plus a `__meta__` JSON record with:

* `kind` (e.g. "scene_bank") and `schema_version`,
* `config_hash` of the config it was baked from,
* `checksum`: sha256 over every array's name, dtype, shape and bytes, so a tampered or
  partially overwritten file is refused,
* free-form metadata (scene names, class names, ...).

`load_bank` checks all of that plus each field's dtype and (symbolic) shape, then the bank's
own `validate` hook (index ranges, finiteness), and raises `BankError` naming the file and the
field. `save_bank` writes to a temporary file in the same folder and renames it, so an
interrupted bake never leaves a file that loads.

Hashing a multi-GB bank takes a minute or more on a CPU machine, and every training or
evaluation process loads its banks again. So a full check leaves a stamp beside the file
(`<file>.verified`: its size, mtime, inode and ctime, the schema, the fields checked); a later
load of the same, untouched file skips only the checksums. Every load runs the value checks
whose failure would make a run silently wrong (finiteness, index ranges, the graph's geodesics,
physical bounds): they cost a few seconds at most. The ctime is what `touch -r` cannot restore,
so a file rewritten in place that keeps its inode and size and gets its mtime back is fully
checked again; `verify="full"` always checks everything.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import tempfile
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from m2h_jax.errors import (
    BankError,  # re-exported: banks.BankError
    writing,
)

SCHEMA_VERSION = 2
_EPOCH = (1980, 1, 1, 0, 0, 0)


@dataclasses.dataclass(frozen=True)
class FieldSpec:
    """Expected dtype and shape of one bank array; shape entries are ints or symbol names."""

    dtype: str
    shape: tuple[int | str, ...]


# --------------------------------------------------------------------------------------------
# Generic file I/O
# --------------------------------------------------------------------------------------------


def _array_digest(name: str, a: np.ndarray) -> str:
    a = np.ascontiguousarray(a)
    h = hashlib.sha256(f"{name}|{a.dtype.str}|{a.shape}|".encode())
    h.update(memoryview(a).cast("B"))
    return h.hexdigest()


def _checksums(arrays: Mapping[str, np.ndarray]) -> dict[str, str]:
    """sha256 per array (so a partial load, e.g. without depth, still verifies what it reads)."""
    return {name: _array_digest(name, arrays[name]) for name in sorted(arrays)}


def save_bank(
    path: str | Path,
    kind: str,
    arrays: Mapping[str, np.ndarray],
    config_hash: str,
    meta: Mapping[str, Any] | None = None,
) -> Path:
    """Atomically write `arrays` (+ metadata) as a versioned bank file."""
    path = Path(path)
    arrays = {k: np.ascontiguousarray(np.asarray(v)) for k, v in arrays.items()}
    record = {
        "kind": kind,
        "schema_version": SCHEMA_VERSION,
        "config_hash": config_hash,
        "checksums": _checksums(arrays),
        "meta": dict(meta or {}),
    }
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    size = sum(a.nbytes for a in arrays.values()) / 2**20
    try:
        with writing(path, f"writing a {size:.1f} MB {kind}"):
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(tmp, "wb") as f:
                with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_STORED,
                                     allowZip64=True) as zf:  # fmt: skip
                    # Fixed timestamps: the same bank gives the same bytes (determinism tests).
                    zf.writestr(zipfile.ZipInfo("__meta__.json", _EPOCH), json.dumps(record))
                    for name, a in arrays.items():  # streamed: no in-memory copy of the array
                        info = zipfile.ZipInfo(f"{name}.npy", _EPOCH)
                        with zf.open(info, "w", force_zip64=a.nbytes > 2**30) as out:
                            np.lib.format.write_array(out, a, allow_pickle=False)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
    finally:
        with contextlib.suppress(OSError):  # nothing half-written stays (nor a second fault)
            tmp.unlink(missing_ok=True)
    return path


def read_bank_meta(path: str | Path) -> dict:
    """Read only the `__meta__` record of a bank file (cheap)."""
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as zf:
            return json.loads(zf.read("__meta__.json"))
    except FileNotFoundError:
        raise BankError(f"{path}: bank file not found") from None
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError, OSError, EOFError) as e:
        raise BankError(
            f"{path}: not a valid bank file (truncated or corrupt: {e.__class__.__name__})"
        ) from None


def _stamp_path(path: Path) -> Path:
    return path.with_name(path.name + ".verified")


def _stat_key(path: Path) -> list[int]:
    # ctime too: any write (or `touch -r`, which restores mtime) moves it, and no call sets it.
    st = path.stat()
    return [st.st_size, st.st_mtime_ns, st.st_ino, st.st_ctime_ns]


def _verified_fields(path: Path) -> set[str]:
    """The fields a stamp vouches for: those fully checked in this very file (else none)."""
    try:
        stamp = json.loads(_stamp_path(path).read_text())
        if stamp.get("stat") == _stat_key(path) and stamp.get("schema_version") == SCHEMA_VERSION:
            return set(stamp.get("fields", ()))
    except (OSError, ValueError):
        pass
    return set()


def _write_stamp(path: Path, stat: list[int], fields: set[str]) -> None:
    """Record a full check (atomic; silently none where the folder is read-only)."""
    stamp = _stamp_path(path)
    tmp = stamp.with_name(f".{stamp.name}.tmp-{os.getpid()}")
    try:
        tmp.write_text(json.dumps({"stat": stat, "schema_version": SCHEMA_VERSION,
                                   "fields": sorted(fields)}))  # fmt: skip
        os.replace(tmp, stamp)
    except OSError:
        with contextlib.suppress(OSError):  # read-only: the cleanup fails the same way
            tmp.unlink(missing_ok=True)


def load_bank(
    path: str | Path,
    kind: str,
    specs: Mapping[str, FieldSpec],
    expected_hash: str | None = None,
    skip: tuple[str, ...] = (),
    validate: Callable[[dict[str, np.ndarray], str], Any] | None = None,
    verify: str = "stamp",
) -> tuple[dict[str, np.ndarray], dict]:
    """Load and check a bank file; return (arrays, record). Fields in `skip` are not read.

    `validate(arrays, where)` is the bank's own value check (ranges, finiteness, graph,
    physical bounds); it runs on every load, as does the finiteness part of the spec check.
    `verify`: "stamp" skips the checksums when a stamp shows that this untouched file was
    fully checked before, for every field read now; "full" always runs them. A full check
    writes the stamp.
    """
    if verify not in ("stamp", "full"):
        raise ValueError(f"load_bank: verify must be 'stamp' or 'full', got {verify!r}")
    path = Path(path)
    record = read_bank_meta(path)
    if record.get("kind") != kind:
        raise BankError(f"{path}: holds a {record.get('kind')!r}, expected a {kind!r}")
    if record.get("schema_version") != SCHEMA_VERSION:
        raise BankError(
            f"{path}: schema_version {record.get('schema_version')} != {SCHEMA_VERSION}; "
            "re-bake it (python -m m2h_jax.bake)"
        )
    if expected_hash is not None and record.get("config_hash") != expected_hash:
        raise BankError(
            f"{path}: baked from config {record.get('config_hash')}, expected {expected_hash}"
        )
    arrays: dict[str, np.ndarray] = {}
    try:
        stat = _stat_key(path)  # before reading: a rewrite meanwhile cannot get stamped
        with zipfile.ZipFile(path) as zf:
            names = {n[:-4] for n in zf.namelist() if n.endswith(".npy")}
            for field_name in specs:
                if field_name not in names:
                    raise BankError(f"{path}: field {field_name!r} is missing")
            for name in sorted(names - set(skip)):
                with zf.open(f"{name}.npy") as f:  # read in chunks, not via one bytes copy
                    arrays[name] = np.lib.format.read_array(f, allow_pickle=False)
    except BankError:
        raise
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as e:
        raise BankError(
            f"{path}: not a valid bank file (truncated or corrupt: {e.__class__.__name__}: {e})"
        ) from None
    stamped = _verified_fields(path)
    trusted = verify == "stamp" and set(arrays) <= stamped
    if not trusted:
        sums = record.get("checksums") or {}
        for name, a in arrays.items():
            if sums.get(name) != _array_digest(name, a):
                raise BankError(
                    f"{path}: field {name!r} checksum mismatch (file modified or damaged)"
                )
    check_specs(arrays, specs, str(path), values=validate is None)  # validate scans values
    if validate is not None:
        validate(arrays, str(path))
    if not trusted:
        _write_stamp(path, stat, set(arrays) | stamped)
    return arrays, record


def damaged_bank(path: Path, e: BankError) -> BankError:
    """The one refusal of a damaged cached bank, world, acoustics and sounds alike. A cached
    bank is baked again only when stale (another config or schema); a damaged file (a
    failing disk, a stray write) is named, never replaced without a word."""
    detail = str(e).removeprefix(f"{path}: ")
    return BankError(f"{path}: damaged cached bank ({detail}); remove it and run the command "
                     "again to bake it afresh")  # fmt: skip


def load_cached(path: Path, load: Callable[[Path], Any]) -> Any:
    """`load(path)` of a bank the cache holds; a BankError becomes `damaged_bank`'s."""
    try:
        return load(path)
    except BankError as e:
        raise damaged_bank(Path(path), e) from None


def cache_state(path: Path, kind: str, expected_hash: str) -> str:
    """"missing", "fresh" (a `kind` bank of this schema baked from `expected_hash`) or
    "stale" (printed: it is baked again); an unreadable record is refused (damaged_bank)."""
    if not path.exists():
        return "missing"
    try:
        rec = read_bank_meta(path)
    except BankError as e:
        raise damaged_bank(path, e) from None
    got = (rec.get("kind"), rec.get("schema_version"), rec.get("config_hash"))
    if got == (kind, SCHEMA_VERSION, expected_hash):
        return "fresh"
    print(f"re-baking {path}: stale (config {got[2]}, schema {got[1]})")
    return "stale"


def check_writable(folder: Path, what: str) -> None:
    """Refuse before any work to bake `what` into a folder that cannot be written (a
    read-only $M2H_DATA): the bake would fail only once done."""
    from m2h_jax.paths import data_dir

    with writing(folder, f"baking {what} into $M2H_DATA={data_dir()}"):
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".probe-")
        os.close(fd)
        os.unlink(probe)


def cached_bank(
    path: Path,
    kind: str,
    expected_hash: str,
    bake: Callable[[], tuple[Any, dict]],
    save: Callable[[Path, Any, str, dict], Any],
) -> Path:
    """`path` if it holds a `kind` bank of this schema baked from `expected_hash`; otherwise
    bake it (`bake() -> (bank, meta)`) and save it. Only the metadata is read here: the full
    validation happens when the bank is loaded for use (load_cached)."""
    path = Path(path)
    if cache_state(path, kind, expected_hash) == "fresh":
        return path
    check_writable(path.parent, f"the {kind}")
    bank, meta = bake()
    save(path, bank, expected_hash, meta)
    return path


def check_specs(
    arrays: Mapping[str, np.ndarray],
    specs: Mapping[str, FieldSpec],
    where: str,
    values: bool = True,
) -> dict[str, int]:
    """Check dtypes and symbolic shapes consistently across fields, and with `values` that
    float fields are finite; return the symbol sizes."""
    dims: dict[str, int] = {}
    for name, spec in specs.items():
        if name not in arrays:
            raise BankError(f"{where}: field {name!r} is missing")
        a = arrays[name]
        if np.dtype(a.dtype) != np.dtype(spec.dtype):
            raise BankError(f"{where}: field {name!r} has dtype {a.dtype}, expected {spec.dtype}")
        if a.ndim != len(spec.shape):
            raise BankError(
                f"{where}: field {name!r} has shape {a.shape}, expected rank {len(spec.shape)} "
                f"{spec.shape}"
            )
        for axis, (n, want) in enumerate(zip(a.shape, spec.shape)):
            if isinstance(want, int):
                ok = n == want
            else:
                ok = dims.setdefault(want, n) == n
            if not ok:
                expect = want if isinstance(want, int) else f"{want}={dims[want]}"
                raise BankError(
                    f"{where}: field {name!r} axis {axis} has size {n}, expected {expect}"
                )
        if values and np.issubdtype(a.dtype, np.floating) and not all_finite(a):
            raise BankError(f"{where}: field {name!r} holds non-finite values")
    return dims


def all_finite(a: np.ndarray) -> bool:
    """np.isfinite(a).all(), on the bits for float16 (numpy's float16 arithmetic is ~10x
    slower than integer ops, and a default path-gain table holds ~300 M of them)."""
    if a.dtype == np.float16:
        return a.size == 0 or int(np.max(a.view(np.uint16) & 0x7C00)) < 0x7C00
    return bool(np.all(np.isfinite(a)))


def nonneg_max(a: np.ndarray) -> float | None:
    """max(a) if every entry is >= 0 (a finite), else None; one integer pass for float16:
    the bit patterns of non-negative floats order as their values."""
    if a.size == 0:
        return 0.0
    if a.dtype != np.float16:
        lo, hi = np.min(a), np.max(a)
        return float(hi) if lo >= 0 else None
    top = int(np.max(a.view(np.uint16)))
    if top > 0x8000:  # a sign bit on a non-zero value
        return None
    if top == 0x8000:  # -0 only: the largest value hides behind it
        top = int(np.max(a.view(np.uint16) & 0x7FFF))
    return float(np.uint16(top).view(np.float16))


def require(cond: bool, where: str, field_name: str, msg: str) -> None:
    if not cond:
        raise BankError(f"{where}: field {field_name!r} {msg}")


def stack_padded(items: list[np.ndarray], pad_axes: tuple[int, ...], fill: Any = 0) -> np.ndarray:
    """Stack arrays along a new axis 0, padding the given axes to their max size with `fill`."""
    shape = list(items[0].shape)
    for ax in pad_axes:
        shape[ax] = max(it.shape[ax] for it in items)
    out = np.full((len(items), *shape), fill, dtype=items[0].dtype)
    for i, it in enumerate(items):
        out[(i, *tuple(slice(0, n) for n in it.shape))] = it
    return out
