"""The command server: FastAPI + uvicorn, the JSON API of :mod:`hydraulic_ftc.rig.commands`.

(No ``from __future__ import annotations`` here: FastAPI reads the annotations at run time.)
"""

import asyncio
import dataclasses
import ipaddress
import json
import secrets
import socket
import threading
import time
import urllib.parse

from fastapi import Depends, FastAPI, HTTPException, WebSocket, WebSocketDisconnect
from fastapi.requests import HTTPConnection
from pydantic import BaseModel, ConfigDict

from hydraulic_ftc.config.loader import is_path
from hydraulic_ftc.errors import ConfigError, HftcError, TrajectoryError

LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")
WILDCARD_HOSTS = ("0.0.0.0", "::", "")
MAX_JSON_BYTES = 1_000_000  # every request body but the trajectory upload (its own limit)


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def session_token(token: str | None = None, env: str | None = None) -> str:
    """The secret every client must present: ``token`` (``--token``), else ``env``
    (``$HFTC_RIG_TOKEN``, empty = unset), else a new one for this session
    (:func:`secrets.token_urlsafe`). A blank one is refused (it would protect nothing)."""
    for name, value in (("--token", token), ("HFTC_RIG_TOKEN", env or None)):
        if value is None:
            continue
        if not value.strip():
            raise ConfigError(f"{name}: a blank token protects nothing; give a secret or "
                              "leave it out (a new one is made for each session)")
        return value
    return secrets.token_urlsafe(24)


def token_ok(token: str | None, headers, query) -> bool:
    """``Authorization: Bearer TOKEN`` or ``?token=TOKEN`` (constant-time compare)."""
    if token is None:
        return True
    auth = headers.get("authorization", "")
    return (secrets.compare_digest(auth.encode(), f"Bearer {token}".encode())
            or secrets.compare_digest(query.get("token", "").encode(), token.encode()))


def panel_url(host: str, port: int, token: str | None, path: str = "/panel/") -> str:
    """The address to open (the token in the query, as notebook servers print it)."""
    shown = "127.0.0.1" if host in WILDCARD_HOSTS else host
    if ":" in shown:
        shown = f"[{shown}]"
    q = f"?token={urllib.parse.quote(token, safe='')}" if token else ""
    return f"http://{shown}:{port}{path}{q}"


def _split_hostport(value: str) -> tuple[str, int | None] | None:
    try:
        u = urllib.parse.urlsplit("//" + value)
        return (u.hostname or "").lower(), u.port
    except ValueError:
        return None


