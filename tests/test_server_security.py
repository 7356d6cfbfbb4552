"""Issue 20, "the server trusts only its own page": the command server and the panel refuse
other origins and hosts, need the session's secret, keep the lease and client ids to
themselves, read no file but their own, bound uploads while they stream, and answer every
malformed request with a 4xx and a message.

A runtime on the in-process ``SyncBackend`` that is not running (commands are then executed
at once, see ``RigLoop.submit``), its app with the panel attached, driven through FastAPI's
TestClient (host ``testserver``, port 80) and, where the socket matters, a real uvicorn.
The browser's view of the same (a hostile page on a second origin) is in
tests/test_panel_browser.py.
"""

from __future__ import annotations

import asyncio
import json
import urllib.error
import urllib.request

import pytest
from fastapi.testclient import TestClient
from starlette.testclient import WebSocketDenialResponse
from starlette.websockets import WebSocketDisconnect

from hydraulic_ftc.config import load_bench
from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.panel.api import PanelContext, attach
from hydraulic_ftc.rig.commands import Runtime
from hydraulic_ftc.rig.controller import ControllerChoice
from hydraulic_ftc.rig.loop import FreeClock, SyncBackend
from hydraulic_ftc.rig.server import CommandServer, make_app, session_token
from hydraulic_ftc.rig.settings import RigSettings
from hydraulic_ftc.rig.virtual_bench import VirtualPlant

TOKEN = "s3cret-session-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
EVIL = {"Origin": "http://evil.example"}
CHANGING = ("/command/arm", "/command/start", "/command/stop", "/command/reset", "/presets",
            "/trajectory", "/panel/api/lease", "/panel/api/faults", "/panel/api/gains",
            "/panel/api/faults/clear", "/panel/api/bench/reset_plant",
            "/panel/api/trajectory/upload")


@pytest.fixture(scope="module")
def rt(tmp_path_factory):
    b = load_bench()
    root = tmp_path_factory.mktemp("sec")
    r = Runtime(b, ControllerChoice(scenario="nominal", trajectory="sine", duration_s=10.0),
                RigSettings.model_validate({"timing": {"fifo_priority": None}}),
                backend=SyncBackend(VirtualPlant(b, seed=1)), clock=FreeClock(),
                record_dir=root / "s1")
    r.loop.run(max_samples=20)  # measurements in
    r.root = root
    return r


def _panel(rt, token=TOKEN, **kw):
    ctx = PanelContext(rt=rt, record_root=rt.root, session_dir=rt.root / "s1", token=token,
                       **kw)
    return attach(make_app(rt, token), ctx), ctx


@pytest.fixture(scope="module")
def client(rt):
    app, ctx = _panel(rt)
    c = TestClient(app, headers=AUTH)
    c.ctx = ctx
    return c


def _mode(rt):
    return rt.loop.mode


# ---- Origin and Host -------------------------------------------------------------------


@pytest.mark.parametrize("path", CHANGING)
def test_foreign_origin_refused_even_with_the_token(client, rt, path):
    """Issue 20: a page of another origin cannot change anything (CSRF), localhost
    included; the token does not make a foreign page's request acceptable."""
    before = (_mode(rt), rt.choice)
    for headers in (EVIL, {"Origin": "null"}, {"Origin": "http://127.0.0.1:9999"},
                    {"Origin": "http://localhost.evil.example"}):
        r = client.post(path, headers=headers, json={})
        assert r.status_code == 403, (path, headers, r.text)
        assert "not this server's page" in r.json()["detail"]
        # a form post (text/plain, no CORS preflight) is refused the same way
        r = client.post(path, headers={**headers, "Content-Type": "text/plain"},
                        content='{"trajectory": "sine"}')
        assert r.status_code == 403
    assert (_mode(rt), rt.choice) == before


@pytest.mark.parametrize("host", ["evil.example", "evil.example:80", "testserver:8765",
                                  "127.0.0.1.nip.io"])
