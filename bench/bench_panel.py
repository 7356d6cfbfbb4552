"""Benchmark of the operator panel's live plots (issue 11: "refreshed at >= 20 Hz from the
100 Hz stream"), in headless Chromium (Debian's ``chromium``, Playwright) against
``hftc rig serve`` on the virtual bench, while a run is under way.

Run: ``.venv/bin/python bench/bench_panel.py [--seconds 30]``. Writes the ``panel`` entry of
``bench/results.json`` (other entries are kept).

Measured from the page itself (``window.hftc``): plot redraws per second, monitor frames per
second received, and the time one redraw of all charts takes in the browser's main thread
(``performance.now()`` around it: mean and max over the window). The runtime, the virtual
bench, the server and the browser share the machine's two cores, as an operator's laptop
running the virtual bench would.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_simulator import machine, merge_results  # noqa: E402

from hydraulic_ftc.panel.headless import ARGS, CHROMIUM  # noqa: E402

SETTINGS = """
[limits]
command_limit_samples = 1000
late_trip_ms = 3000.0
late_window_max = 1000
lost_periods_max = 3000
"""


def _port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def _get(url: str):
    with urllib.request.urlopen(url, timeout=5) as r:
        return json.loads(r.read())


def measure(seconds: float, fps: int | None) -> dict:
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "settings.toml").write_text(SETTINGS)
        port = _port()
        env = dict(os.environ)
        env["PYTHONPATH"] = str(HERE.parent / "src") + os.pathsep + env.get("PYTHONPATH", "")
        token = secrets.token_urlsafe(24)  # the server's secret (issue 20): ours, to read it
        env["HFTC_RIG_TOKEN"] = token
        log = (tmp / "serve.log").open("w")
        proc = subprocess.Popen(
            [sys.executable, "-c", "from hydraulic_ftc.cli import app; app()", "rig", "serve",
             "--port", str(port), "--record-root", str(tmp / "rec"), "--settings",
             str(tmp / "settings.toml"), "--trajectory", "sine",
             "--duration", str(seconds + 30)], stdout=log, stderr=subprocess.STDOUT, env=env)
        url = f"http://127.0.0.1:{port}"
        try:
            end = time.monotonic() + 300
            while True:
                try:
                    if _get(url + f"/status?token={token}")["sample"] > 100:
                        break
                except (OSError, ValueError, KeyError):
                    pass
                if proc.poll() is not None or time.monotonic() > end:
                    raise RuntimeError((tmp / "serve.log").read_text())
                time.sleep(0.5)
            with sync_playwright() as p:
                ctx = p.chromium.launch_persistent_context(
                    str(tmp / "profile"), executable_path=CHROMIUM, headless=True, args=ARGS,
                    viewport={"width": 1500, "height": 1000})
                ctx.set_default_timeout(60_000)
                page = ctx.new_page()
                page.goto(url + f"/panel/?token={token}" + (f"&fps={fps}" if fps else ""))
                page.wait_for_function("window.hftc.holder === true")
                page.click("#btn-arm")
                page.wait_for_function("document.getElementById('mode').textContent"
                                       " === 'armed'")
                page.click("#btn-start")
                page.wait_for_function("window.hftc.last && window.hftc.last.mode === 2")
                page.wait_for_timeout(3000)  # the buffers fill, the JIT warms
                a = page.evaluate("({d: hftc.draws, f: hftc.frames, ms: hftc.drawMsSum,"
                                  " n: hftc.drawCount, t: performance.now()})")
                page.evaluate("hftc.drawMsMax = 0")
                page.wait_for_timeout(int(seconds * 1000))
                b = page.evaluate("({d: hftc.draws, f: hftc.frames, ms: hftc.drawMsSum,"
                                  " n: hftc.drawCount, t: performance.now(),"
                                  " mx: hftc.drawMsMax, mode: hftc.last.mode})")
                ctx.close()
        finally:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
            log.close()
    wall = (b["t"] - a["t"]) / 1e3
    return {"requested_fps": fps or "default", "seconds": wall,
            "plot_redraws_per_s": (b["d"] - a["d"]) / wall,
            "monitor_frames_per_s": (b["f"] - a["f"]) / wall,
            "redraw_ms_mean": (b["ms"] - a["ms"]) / max(b["n"] - a["n"], 1),
            "redraw_ms_max": b["mx"], "run_mode_at_end": b["mode"]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=30.0)
    a = ap.parse_args()
    entry = {"date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
             "machine": machine(), "browser": CHROMIUM + " (headless, --disable-gpu)",
             "how": "window.hftc counters over the window while a sine run is under way "
                    "on the virtual bench; runtime, bench, server and browser on the same "
                    "2 cores"}
    entry["default"] = measure(a.seconds, None)
    print(json.dumps(entry["default"]), flush=True)
    merge_results("panel", entry)


if __name__ == "__main__":
    main()
