"""What every benchmark's JSON line says about the machine it ran on: `machine_info()`, the one
helper every benchmark reports through."""

from __future__ import annotations

import os
import platform
from pathlib import Path


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def machine_info(**extra) -> dict:
    """CPU model, core count, platform, Python, the 1-min load average (figures are noisy
    under load) and JAX's version, backend and devices; `extra` adds a benchmark's own
    fields (e.g. the load when it started)."""
    info = {"cpu": cpu_name(), "cores": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version()}  # fmt: skip
    try:
        info["load_average_1min"] = round(os.getloadavg()[0], 2)
    except OSError:
        pass
    try:
        import jax

        info.update(jax=jax.__version__, jax_backend=jax.default_backend(),
                    devices=[str(d) for d in jax.devices()])  # fmt: skip
    except ImportError:
        pass
    return {**info, **extra}