def test_foreign_host_refused_dns_rebinding(client, rt, host):
    """Issue 20: a DNS-rebinding page (Host: evil.example pointing at 127.0.0.1) can
    neither read nor command the bench."""
    for method, path in (("GET", "/status"), ("POST", "/command/arm"),
                         ("GET", "/panel/api/state"), ("GET", "/panel/api/events")):
        r = client.request(method, path, headers={"Host": host})
        assert r.status_code == 403, (method, path, r.text)
        assert "not an address of this server" in r.json()["detail"]
    assert _mode(rt) == "idle"


def test_own_origin_and_loopback_names_accepted(client, rt):
    for origin in ("http://testserver", "http://127.0.0.1", "http://localhost:80",
                   "http://[::1]"):
        assert client.get("/status", headers={"Origin": origin}).status_code == 200, origin
    assert client.get("/status", headers={"Host": "localhost"}).status_code == 200
    assert client.get("/status", headers={"Host": "[::1]:80"}).status_code == 200


@pytest.mark.parametrize("path", ["/monitor", "/panel/monitor"])
def test_foreign_websocket_refused(client, path):
    """Issue 20: the monitor streams cannot be read by another page (the browser sends
    Origin on a WebSocket; no CORS protects it)."""
    for headers in (EVIL, {"Host": "evil.example"}):
        with pytest.raises(WebSocketDenialResponse) as e, client.websocket_connect(
                f"{path}?token={TOKEN}", headers=headers):
            pass
        assert e.value.status_code == 403
    with pytest.raises(WebSocketDisconnect), TestClient(client.app).websocket_connect(
            path) as ws:
        ws.receive_text()  # no token: closed (1008)
    with client.websocket_connect(f"{path}?token={TOKEN}",
                                  headers={"Origin": "http://testserver"}) as ws:
        assert json.loads(ws.receive_text())


# ---- the session's secret ------------------------------------------------------------


def test_a_secret_for_each_session_by_default_and_blank_refused():
    """Issue 20: localhost too has a secret (secrets.token_urlsafe), a new one each time;
    --token / HFTC_RIG_TOKEN choose it; a blank one is refused."""
    a, b = session_token(), session_token()
    assert a != b and len(a) >= 32
    assert session_token("mine") == "mine"
    assert session_token(None, "fromenv") == "fromenv"
    assert session_token(None, "") != ""  # an empty variable is unset
    for blank in (" ", "", "\t"):
        with pytest.raises(ConfigError, match="--token: a blank token"):
            session_token(blank)
    with pytest.raises(ConfigError, match="HFTC_RIG_TOKEN: a blank token"):
        session_token(None, "  ")


def test_serve_refuses_a_blank_token_with_exit_2(tmp_path, monkeypatch):
    """Issue 20: `hftc rig serve --token " "` is an exit-2 error, nothing started."""
    from typer.testing import CliRunner

    import hydraulic_ftc.panel.serve as serve_mod
    from hydraulic_ftc.cli import app

    def not_here(*a, **k):  # the old code went on to start the bench with token " "
        raise AssertionError("got past the token check")

    monkeypatch.setattr(serve_mod, "_settings", not_here)
    monkeypatch.delenv("HFTC_RIG_TOKEN", raising=False)
    r = CliRunner().invoke(app, ["rig", "serve", "--token", " ", "--record-root",
                                 str(tmp_path / "rec")])
    assert r.exit_code == 2, r.output
    assert "--token: a blank token" in r.output
    monkeypatch.setenv("HFTC_RIG_TOKEN", "   ")
    r = CliRunner().invoke(app, ["rig", "serve", "--record-root", str(tmp_path / "rec")])
    assert r.exit_code == 2 and "HFTC_RIG_TOKEN" in r.output
    assert not (tmp_path / "rec").exists()


