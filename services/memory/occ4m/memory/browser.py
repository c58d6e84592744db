"""The viewer's page in a real headless Chromium, for its browser test and `scripts/viewer_screenshot.py`.

Needs the `viewer-test` extra (Playwright) and Debian's `/usr/bin/chromium`
(`scripts/setup_system.d/30-chromium.sh`); Playwright's own browser download is never used.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from playwright.sync_api import BrowserContext, sync_playwright

CHROMIUM = Path("/usr/bin/chromium")
#: Flags that let Chromium start on a machine without network beyond the package registries.
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
VIEWPORT = {"width": 1400, "height": 900}


@contextmanager
def headless_chromium(executable: Path | str = CHROMIUM) -> Iterator[BrowserContext]:
    """A browser context of a headless Chromium with a fresh profile, removed afterwards."""
    profile = tempfile.mkdtemp(prefix="occ4m-chromium-")
    try:
        with sync_playwright() as pw:
            context = pw.chromium.launch_persistent_context(
                profile,
                executable_path=str(executable),
                headless=True,
                args=CHROMIUM_ARGS,
                viewport={"width": VIEWPORT["width"], "height": VIEWPORT["height"]},
            )
            try:
                yield context
            finally:
                context.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)
