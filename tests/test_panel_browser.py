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

import http.server
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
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


TOKEN: dict = {}  # the session's secret, read from the address `hftc rig serve` printed
EARLIER_LATCHES: list = []  # latches of tests before the operator's path (summary check)


def _get(url: str, timeout: float = 5.0, token: bool = True, method: str = "GET"):
    headers = {"Authorization": f"Bearer {TOKEN['token']}"} if token and TOKEN else {}
    req = urllib.request.Request(url, headers=headers, method=method)
    with urllib.request.urlopen(req, timeout=timeout) as r:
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
         str(tmp / "settings.toml"), "--trajectory", "sine", "--duration", "40",
         "--record-idle"],  # every sample recorded: the summary's checks below
        stdout=log, stderr=subprocess.STDOUT, cwd=tmp,
        env={k: v for k, v in os.environ.items() if k != "HFTC_RIG_TOKEN"})  # its own secret
    url = f"http://127.0.0.1:{port}"
    try:
        end = time.monotonic() + 300  # cold numba caches compile first
        while True:
            if proc.poll() is not None:
                pytest.fail(f"hftc rig serve exited: {(tmp / 'serve.log').read_text()}")
            m = re.search(r"panel: (http://\S+)", (tmp / "serve.log").read_text())
            if m and not TOKEN:
                TOKEN["panel_url"] = m.group(1)
                TOKEN["token"] = m.group(1).split("?token=", 1)[1]
            try:
                if TOKEN and _get(url + "/status")["sample"] > 100:
                    break
            except (OSError, ValueError, KeyError):
                pass
            if time.monotonic() > end:
                pytest.fail(f"hftc rig serve did not come up: {(tmp / 'serve.log').read_text()}")
            time.sleep(0.5)
        yield {"url": url, "proc": proc, "tmp": tmp, "panel_url": TOKEN["panel_url"]}
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
        log.close()
        TOKEN.clear()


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


HOSTILE_PAGE = """<!doctype html><meta charset="utf-8"><title>a page the operator visits</title>
<script>
const T = %(target)s, TOK = %(token)s;
window.results = {done: false, readable: [], ws: [], errors: 0, opaque: 0};
async function attempt(name, url, opts) {
  try {
    const r = await fetch(url, opts);
    if (r.type === "opaque") { window.results.opaque++; return; }
    window.results.readable.push([name, r.status, (await r.text()).slice(0, 200)]);
  } catch (e) { window.results.errors++; }
}
function socket(url) {
  return new Promise((done) => {
    const ws = new WebSocket(url);
    ws.onopen = () => window.results.ws.push([url, "open"]);
    ws.onmessage = (ev) => { window.results.ws.push([url, ev.data.slice(0, 80)]); ws.close(); };
    ws.onclose = () => done();
    setTimeout(done, 3000);
  });
}
(async () => {
  // once without the secret (what a page can do), once with it (as if it had leaked)
  for (const tok of ["", TOK]) {
    const q = tok ? "?token=" + encodeURIComponent(tok) : "";
    const auth = tok ? {"Authorization": "Bearer " + tok} : {};
    for (const p of ["/status", "/panel/api/state", "/panel/api/events"]) {
      await attempt("read " + p, T + p + q, {});
      await attempt("read+auth " + p, T + p, {headers: auth});
    }
    for (const c of %(commands)s) {
      // a "simple" request: no preflight, the browser sends it and hides the answer
      await attempt(c + " form", T + "/command/" + c + q, {method: "POST", mode: "no-cors",
        headers: {"Content-Type": "text/plain"}, body: "{}"});
      await attempt(c + " json", T + "/command/" + c, {method: "POST",
        headers: {...auth, "Content-Type": "application/json"}, body: "{}"});
    }
    await attempt("lease", T + "/panel/api/lease" + q, {method: "POST", mode: "no-cors",
      headers: {"Content-Type": "text/plain"}, body: '{"force": true, "label": "evil"}'});
    await attempt("trajectory", T + "/trajectory" + q, {method: "POST", mode: "no-cors",
      headers: {"Content-Type": "text/plain"}, body: '{"trajectory": "pulse"}'});
    for (const p of ["/monitor", "/panel/monitor"]) await socket(T.replace("http", "ws") + p + q);
  }
  window.results.done = true;
})();
</script>"""


def _hostile_server(page_html: str):
    """A second origin: http.server on another local port serving the attacker's page."""

    class H(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 - http.server's name
            body = page_html.encode()
            self.send_response(200)
            self.send_header("Content-Type", "text/html; charset=utf-8")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *a):
            pass

    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), H)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    return srv


def _attack(page, hostile_url: str) -> dict:
    page.goto(hostile_url)
    page.wait_for_function("window.results && window.results.done", timeout=120_000)
    return page.evaluate("window.results")