def test_command_server_on_localhost_needs_its_secret(rt):
    """Issue 20: the command server on 127.0.0.1 without --token has a secret all the same;
    a real socket: without it 401, with it 200; a foreign Origin 403 even with it."""
    srv = CommandServer(rt, "127.0.0.1", 0).start()
    try:
        assert srv.token and srv.url.endswith("?token=" + srv.token)
        base = f"http://127.0.0.1:{srv.port}"

        def get(path, headers=None, method="GET"):
            req = urllib.request.Request(base + path, headers=headers or {}, method=method)
            try:
                with urllib.request.urlopen(req, timeout=10) as r:
                    return r.status
            except urllib.error.HTTPError as e:
                return e.code

        assert get("/status") == 401
        assert get("/command/arm", method="POST") == 401
        assert get("/status", {"Authorization": f"Bearer {srv.token}"}) == 200
        assert get(f"/status?token={srv.token}") == 200
        assert get("/command/arm", {"Authorization": f"Bearer {srv.token}",
                                    "Origin": "http://evil.example"}, "POST") == 403
        assert get("/status", {"Authorization": f"Bearer {srv.token}",
                               "Host": f"evil.example:{srv.port}"}) == 403
        assert get("/status", {"Authorization": f"Bearer {srv.token}",
                               "Host": f"localhost:{srv.port}"}) == 200
        assert get("/docs") == 404 and get("/openapi.json") == 404
    finally:
        srv.stop()
    assert rt.loop.mode == "idle"


def test_every_api_route_needs_the_token(rt):
    """Issue 20: every route but the static page (which carries no secret) needs it."""
    app, _ = _panel(rt)
    c = TestClient(app)
    for path in ("/status", "/presets", "/panel/api/state", "/panel/api/events",
                 "/panel/api/lease", "/panel/api/timing", "/panel/api/gains",
                 "/panel/api/recordings", "/panel/api/recordings/s1/events"):
        assert c.get(path).status_code == 401, path
    for path in CHANGING + ("/command/estop",):
        assert c.post(path, json={}).status_code == 401, path
    assert c.get("/panel/").status_code == 200
    assert rt.loop.mode == "idle"


@pytest.mark.parametrize("path", ["/docs", "/redoc", "/openapi.json", "/panel/docs",
                                  "/panel/openapi.json"])
def test_no_api_docs(client, rt, path):
    """Issue 20: /docs and /openapi.json were served without the token: now off."""
    assert client.get(path).status_code == 404
    assert TestClient(make_app(rt)).get(path).status_code == 404


# ---- the lease and client ids ----------------------------------------------------------


def test_lease_force_needs_the_secret_and_the_holder_sees_the_takeover(rt):
    """Issue 20: the lease could be forced by anyone ({"force": true}); the holder's
    client id was readable from /panel/api/events and enough for /command/stop."""
    # a server without a secret: nobody may force
    app0, ctx0 = _panel(rt, token=None)
    c0 = TestClient(app0)
    assert c0.post("/panel/api/lease", headers={"X-Hftc-Client": "holder-id-0"},
                   json={"label": "H"}).status_code == 200
    r = c0.post("/panel/api/lease", headers={"X-Hftc-Client": "x"}, json={"force": True})
    assert r.status_code == 403 and "token" in r.json()["detail"]
    assert ctx0.lease.current() == "holder-id-0"

    app, ctx = _panel(rt)
    c = TestClient(app)
    H = {"X-Hftc-Client": "holder-id-1234", **AUTH}
    O = {"X-Hftc-Client": "other-id-5678", **AUTH}
    assert c.post("/panel/api/lease", headers=H, json={"label": "panel H"}).json()["you"]
    assert c.post("/command/arm", headers=H).status_code == 200
    assert c.post("/command/stop", headers=H).status_code == 200
    # the holder's id without the secret is worth nothing
    r = c.post("/command/stop", headers={"X-Hftc-Client": "holder-id-1234"})
    assert r.status_code == 401
    r = c.post("/panel/api/lease", headers={"X-Hftc-Client": "x"}, json={"force": True})
    assert r.status_code == 401
    # not forced: refused; forced with the secret: taken, logged, and the holder is told
    assert c.post("/panel/api/lease", headers=O, json={"label": "panel O"}).status_code == 423
    assert c.post("/panel/api/lease", headers=O,
                  json={"label": "panel O", "force": True}).status_code == 200
    ev = c.get("/panel/api/events", headers=AUTH).json()["events"]
    take = [e for e in ev if e["kind"] == "lease_takeover"]
    assert take and take[-1]["by"] == "panel O" and take[-1]["taken_from"] == "panel H"
    g = c.get("/panel/api/lease", headers=H).json()
    assert g["you"] is False and g["holder"] == "panel O" and g["lost_to"] == "panel O"
    r = c.post("/panel/api/lease", headers=H, json={"label": "panel H"})  # its renewal
    assert r.status_code == 423 and "taken over by panel O" in r.json()["detail"]
    assert c.post("/command/arm", headers=H).status_code == 423
    # client ids are never disclosed
    for path in ("/panel/api/events", "/panel/api/state", "/panel/api/lease", "/status"):
        text = c.get(path, headers=AUTH).text
        assert "holder-id-1234" not in text and "other-id-5678" not in text, path
    lines = (rt.root / "s1" / "events.jsonl").read_text()
    assert "holder-id-1234" not in lines and "client" not in lines
    cmd = [e for e in ev if e["kind"] == "command"]
    assert cmd[-1]["by"] == "panel H"  # the holder's label instead
    c.delete("/panel/api/lease", headers=O)


