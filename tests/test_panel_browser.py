"""The operator panel in a real browser (issue 11): headless Chromium (Debian's ``chromium``)
driven by Playwright against ``hftc rig serve`` on the virtual bench.

One test walks the operator's path: open the panel, refuse a bad CSV inline (the CLI's own
message), start a run and see the position plot update, inject a leakage fault and see
theta6 move, E-stop and see both valves at 0 V and the latch, reset it after the
confirmation naming the cause, download the recording and read it. No timing assertions:
Playwright's waits with generous timeouts (2 shared cores). Screenshots go to
tests/artifacts/ (gitignored).

The runtime's late-iteration, lost-datagram and command-limit thresholds are relaxed for this
run (a settings file, as docs/rig.md advises for a shared VM): the browser, the bench and the
runtime share two loaded cores here, stalls of 10-100 ms feed the controller stale samples and
its command can exceed 10 V for a moment; a latch from a scheduler stall is not what this
test is about (the latch itself is tested in the runtime's tests).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from hydraulic_ftc.panel.headless import ARGS, CHROMIUM

ARTIFACTS = Path(__file__).parent / "artifacts"

import playwright.sync_api as playwright_api  # noqa: E402 - a pinned dev dependency

# `make test` installs Debian's chromium first (`make browser`): a missing browser is a broken
# set-up, so this test fails rather than silently skipping the panel's only end-to-end check.
if not Path(CHROMIUM).exists():
    raise RuntimeError(f"{CHROMIUM} missing: run `make browser` (apt-get install chromium) "
                       "or set HFTC_CHROMIUM")

SETTINGS = """
[limits]
command_limit_samples = 500
late_trip_ms = 3000.0
late_window_max = 1000
lost_periods_max = 3000
"""


def _free_tcp_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _get(url: str, timeout: float = 5.0):
    with urllib.request.urlopen(url, timeout=timeout) as r:
        return json.loads(r.read())


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("panel")
    (tmp / "settings.toml").write_text(SETTINGS)
    port = _free_tcp_port()
    log = (tmp / "serve.log").open("w")
    proc = subprocess.Popen(
        [sys.executable, "-c", "from hydraulic_ftc.cli import app; app()", "rig", "serve",
         "--port", str(port), "--record-root", str(tmp / "rec"), "--settings",
         str(tmp / "settings.toml"), "--trajectory", "sine", "--duration", "40"],
        stdout=log, stderr=subprocess.STDOUT, cwd=tmp)
    url = f"http://127.0.0.1:{port}"
    try:
        end = time.monotonic() + 300  # cold numba caches compile first
        while True:
            if proc.poll() is not None:
                pytest.fail(f"hftc rig serve exited: {(tmp / 'serve.log').read_text()}")
            try:
                if _get(url + "/status")["sample"] > 100:
                    break
            except (OSError, ValueError, KeyError):
                pass
            if time.monotonic() > end:
                pytest.fail(f"hftc rig serve did not come up: {(tmp / 'serve.log').read_text()}")
            time.sleep(0.5)
        yield {"url": url, "proc": proc, "tmp": tmp}
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
        log.close()


def _shot(page, name: str) -> None:
    ARTIFACTS.mkdir(exist_ok=True)
    page.evaluate("window.scrollTo(0, 0)")
    page.screenshot(path=str(ARTIFACTS / f"panel_{name}.png"), full_page=False)


def _until(page, cond: str, timeout: float = 60_000) -> bool:
    """Wait until ``cond`` (JS) holds or the runtime latched; True if it latched."""
    page.wait_for_function(f"(() => {{ const f = window.hftc.last;"
                           f" return !!f && (f.mode === 4 || ({cond})); }})()", timeout=timeout)
    return page.evaluate("window.hftc.last.mode === 4")


def _latch_reason(page) -> str:
    page.wait_for_selector("#latch:has-text('latched')")
    return page.inner_text("#latch").removeprefix("latched: ")


def _run_and_fault(page) -> str | None:
    """One run: None when every check passed, else the reason of the latch that stopped it."""
    page.evaluate("window.scrollTo(0, 0)")
    page.evaluate("document.getElementById('fault-msg').textContent = ''")
    page.click("#btn-fault-clear")
    page.wait_for_selector("#fault-msg.ok:has-text('cleared')")
    page.click("#btn-plant-reset")  # the rod drifts with the valves closed; start from rest
    page.wait_for_selector("#fault-msg.ok:has-text('plant reset')")
    page.click("#btn-arm")
    page.wait_for_function("['armed', 'fault'].includes(document.getElementById('mode')"
                           ".textContent)")
    if page.inner_text("#mode").lower() == "fault":
        return _latch_reason(page)
    page.click("#btn-start")
    page.wait_for_selector("#run-msg:has-text('started'), #mode:has-text('fault')")
    if page.evaluate("window.hftc.status.mode") == "fault":
        return _latch_reason(page)
    # the position plot updates from the monitor stream (x and, while running, x_ref)
    t0 = page.evaluate("window.hftc.charts.pos.data[0].slice(-1)[0] || 0")
    if _until(page, f"(() => {{ const d = window.hftc.charts.pos.data;"
                    f" return d[0].slice(-1)[0] > {t0} + 3 &&"
                    f" d[2].filter(v => v !== null).length > 100; }})()"):
        return _latch_reason(page)
    if _until(page, "f.traj_t > 3"):  # the estimates have settled a little
        return _latch_reason(page)
    _shot(page, "running")
    # leakage fault: theta6 moves towards its new true value (virtual bench)
    th6_0 = page.evaluate("window.hftc.last.theta6_hat")
    true6_0 = page.evaluate("window.hftc.last.theta_true[5]")
    page.fill("#fault-internal_leak_mm2", "2.0")
    page.click("#btn-fault-apply")
    page.wait_for_selector("#fault-msg.ok:has-text('injected')")
    if _until(page, f"Math.abs(f.theta_true[5] - {true6_0}) > 1e-5"):
        return _latch_reason(page)
    true6_1 = page.evaluate("window.hftc.last.theta_true[5]")
    # theta6 moves by a good part of the change and ends nearer its new true value
    if _until(page, f"Math.abs(f.theta6_hat - {th6_0}) > 0.3 * Math.abs({true6_1} - {true6_0})"
                    f" && Math.abs(f.theta6_hat - f.theta_true[5]) <"
                    f" Math.abs({th6_0} - f.theta_true[5])", timeout=90_000):
        return _latch_reason(page)
    # (the condition above is the check: it held at one moment; the estimate may overshoot)
    page.wait_for_timeout(1000)
    _shot(page, "leak")
    page.wait_for_timeout(200)
    page.locator("#card-faults").scroll_into_view_if_needed()  # the theta plots too
    page.screenshot(path=str(ARTIFACTS / "panel_leak_lower.png"))
    # E-stop while running: latch, both valves at the safe command (0 V)
    page.click("#btn-estop")
    page.wait_for_selector("#run-msg.ok:has-text('E-stop')")
    reason = _latch_reason(page)
    if reason != "E-stop":  # the runtime latched on its own just before
        return reason
    page.wait_for_function("window.hftc.last.mode === 4 && window.hftc.last.u_t_v === 0"
                           " && window.hftc.last.u_l_v === 0")
    page.wait_for_function(
        "document.getElementById('ro-u_t_v').textContent === '0.000' &&"
        " document.getElementById('ro-u_l_v').textContent === '0.000'")
    page.wait_for_selector("#latch-list li:has-text('E-stop')")
    _shot(page, "estop")
    return None


def _reset(page, reason: str, shot: str | None = None) -> None:
    """Reset the latch through the confirmation dialog, which names what tripped it."""
    page.click("#btn-reset")
    page.wait_for_selector("#reset-dialog[open]")
    assert reason in page.inner_text("#reset-why")
    if shot:
        _shot(page, shot)
    page.click("#btn-reset-confirm")
    page.wait_for_function("document.getElementById('mode').textContent === 'idle'")


def test_operator_path_in_the_browser(served, tmp_path):
    from nptdms import TdmsFile

    from hydraulic_ftc import trajectories as tr
    from hydraulic_ftc.errors import TrajectoryError

    url, tmp = served["url"], served["tmp"]
    # the CLI's message for the same file (trajectories.from_csv, named as the user gave it)
    bad = tmp / "bad.csv"
    bad.write_text("t,x\n0.0,0.0\n0.5,abc\n1.0,0.01\n")
    cwd = os.getcwd()
    os.chdir(tmp)
    try:
        with pytest.raises(TrajectoryError) as cli_err:
            tr.from_csv("bad.csv")
    finally:
        os.chdir(cwd)
    expected = str(cli_err.value)
    assert "column 'x', data row 2 (line 3)" in expected

    with playwright_api.sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(tmp_path / "profile"), executable_path=CHROMIUM, headless=True, args=ARGS,
            accept_downloads=True, viewport={"width": 1500, "height": 1000})
        ctx.set_default_timeout(60_000)
        page = ctx.new_page()
        try:
            page.goto(url + "/")  # redirects to /panel/
            page.wait_for_function("document.getElementById('mode').textContent === 'idle'")
            page.wait_for_function("window.hftc.holder === true")
            page.wait_for_selector("#lease-text:has-text('you control')")

            # a bad CSV is refused inline with the CLI's message; nothing else changes
            page.set_input_files("#traj-file", str(bad))
            page.wait_for_selector("#traj-msg.err")
            assert page.inner_text("#traj-msg") == expected
            _shot(page, "bad_csv")
            assert _get(url + "/status")["choice"]["trajectory"] == "sine"

            # arm, start, see the plot, inject the leak, see theta6 move; a latch that
            # this loaded VM causes on its own (not the E-stop) is reset and the run retried
            interrupted = []
            for _ in range(3):
                reason = _run_and_fault(page)
                if reason is None:
                    break
                interrupted.append(reason)
                _shot(page, f"interrupted_{len(interrupted)}")
                _reset(page, reason)
            else:
                pytest.fail(f"every run latched on its own before the E-stop: {interrupted}")
            if interrupted:
                print(f"runs interrupted by the machine's load: {interrupted}")

            # reset asks first and names what tripped it
            _reset(page, "E-stop", shot="reset_confirm")

            # the session's recording: download the TDMS file and read it
            btn = "#rec-table button[data-what='tdms']"
            page.wait_for_selector(btn)
            with page.expect_download() as dl:
                page.click(btn)
            path = tmp_path / "download.tdms"
            dl.value.save_as(path)
            f = TdmsFile.read(str(path))
            mode = f["system"]["mode"][:]
            x = f["measurements"]["x_meas"][:]
            assert len(x) > 5000 and np.all(np.isfinite(x))
            assert (mode == 2).sum() > 2000  # it ran
            # the run's figure opens
            page.click("#rec-table button[data-what='figure']")
            page.wait_for_selector("#fig-dialog[open] .main-svg")
            _shot(page, "figure")
            page.click("#btn-fig-close")
            rate = page.evaluate("window.hftc.rateHz")
            print(f"panel plot refresh {rate:.1f} Hz, frames "
                  f"{page.evaluate('window.hftc.frameHz'):.1f} Hz")
        finally:
            ctx.close()

    events = _get(url + "/panel/api/events")["events"]
    kinds = [e["kind"] for e in events]
    fault = [e for e in events if e["kind"] == "fault"][-1]
    assert fault["set"] == {"internal_leak_mm2": 2.0} and fault["t_s"] > 0
    assert "fault_clear" in kinds
    names = [e.get("name") for e in events if e["kind"] == "command"]
    assert names[-4:] == ["arm", "start", "estop", "reset"]

    # stop everything: the server exits cleanly, the files are complete
    proc = served["proc"]
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 0
    session = next((tmp / "rec").iterdir())
    summary = json.loads((session / "summary.json").read_text())
    assert summary["sequence_gaps"] == 0
    assert summary["samples_recorded"] == summary["samples_run"]
    assert [x["reason"] for x in summary["latches"]] == interrupted + ["E-stop"]
    tf = TdmsFile.read(str(session / "recording.tdms"))
    ev_kinds = list(tf["events"]["kind"][:])
    assert "fault" in ev_kinds
    import pyarrow.parquet as pq

    assert pq.read_metadata(session / "recording.parquet").num_rows == summary["samples_run"]
