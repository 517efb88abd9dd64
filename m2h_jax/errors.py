"""Error types shared by every layer (no heavy imports here), and the one way a command line
reports them: `error: <one line>` on stderr, exit status 2. Tracebacks are for bugs only."""

from __future__ import annotations

import sys


class M2HError(Exception):
    """Bad input or data the user can fix (a config value, a bank file, a missing folder):
    its message is one line naming the key, file or flag and what was expected."""


class ConfigError(M2HError, ValueError):
    """A bad configuration value; the message names the dotted key."""


class BankError(M2HError, ValueError):
    """A bank file that cannot be used; the message names the file and the field."""


EXIT_USER_ERROR = 2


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