# ---- files -----------------------------------------------------------------------------


def test_trajectory_reads_only_built_ins_and_this_sessions_uploads(client, rt, tmp_path):
    """Issue 20: POST /trajectory {"trajectory": "/any/file.csv"} echoed the file's first
    line; the presets' TOML paths likewise read any file."""
    secret = tmp_path / "private.csv"
    secret.write_text("password=hunter2\n1,2\n")
    toml = tmp_path / "private.toml"
    toml.write_text('k1_1_s = "hunter2"\n')
    before = rt.choice
    for body, path in (({"trajectory": str(secret)}, "/trajectory"),
                       ({"trajectory": "../../private.csv"}, "/trajectory"),
                       ({"gains": str(toml)}, "/presets"), ({"scenario": str(toml)}, "/presets"),
                       ({"estimator": str(toml)}, "/presets"), ({"ranges": str(toml)}, "/presets")):
        r = client.post(path, json=body)
        assert r.status_code == 422, (body, r.text)
        assert "hunter2" not in r.text and "uploaded in this session" in r.text
    assert rt.choice == before
    r = client.post("/panel/api/trajectory/upload?name=mine.csv",
                    content="t,x\n0,0\n6,0.01\n12,0\n")
    assert r.status_code == 200, r.text
    up = r.json()["choice"]["trajectory"]
    assert client.post("/trajectory", json={"trajectory": "sine", "duration_s": 10.0}
                       ).status_code == 200
    r = client.post("/trajectory", json={"trajectory": up})  # the session's own upload
    assert r.status_code == 200 and rt.choice.trajectory == up
    assert client.post("/trajectory", json={"trajectory": "sine", "duration_s": 10.0}
                       ).status_code == 200


def _asgi_upload(app, chunks: int, chunk: bytes, content_length: int | None):
    """POST the upload through the ASGI interface; returns (status, body, chunks read)."""
    sent = {"n": 0}
    out: dict = {"body": b""}

    async def receive():
        if sent["n"] >= chunks:
            return {"type": "http.request", "body": b"", "more_body": False}
        sent["n"] += 1
        return {"type": "http.request", "body": chunk, "more_body": sent["n"] < chunks}

    async def send(msg):
        if msg["type"] == "http.response.start":
            out["status"] = msg["status"]
        elif msg["type"] == "http.response.body":
            out["body"] += msg.get("body", b"")

    headers = [(b"host", b"testserver"), (b"authorization", f"Bearer {TOKEN}".encode()),
               (b"content-type", b"text/csv")]
    if content_length is not None:
        headers.append((b"content-length", str(content_length).encode()))
    scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1",
             "method": "POST", "scheme": "http", "path": "/panel/api/trajectory/upload",
             "raw_path": b"/panel/api/trajectory/upload", "root_path": "",
             "query_string": b"name=big.csv", "headers": headers,
             "server": ("testserver", 80), "client": ("127.0.0.1", 5000)}
    asyncio.run(app(scope, receive, send))
    return out["status"], out["body"], sent["n"]