class SiteGuard:
    """ASGI middleware: only this server's own page may talk to it.

    On every HTTP request and WebSocket (localhost included):

    * ``Host`` must name this server: 127.0.0.1, localhost, [::1], the bound host, the
      address the connection came in on (an IP literal), or this machine's host name when
      bound to every interface; with the server's port. Anything else (a DNS-rebinding
      attack's ``evil.example``) is refused with 403.
    * ``Origin``, when the client sends one (browsers do on every cross-origin request, on
      POSTs and on WebSockets), must be such an address too, on the same port. A page from
      another origin (``http://evil.example``, another local port, ``null``) gets 403.
    * ``Sec-Fetch-Site``, when sent, must be ``same-origin`` or ``none`` (the address typed
      or opened), except for following a link (a GET navigation).
    """

    def __init__(self, app, bound_host: str = "127.0.0.1", extra_hosts=()):
        self.app = app
        names = set(LOOPBACK_NAMES) | {h.lower().strip("[]") for h in extra_hosts}
        if bound_host not in WILDCARD_HOSTS:
            names.add(bound_host.lower().strip("[]"))
        else:
            names.add(socket.gethostname().lower())
        self.names = names

    def check(self, scope) -> str | None:
        headers = {k.decode("latin-1").lower(): v.decode("latin-1")
                   for k, v in scope.get("headers", [])}
        server = scope.get("server") or (None, None)
        names = self.names | ({str(server[0]).lower()} if server[0] else set())
        port = server[1]
        secure = scope.get("scheme") in ("https", "wss")
        default_port = 443 if secure else 80
        host = headers.get("host", "")
        hp = _split_hostport(host)
        if hp is None or hp[0] not in names or (port is not None
                                                 and (hp[1] or default_port) != port):
            return (f"Host {host!r} is not an address of this server (127.0.0.1, localhost, "
                    f"[::1] or the bound host, port {port}): refused")
        origin = headers.get("origin")
        if origin is not None:
            u = urllib.parse.urlsplit(origin)
            try:
                o_port = u.port or (443 if u.scheme == "https" else 80)
            except ValueError:
                o_port = None
            if (u.scheme not in ("http", "https") or (u.hostname or "").lower() not in names
                    or (port is not None and o_port != port)):
                return (f"Origin {origin!r} is not this server's page: cross-site requests "
                        "are refused")
        # browsers also label every request (fetch metadata): a request another page makes
        # (an image, a script tag, a no-cors fetch: no Origin on a GET) is "cross-site" or
        # "same-site" (another port); only following a link to the panel is left to it
        site = headers.get("sec-fetch-site")
        if site is not None and site not in ("same-origin", "none") and not (
                scope.get("method") == "GET" and headers.get("sec-fetch-mode") == "navigate"):
            return (f"a {site} request (Sec-Fetch-Site) is not this server's page: "
                    "refused")
        return None

    async def __call__(self, scope, receive, send):
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        msg = self.check(scope)
        if msg is None:
            return await self.app(scope, receive, send)
        body = json.dumps({"detail": msg}).encode()
        start = {"status": 403, "headers": [(b"content-type", b"application/json"),
                                            (b"content-length", str(len(body)).encode())]}
        if scope["type"] == "http":
            await send({"type": "http.response.start", **start})
            await send({"type": "http.response.body", "body": body})
        elif "websocket.http.response" in scope.get("extensions", {}):
            await send({"type": "websocket.http.response.start", **start})
            await send({"type": "websocket.http.response.body", "body": body})
        else:
            await send({"type": "websocket.close", "code": 1008, "reason": msg[:120]})


class Presets(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)
    scenario: str | None = None
    gains: str | None = None
    estimator: str | None = None
    ranges: str | None = None
    load_mode: str | None = None
    force_controller: str | None = None


class TrajectoryReq(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)
    trajectory: str
    duration_s: float | None = None


def plain_validation_errors(app) -> None:
    """422 with one line naming each bad field, without echoing the input (FastAPI's own
    answer repeats it, and a NaN in it made that answer a 500)."""
    from fastapi.exceptions import RequestValidationError
    from fastapi.responses import JSONResponse

    @app.exception_handler(RequestValidationError)
    async def _invalid(request, exc):
        parts = []
        for e in exc.errors():
            loc = [str(x) for x in e.get("loc", ())]
            where = ".".join(loc[1:]) if len(loc) > 1 else (loc[0] if loc else "request")
            parts.append(f"{where}: {e.get('msg', 'invalid')}")
        return JSONResponse({"detail": "; ".join(parts) or "invalid request"}, status_code=422)


