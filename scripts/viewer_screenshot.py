"""Open an episode viewer page (``<eval out>/media/index.html``) in headless Chromium and save
a screenshot: the real-browser check of m2h_jax.report.viewer.

    python scripts/viewer_screenshot.py runs/<run>/eval/near-test/media/index.html shot.png

Needs Chromium (Debian: ``apt-get install -y chromium``). Every host name resolves to nothing
(``--host-resolver-rules``), so a page that needed the network would show it broken.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

BROWSERS = ("chromium", "chromium-browser", "google-chrome")


def find_browser() -> str | None:
    """The first headless-capable Chromium on PATH, or None."""
    return next((p for b in BROWSERS if (p := shutil.which(b)) is not None), None)


def screenshot(page: Path, png: Path, width: int = 1400, height: int = 2400,
               timeout_s: float = 120.0) -> Path:  # fmt: skip
    """Render ``page`` (a local HTML file) at ``width`` x ``height`` CSS pixels into ``png``."""
    browser = find_browser()
    if browser is None:
        raise FileNotFoundError("no Chromium on PATH (Debian: apt-get install -y chromium)")
    png = Path(png).resolve()
    png.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as profile:
        cmd = [
            browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
            "--mute-audio", "--no-first-run", f"--user-data-dir={profile}",
            "--host-resolver-rules=MAP * ~NOTFOUND", f"--window-size={width},{height}",
            "--virtual-time-budget=20000", f"--screenshot={png}", Path(page).resolve().as_uri(),
        ]  # fmt: skip
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    if r.returncode != 0 or not png.is_file():
        raise RuntimeError(f"chromium failed ({r.returncode}): {r.stderr[-2000:]}")
    return png


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("page", type=Path, help="the viewer's index.html")
    p.add_argument("png", type=Path, help="where to write the screenshot")
    p.add_argument("--width", type=int, default=1400)
    p.add_argument("--height", type=int, default=2400)
    a = p.parse_args(argv)
    print(screenshot(a.page, a.png, a.width, a.height))
    return 0


if __name__ == "__main__":
    sys.exit(main())