def test_upload_limited_while_it_streams(rt):
    """Issue 20: a 100 MB upload was read into memory before the 413. Now the
    Content-Length is checked first (nothing read) and a body without one is cut at the
    limit; nothing is written."""
    app, ctx = _panel(rt, upload_max_bytes=3_000_000)
    uploads = rt.root / "s1" / "uploads"
    before = sorted(uploads.glob("*")) if uploads.exists() else []
    mb = b"x" * 1_000_000
    status, body, read = _asgi_upload(app, 100, mb, content_length=100_000_000)
    assert status == 413 and b"larger than 3 MB" in body
    assert read == 0  # refused on the header
    status, body, read = _asgi_upload(app, 100, mb, content_length=None)  # chunked
    assert status == 413 and read <= 4  # stopped at the limit, not after 100 MB
    now = sorted(uploads.glob("*")) if uploads.exists() else []
    assert now == before


# ---- malformed requests: 4xx with a message --------------------------------------------


@pytest.mark.parametrize("method,path,kw,code,words", [
    ("POST", "/panel/api/faults", {"json": {"set": [1]}}, 422, "set: must be an object"),
    ("POST", "/panel/api/faults", {"json": {"set": {"added_mass_kg": "1.5"}}}, 422,
     "added_mass_kg: must be a number"),
    ("POST", "/panel/api/faults", {"json": {"set": {"added_mass_kg": True}}}, 422,
     "added_mass_kg: must be a number"),
    ("POST", "/panel/api/faults", {"content": '{"set": {"air_ratio": NaN}}',
                                   "headers": {"Content-Type": "application/json"}}, 422,
     "NaN is not a number"),
    ("POST", "/panel/api/faults", {"content": "set=1",
                                   "headers": {"Content-Type": "text/plain"}}, 415,
     "application/json"),
    ("POST", "/panel/api/faults", {"content": "{not json",
                                   "headers": {"Content-Type": "application/json"}}, 422,
     "not valid JSON"),
    ("POST", "/panel/api/faults", {"json": [1, 2]}, 422, "must be a JSON object"),
    ("GET", "/panel/api/timing?seconds=nan", {}, 422, "seconds"),
    ("GET", "/panel/api/timing?seconds=inf", {}, 422, "seconds"),
    ("GET", "/panel/api/timing?seconds=-1", {}, 422, "seconds"),
    ("GET", "/panel/api/timing?seconds=0", {}, 422, "seconds"),
    ("GET", "/panel/api/events?since=-1", {}, 422, "since"),
    ("POST", "/panel/api/lease", {"json": {"force": "yes"}}, 422, "force: must be true"),
    ("POST", "/panel/api/lease", {"json": {"label": 5}}, 422, "label: must be a string"),
    ("POST", "/panel/api/lease", {"json": {"forse": True}}, 422, "forse"),
    ("POST", "/panel/api/gains", {"json": {"values": [1]}}, 422, "values"),
    ("POST", "/panel/api/gains", {"json": {"values": {"k1_1_s": "2"}}}, 422, "k1_1_s"),
    ("POST", "/trajectory", {"content": '{"trajectory": "sine", "duration_s": NaN}',
                             "headers": {"Content-Type": "application/json"}}, 422, ""),
    ("POST", "/trajectory", {"json": {"trajectory": "sine", "duration_s": "10"}}, 422, ""),
    ("POST", "/presets", {"json": {"gains": 5}}, 422, ""),
])
def test_malformed_requests_are_4xx_with_a_message(client, rt, method, path, kw, code, words):
    """Issue 20: {"set": [1]} and timing?seconds=nan gave 500 with a traceback; the
    string "1.5" was taken as a fault value. Every one is now a 4xx with a message."""
    before = rt.choice
    r = client.request(method, path, **kw)
    assert r.status_code == code, r.text
    detail = r.json()["detail"]
    assert detail and (words in json.dumps(detail))
    assert rt.choice == before


