"""Error types shared by every layer (no heavy imports here), and the one way a command line
reports them: `error: <one line>` on stderr, exit status 2; an interrupt (Ctrl-C) is one line
and exit status 130. Tracebacks are for bugs only.

`guard(body)` is that one path: every command line runs its work through it. A write that the
filesystem refuses (full, over quota or a file size limit, read-only, not permitted) is a
fault the user can fix too: `writing(path, what)` names the file where it happens, and
`guard` names `OSError.filename` for one met anywhere else."""

from __future__ import annotations

import _thread
import contextlib
import errno
import logging
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, NoReturn


class M2HError(Exception):
    """Bad input or data the user can fix (a config value, a bank file, a missing folder):
    its message is one line naming the key, file or flag and what was expected."""


class ConfigError(M2HError, ValueError):
    """A bad configuration value; the message names the dotted key."""


class BankError(M2HError, ValueError):
    """A bank file that cannot be used; the message names the file and the field."""


class DiskError(M2HError, OSError):
    """A write the filesystem refused; the message names the path and what to do."""

    def __str__(self) -> str:  # the message alone, without OSError's "[Errno 28] "
        return self.strerror or super().__str__()


EXIT_USER_ERROR = 2
EXIT_INTERRUPTED = 130

# errno -> (what happened, what to do about it)
_FREE = "free space there or write elsewhere ($M2H_DATA for banks, --run-dir / --out for runs)"
_WRITABLE = "point $M2H_DATA (banks) or --run-dir / --out (runs) to a folder you can write"
DISK_FAULTS = {
    errno.ENOSPC: ("no space left on the device", _FREE),
    errno.EDQUOT: ("disk quota exceeded", _FREE),
    errno.EFBIG: ("file too large for the filesystem or this process's file size limit",
                  _FREE),  # fmt: skip
    errno.EROFS: ("read-only file system", _WRITABLE),
    errno.EACCES: ("permission denied", "fix its permissions or use another folder"),
    errno.EPERM: ("operation not permitted", "fix its permissions or use another folder"),
}
# Faults only a write meets: recognised by their message too.
_WRITE_ONLY = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS)


def require(cond: bool, key: str, msg: str) -> None:
    """Raise ConfigError(f"{key}: {msg}") unless `cond` holds."""
    if not cond:
        raise ConfigError(f"{key}: {msg}")


def one_line(e: BaseException) -> str:
    """The message of `e` on one line (a multi-line message is joined with ' | ')."""
    return " | ".join(line.strip() for line in str(e).splitlines() if line.strip())


def report(e: BaseException) -> int:
    """Print `error: <one line>` on stderr; return the exit status of a user error (2)."""
    print(f"error: {one_line(e)}", file=sys.stderr, flush=True)
    return EXIT_USER_ERROR


def refused_write(e: BaseException) -> OSError | None:
    """The OSError of a refused write in `e` or its causes, or None. orbax and tensorstore
    wrap it in their own types, some keeping only its message ("No space left on device")."""
    seen = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, OSError) and e.errno in DISK_FAULTS:
            return e
        code = next((n for n in _WRITE_ONLY if os.strerror(n) in str(e)), None)
        if code is not None:
            return OSError(code, os.strerror(code), getattr(e, "filename", None))
        e = e.__cause__ or e.__context__
    return None


def disk_error(e: OSError, path: str | Path | None = None, what: str = "",
               fix: str | None = None) -> DiskError:  # fmt: skip
    """One line for a refused write: the path, what was being written, why, what to do
    (`fix`, else the usual remedy for its errno)."""
    where = path if path is not None else (e.filename or "a file")
    why, usual = DISK_FAULTS[e.errno]
    doing = f" ({what})" if what else ""
    return DiskError(e.errno, f"{where}: {why}{doing}; {fix or usual}")


@contextlib.contextmanager
def writing(path: str | Path, what: str = "", fix: str | None = None) -> Iterator[None]:
    """Turn a refused write inside the block into a DiskError naming `path` (the caller
    cleans up its own temporary files: it knows which they are)."""
    try:
        yield
    except DiskError:
        raise
    except Exception as e:
        bad = refused_write(e)
        if bad is None:
            raise
        raise disk_error(bad, path, what, fix) from None


@contextlib.contextmanager
def replacing(path: Path, what: str) -> Iterator[Path]:
    """A temporary file beside `path` to write, renamed onto it once the block ends (removed
    if it fails); a refused write becomes a DiskError naming `path`."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with writing(path, what):
            path.parent.mkdir(parents=True, exist_ok=True)
            yield tmp
            os.replace(tmp, path)
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)


class MuteRefusedWrites(logging.Filter):
    """Drops a library's log record of a refused write (orbax logs the exception of each
    of its writer threads, traceback and all, before re-raising it to the caller, who
    reports it in one line); every other record passes."""

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        return exc is None or refused_write(exc) is None


def _close_progress_bars() -> None:
    """End the tqdm bars an interrupt left open, so that its line starts a line of its own."""
    tqdm = sys.modules.get("tqdm")
    for bar in list(getattr(getattr(tqdm, "tqdm", None), "_instances", ())):
        bar.close()


def _redelivering(hook: Callable[[Any], None]) -> Callable[[Any], None]:
    """An unraisable hook for `hook`'s place: a Ctrl-C that lands in code Python cannot raise
    from (a gc callback: JAX frees XLA buffers in one) is printed as "Exception ignored" and
    lost; it is delivered again instead."""

    def redeliver(unraisable: Any) -> None:
        if isinstance(unraisable.exc_value, KeyboardInterrupt):
            _thread.interrupt_main()
        else:
            hook(unraisable)

    return redeliver


def guard(body: Callable[[], int], interrupted: str = "nothing half-written is kept") -> int:
    """Run a command line's `body`: its exit status, or for a known fault one stderr line and
    2 (M2HError, a refused write) or 130 (KeyboardInterrupt; `interrupted` says what is
    kept and how to continue)."""
    hook = sys.unraisablehook
    sys.unraisablehook = _redelivering(hook)
    try:
        return body()
    except M2HError as e:
        return report(e)
    except KeyboardInterrupt:
        _close_progress_bars()
        print(f"interrupted: {interrupted}", file=sys.stderr, flush=True)
        return EXIT_INTERRUPTED
    except Exception as e:
        bad = refused_write(e)
        if bad is None:
            raise
        return report(disk_error(bad))
    finally:
        sys.unraisablehook = hook


def exit_process(code: int) -> NoReturn:
    """End a command-line process with `code`. After an interrupt it ends at once
    (os._exit): XLA's compile threads may still run, and tearing the interpreter down beside
    them can crash it; every file was written atomically and is flushed already."""
    if code == EXIT_INTERRUPTED:
        mp_util = sys.modules.get("multiprocessing.util")
        if mp_util is not None:  # what exit runs for multiprocessing: the pools' semaphores
            mp_util._exit_function()  # are unlinked (else its resource tracker warns of each)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)
