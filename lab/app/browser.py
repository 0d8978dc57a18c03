"""Headless Debian chromium for the browser tests and the app benchmark (Playwright).

Never ``playwright install``: we drive the distribution's ``/usr/bin/chromium`` (``.ci/run``
installs it). The flags keep it off the network and on software WebGL (SwiftShader).
"""

from __future__ import annotations

from pathlib import Path

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]