def test_rig_serve_defaults_to_the_robust_gains(monkeypatch):
    """Issue 20: `hftc rig serve` defaulted to the `ga` gains; every other driver to
    `robust`."""
    from typer.testing import CliRunner

    import hydraulic_ftc.panel.serve as serve_mod
    from hydraulic_ftc.cli import app
    from hydraulic_ftc.rig.controller import ControllerChoice

    seen = {}
    monkeypatch.setattr(serve_mod, "serve", lambda opt, out=print: seen.setdefault("o", opt))
    assert CliRunner().invoke(app, ["rig", "serve"]).exit_code == 0
    assert seen["o"].gains == "robust" == ControllerChoice().gains


def _scope(host: str, origin: str | None = None, server=("127.0.0.1", 8765)) -> dict:
    headers = [(b"host", host.encode())] + ([(b"origin", origin.encode())] if origin else [])
    return {"type": "http", "scheme": "http", "headers": headers, "server": server}


def test_guard_names_and_ports():
    """Issue 20: which Host / Origin the guard takes (the names this server answers as,
    with its port) and the printed address (token in the query, IPv6 in brackets)."""
    import socket

    from hydraulic_ftc.rig.server import SiteGuard, panel_url

    g = SiteGuard(None, "127.0.0.1")
    ok = [("127.0.0.1:8765", None), ("localhost:8765", "http://localhost:8765"),
          ("[::1]:8765", "http://127.0.0.1:8765"), ("LOCALHOST:8765", None)]
    bad = [("127.0.0.1:8766", None), ("127.0.0.1", None), ("evil.example:8765", None),
           ("127.0.0.1:8765", "http://127.0.0.1:8766"), ("127.0.0.1:8765", "null"),
           ("127.0.0.1:8765", "file://"), ("127.0.0.1:8765", "http://evil.example:8765"),
           ("127.0.0.1:notaport", None), ("", None)]
    for host, origin in ok:
        assert g.check(_scope(host, origin)) is None, (host, origin)
    for host, origin in bad:
        assert g.check(_scope(host, origin)) is not None, (host, origin)
    # bound to every interface: the address the connection came in on, and this machine's
    # name; still not another name
    g = SiteGuard(None, "0.0.0.0")
    lan = ("192.168.1.20", 8765)
    assert g.check(_scope("192.168.1.20:8765", "http://192.168.1.20:8765", lan)) is None
    assert g.check(_scope(f"{socket.gethostname()}:8765", None, lan)) is None
    assert g.check(_scope("evil.example:8765", None, lan)) is not None
    assert g.check(_scope("192.168.1.21:8765", None, lan)) is not None
    assert SiteGuard(None, "bench.lab").check(_scope("bench.lab:8765")) is None
    # fetch metadata: another page's GET without Origin (an <img>, a no-cors fetch)
    g = SiteGuard(None, "127.0.0.1")

    def meta(site, mode, method="GET"):
        sc = _scope("127.0.0.1:8765")
        sc["method"] = method
        sc["headers"] += [(b"sec-fetch-site", site.encode()), (b"sec-fetch-mode", mode.encode())]
        return g.check(sc)

    assert meta("cross-site", "no-cors") is not None
    assert meta("same-site", "no-cors") is not None  # another port of 127.0.0.1
    assert meta("cross-site", "navigate", "POST") is not None  # a form post
    assert meta("same-origin", "cors") is None and meta("none", "navigate") is None
    assert meta("cross-site", "navigate") is None  # following a link to the panel
    assert panel_url("0.0.0.0", 8765, "a b/c") == "http://127.0.0.1:8765/panel/?token=a%20b%2Fc"
    assert panel_url("::1", 1, "t") == "http://[::1]:1/panel/?token=t"
