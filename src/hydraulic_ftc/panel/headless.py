"""Headless Chromium as the panel's browser tests and its benchmark start it: Debian's
``chromium`` package (``make browser``; Playwright never downloads a browser here)."""

import os

CHROMIUM = os.environ.get("HFTC_CHROMIUM", "/usr/bin/chromium")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