def make_app(rt, token=None, host: str = "127.0.0.1"):
    """FastAPI application of the command interface (see :mod:`hydraulic_ftc.rig.commands`).

    ``token``: the session's secret (``hftc rig serve`` always has one; ``None`` only for
    in-process use). ``host``: the bound interface, for the :class:`SiteGuard`'s Host and
    Origin checks. No ``/docs``, ``/redoc`` or ``/openapi.json``.

    Over this API, ``/presets`` and ``/trajectory`` take shipped names only, or files of this
    session (``app.state.session_files``: the panel's uploads and gains edits, and the files
    the server was started with); no other path on the server is read.
    """

    def auth(conn: HTTPConnection):  # HTTP: Bearer header; WebSocket: ?token=
        if not token_ok(token, conn.headers, conn.query_params):
            raise HTTPException(401, "missing or wrong token")

    app = FastAPI(title="hftc rig", version="1", dependencies=[Depends(auth)],
                  docs_url=None, redoc_url=None, openapi_url=None,
                  max_body_size=MAX_JSON_BYTES)
    app.add_middleware(SiteGuard, bound_host=host)
    plain_validation_errors(app)
    app.state.session_files = {str(v) for k, v in dataclasses.asdict(rt.choice).items()
                               if isinstance(v, str) and is_path(v)}

    def check_files(**values):
        for field, v in values.items():
            if v is not None and is_path(v) and str(v) not in app.state.session_files:
                raise HTTPException(422, f"{field}: a shipped name (GET /presets) or a file "
                                         "uploaded in this session; other paths on the "
                                         "server are not read")

    def call(fn, *a, **kw):
        try:
            return fn(*a, **kw)
        except (ConfigError, TrajectoryError) as e:
            code = 409 if str(e).startswith("not allowed") else 422
            raise HTTPException(code, str(e)) from None
        except HftcError as e:
            raise HTTPException(503, str(e)) from None

    @app.get("/status")
    def status():
        return rt.status()

    @app.post("/command/{name}")
    def command(name: str):
        return call(rt.command, name)

    @app.get("/presets")
    def presets():
        from hydraulic_ftc.config.iarc import PRESET_DIR
        from hydraulic_ftc.config.scenario import list_scenarios
        from hydraulic_ftc.trajectories import TRAJECTORY_NAMES

        names = sorted(p.stem for p in PRESET_DIR.glob("*.toml"))
        return {"scenarios": list_scenarios(), "trajectories": list(TRAJECTORY_NAMES),
                "gains": [n[6:] for n in names if n.startswith("gains_")],
                "estimator": [n[10:] for n in names if n.startswith("estimator_")],
                "ranges": [n[7:] for n in names if n.startswith("ranges_")],
                "selected": dataclasses.asdict(rt.choice)}

    @app.post("/presets")
    def select_presets(req: Presets):
        values = {k: v for k, v in req.model_dump().items() if v is not None}
        check_files(**values)
        return call(rt.select, **values)

    @app.post("/trajectory")
    def load_trajectory(req: TrajectoryReq):
        check_files(trajectory=req.trajectory)
        return call(rt.select, trajectory=req.trajectory, duration_s=req.duration_s)

    @app.websocket("/monitor")
    async def monitor(ws: WebSocket):
        if not token_ok(token, ws.headers, ws.query_params):
            await ws.close(code=1008)
            return
        await ws.accept()
        period = 0.01  # 100 Hz (E.1.1)
        nxt = time.monotonic()
        try:
            while True:
                await ws.send_text(json.dumps(rt.monitor_frame()))
                nxt += period
                await asyncio.sleep(max(0.0, nxt - time.monotonic()))
        except (WebSocketDisconnect, RuntimeError):
            return

    return app


class CommandServer:
    """uvicorn serving :func:`make_app` in a background thread (no signal handlers)."""

    def __init__(self, rt, host: str = "127.0.0.1", port: int = 8765, token=None):
        if not _is_loopback(host) and token is None:
            raise ConfigError(f"host: binding the command server to {host!r} needs a token "
                              "(--token or HFTC_RIG_TOKEN); nobody else may move the bench")
        import uvicorn

        self.token = session_token(token)  # localhost too: a new secret unless given
        self.host, self.port = host, port
        cfg = uvicorn.Config(make_app(rt, self.token, host), host=host, port=port,
                             log_level="warning", lifespan="off")
        self.server = uvicorn.Server(cfg)
        self.server.install_signal_handlers = lambda: None  # the loop's thread owns signals
        self.thread = threading.Thread(target=self.server.run, name="hftc-server", daemon=True)

    def start(self):
        self.thread.start()
        for _ in range(200):
            if self.server.started:
                break
            time.sleep(0.025)
        if self.server.started:
            self.port = self.server.servers[0].sockets[0].getsockname()[1]
        return self

    @property
    def url(self) -> str:
        """``http://HOST:PORT/?token=...`` (the token in the query, for a script to keep)."""
        return panel_url(self.host, self.port, self.token, "/")

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=5)