def test_a_hostile_page_cannot_arm_start_stop_or_read_the_bench(served, tmp_path):
    """Issue 20: any page the operator visited could arm, start or stop the bench (a
    text/plain POST from another origin was accepted) and read the WebSocket stream; a
    DNS-rebinding page (Host: evil.example) likewise. A page served from a second origin
    (another local port, and the name evil.example resolved to 127.0.0.1 by the browser)
    tries every way in, without and with the session's secret; the runtime's mode shows
    nothing changed and the page read nothing."""
    url = served["url"]
    port = int(url.rsplit(":", 1)[1])
    n_events = len(_get(url + "/panel/api/events")["events"])
    assert _get(url + "/status")["mode"] == "idle"
    with playwright_api.sync_playwright() as p:
        browser = p.chromium.launch(
            executable_path=CHROMIUM, headless=True,
            args=ARGS + ["--host-resolver-rules=MAP evil.example 127.0.0.1"])
        page = browser.new_context().new_page()
        page.set_default_timeout(60_000)
        try:
            results = []
            for target_host in ("127.0.0.1", "localhost"):
                html = HOSTILE_PAGE % {"target": json.dumps(f"http://{target_host}:{port}"),
                                       "token": json.dumps(TOKEN["token"]),
                                       "commands": json.dumps(["arm", "start", "stop"])}
                srv = _hostile_server(html)
                hport = srv.server_address[1]
                try:
                    for origin in (f"http://127.0.0.1:{hport}/", f"http://evil.example:{hport}/"):
                        results.append(_attack(page, origin))
                        assert _get(url + "/status")["mode"] == "idle"
                finally:
                    srv.shutdown()
            for r in results:
                assert r["readable"] == [] and r["ws"] == [], r  # nothing read, no stream
                assert r["errors"] + r["opaque"] > 0
            # start and stop need an armed bench: arm it ourselves (with the secret), then
            # the page tries start and stop; the bench stays armed
            _get(url + "/panel/api/bench/reset_plant", method="POST")
            armed = _get(url + "/command/arm", method="POST")["mode"]
            if armed == "armed":
                html = HOSTILE_PAGE % {"target": json.dumps(url),
                                       "token": json.dumps(TOKEN["token"]),
                                       "commands": json.dumps(["start", "stop"])}
                srv = _hostile_server(html)
                try:
                    r = _attack(page, f"http://evil.example:{srv.server_address[1]}/")
                finally:
                    srv.shutdown()
                assert r["readable"] == [] and r["ws"] == [], r
                assert _get(url + "/status")["mode"] == "armed"  # neither started nor stopped
                assert _get(url + "/command/stop", method="POST")["mode"] == "idle"
            else:  # this loaded VM latched on arming (the stroke limit): say so, reset
                reason = _get(url + "/status")["latch_reason"]
                EARLIER_LATCHES.append(reason)
                _get(url + "/command/reset", method="POST")
                print(f"arming latched on its own ({reason}); start/stop attempts skipped")
            # DNS rebinding: the attacker's name now points at the panel's port; the page
            # is same-origin with the server under that name, and the server refuses it
            resp = page.goto(f"http://evil.example:{port}/panel/api/state?token="
                             f"{TOKEN['token']}")
            assert resp.status == 403 and "not an address of this server" in resp.text()
            resp = page.goto(f"http://evil.example:{port}/panel/")
            assert resp.status == 403
            st = page.evaluate("""async (tok) => {
                const r = await fetch("/command/arm?token=" + tok, {method: "POST"});
                return [r.status, await r.text()]; }""", TOKEN["token"])
            assert st[0] == 403
        finally:
            browser.close()
    assert _get(url + "/status")["mode"] == "idle"
    events = _get(url + "/panel/api/events")["events"][n_events:]
    # only our own arm / stop (or reset) with the secret; nothing from the page
    assert all(e.get("name") in ("arm", "stop", "reset") for e in events
               if e["kind"] == "command"), events
    assert not [e for e in events if e["kind"] in ("trajectory", "lease_takeover")]
    # the server's file with the address and the secret: this user's only
    session = next((served["tmp"] / "rec").iterdir())
    info = json.loads((session / "server.json").read_text())
    assert info["token"] == TOKEN["token"] and (session / "server.json").stat().st_mode & 0o077 == 0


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
            page.goto(served["panel_url"])  # the address printed, with the token
            page.wait_for_function("!location.search.includes('token')")  # kept in the tab
            page.wait_for_function("document.getElementById('mode').textContent === 'idle'")
            page.wait_for_function("window.hftc.holder === true")
            page.wait_for_selector("#lease-text:has-text('you control')")

            # a second panel (another tab: its own client id) watches; taking control from
            # the first is explicit (a confirmation) and the first is told who took it
            page2 = ctx.new_page()
            page2.goto(served["panel_url"])
            page2.wait_for_selector("#lease-text:has-text('controls')")
            assert page2.evaluate("window.hftc.holder") is False
            page2.once("dialog", lambda d: d.accept())
            page2.click("#btn-lease")
            page2.wait_for_function("window.hftc.holder === true")
            page.wait_for_selector("#lease-text:has-text('taken over by panel')")
            _shot(page, "taken_over")
            page2.close()
            page.once("dialog", lambda d: d.accept())
            page.click("#btn-lease")  # and back (the closed tab's lease has not lapsed yet)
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
    assert [x["reason"] for x in summary["latches"]] == (EARLIER_LATCHES + interrupted
                                                         + ["E-stop"])
    tf = TdmsFile.read(str(session / "recording.tdms"))
    ev_kinds = list(tf["events"]["kind"][:])
    assert "fault" in ev_kinds
    import pyarrow.parquet as pq

    assert pq.read_metadata(session / "recording.parquet").num_rows == summary["samples_run"]
