"""Error types shared by every layer (no heavy imports here)."""


class ConfigError(ValueError):
    """A bad configuration value; the message names the dotted key."""


def require(cond: bool, key: str, msg: str) -> None:
    """Raise ConfigError(f"{key}: {msg}") unless `cond` holds."""
    if not cond:
        raise ConfigError(f"{key}: {msg}")
