"""The panel's web side: static files and the endpoints the runtime's command API lacks.

:func:`attach` takes the FastAPI app of :func:`hydraulic_ftc.rig.server.make_app` and adds

* a **control lease** (middleware on the whole app): one client controls, others watch.
  A panel takes the lease (``POST /panel/api/lease``), renews it every few seconds and sends
  its id in ``X-Hftc-Client``; while a lease is held, every changing request
  (``POST /command/*``, ``/presets``, ``/trajectory``, the panel's own POSTs) from anyone
  else is refused with 423. ``POST /command/estop`` is always accepted, from every client:
  a watcher must be able to stop the bench. A lease not renewed for ``lease_s`` lapses.
  ``{"force": true}`` takes it from its holder (only with the session's token): an event
  ``lease_takeover``, and the old holder's renewal / ``GET`` say who took it (``lost_to``).
  Client ids are never shown to other clients (events name the holder's label).
* Origin / Host checks and the token: :class:`hydraulic_ftc.rig.server.SiteGuard` and
  :func:`hydraulic_ftc.rig.server.token_ok` (docs/panel.md, "Access and security").
* a sub-application under ``/panel`` (its own token check, header or ``?token=``, so that
  the browser's WebSocket and downloads can carry it):

  ======================================  ===================================================
  ``GET  /panel/``                        the panel (static HTML/JS/CSS)
  ``GET  /panel/vendor/plotly.min.js``    plotly.js of the installed ``plotly`` package
  ``GET  /panel/api/state``               latch history, backend, bench, recording, lease,
                                          virtual bench status (faults, watchdog, stalls)
  ``GET  /panel/api/timing``              loop timing of the last seconds: period histogram,
                                          deadline misses, lateness and compute percentiles
  ``POST /panel/api/trajectory/upload``   CSV body, ``?name=file.csv``: read by
                                          :func:`hydraulic_ftc.trajectories.from_csv` through
                                          the runtime's own ``select`` (CLI messages)
  ``GET  /panel/api/gains``               the selected gains, with the fields' limits
  ``POST /panel/api/gains``               edited gains, validated by the TOML files' model
                                          (:class:`hydraulic_ftc.config.iarc.Gains`), written
                                          to a TOML file of the session and selected
  ``POST /panel/api/faults``              fault injection on the virtual bench (its
                                          :class:`~hydraulic_ftc.rig.virtual_bench.FaultSet`)
  ``GET  /panel/api/faults/catalogue``    the fault classes the table offers (from
                                          config/fault_catalogue.py: field, label, unit, range)
  ``POST /panel/api/faults/clear``        back to the bench file's values
  ``POST /panel/api/bench/reset_plant``   virtual bench: rod at rest at mid-stroke (idle only)
  ``GET  /panel/api/events``              the session's event log (every command and fault
                                          with its sample number and time)
  ``GET  /panel/api/recordings``          recordings under the record root
  ``GET  /panel/api/recordings/{n}/{f}``  download ``tdms``, ``parquet``, ``events``,
                                          ``summary``
  ``GET  /panel/api/recordings/{n}/figure``  the run's figure (plotly JSON)
  ``WS   /panel/monitor``                 the 100 Hz stream (every 10th sample) in 25
                                          batches per second, columns by name, with all seven
                                          estimates and (virtual bench) their true values
  ======================================  ===================================================

Every event (command, preset, trajectory, gains, fault) is appended to ``events.jsonl`` in
the session's recording folder with the runtime's sample number and time; at the end of the
session :func:`append_events_to_tdms` writes them into ``recording.tdms`` as group ``events``.
"""

from __future__ import annotations

import asyncio
import dataclasses
import datetime as _dt
import json
import math
import re
import threading
import time
from pathlib import Path

import numpy as np
from fastapi import FastAPI, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse, JSONResponse, RedirectResponse, StreamingResponse
from fastapi.staticfiles import StaticFiles
from starlette.middleware import Middleware
from starlette.middleware.base import BaseHTTPMiddleware

from hydraulic_ftc.config import fault_catalogue
from hydraulic_ftc.config.units import PER_BAR, PER_L_MIN
from hydraulic_ftc.errors import ConfigError, HftcError
from hydraulic_ftc.rig.modes import Mode

STATIC_DIR = Path(__file__).with_name("static")
FILES = {"tdms": "recording.tdms", "parquet": "recording.parquet", "events": "events.jsonl",
         "summary": "summary.json"}
FAULT_FIELDS = fault_catalogue.BENCH_FIELDS  # the panel's fault table (GET .../faults/catalogue)
_CHANGING = re.compile(r"^/(command/[a-z]+|presets|trajectory|panel/api/(?!lease).*)$")


def plotly_js_path() -> Path:
    """plotly.min.js shipped in the ``plotly`` package's data."""
    from importlib.resources import files

    return Path(str(files("plotly") / "package_data" / "plotly.min.js"))


# ---- the control lease -------------------------------------------------------------------


class Lease:
    """Who controls the bench. Thread-safe; times on the monotonic clock."""

    def __init__(self, lease_s: float = 10.0):
        self.lease_s = lease_s
        self.holder: str | None = None
        self.label = ""
        self.expires = 0.0
        self.lost: dict[str, dict] = {}  # client -> {"by", "at"}: whose lease was taken
        self._lock = threading.Lock()

    def current(self) -> str | None:
        with self._lock:
            if self.holder is not None and time.monotonic() > self.expires:
                self.holder = None
            return self.holder

    def acquire(self, client: str, label: str = "", force: bool = False) -> bool | dict:
        """True when ``client`` holds the lease now; False when another client does.

        ``force`` takes it from the holder (the caller checks the secret first) and returns
        ``{"from": old label}``; the old holder's next renewal or ``GET`` says who took it.
        """
        if not client:
            raise ConfigError("client: a client id is needed to take control "
                              "(header X-Hftc-Client)")
        now = time.monotonic()
        with self._lock:
            if self.holder is not None and now > self.expires:
                self.holder = None
            taken = None
            if self.holder not in (None, client):
                if not force:
                    return False
                taken = {"from": self.label or "a panel"}
                self.lost[self.holder] = {"by": label or "a panel",
                                          "at": _dt.datetime.now(_dt.UTC).isoformat(
                                              timespec="seconds")}
            self.lost.pop(client, None)
            self.holder, self.label, self.expires = client, label, now + self.lease_s
            return taken or True

    def lost_to(self, client: str | None) -> dict | None:
        with self._lock:
            return self.lost.get(client) if client else None

    def release(self, client: str) -> None:
        with self._lock:
            self.lost.pop(client, None)
            if self.holder == client:
                self.holder = None

    def label_of(self, client: str | None) -> str | None:
        """The holder's label when ``client`` holds the lease (events name labels, never
        client ids)."""
        with self._lock:
            return self.label or "a panel" if client and client == self.holder else None

    def allows(self, client: str | None) -> bool:
        h = self.current()
        return h is None or h == client


# ---- the event log -----------------------------------------------------------------------


class EventLog:
    """Operator events with the runtime's sample number; appended to ``events.jsonl``."""

    def __init__(self, rt, path: Path | None):
        self.rt = rt
        self.path = path
        self.events: list[dict] = []
        self._lock = threading.Lock()

    def add(self, kind: str, **detail) -> dict:
        k = int(self.rt.loop.k)
        ev = {"seq": k, "t_s": round(k * self.rt.loop.dt, 6),
              "wall_time": _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds"),
              "kind": kind, **detail}
        with self._lock:
            self.events.append(ev)
            if self.path is not None:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                with self.path.open("a", encoding="utf-8") as fh:
                    fh.write(json.dumps(ev, default=str) + "\n")
        return ev


def append_events_to_tdms(tdms_path: Path, events: list[dict]) -> None:
    """Write the events into the TDMS file as group ``events`` (one more segment)."""
    if not events or not Path(tdms_path).is_file():
        return
    from nptdms import ChannelObject, GroupObject, TdmsWriter

    objs = [GroupObject("events", properties={"description": "operator events (panel)"}),
            ChannelObject("events", "seq", np.array([e["seq"] for e in events], dtype=float),
                          properties={"unit_string": "-"}),
            ChannelObject("events", "t", np.array([e["t_s"] for e in events], dtype=float),
                          properties={"unit_string": "s"}),
            ChannelObject("events", "kind", [e["kind"] for e in events]),
            ChannelObject("events", "detail", [json.dumps(
                {k: v for k, v in e.items() if k not in ("seq", "t_s", "kind")}, default=str)
                for e in events])]
    with TdmsWriter(str(tdms_path), mode="a") as w:
        w.write_segment(objs)


# ---- panel state shared by the endpoints -------------------------------------------------


@dataclasses.dataclass
class PanelContext:
    rt: object  # hydraulic_ftc.rig.commands.Runtime
    record_root: Path
    session_dir: Path | None
    token: str | None = None
    bench_addr: tuple[str, int] | None = None  # virtual bench CONTROL address (None: none)
    plant_bench: object | None = None  # the virtual bench's bench file (for the truth)
    lease: Lease = dataclasses.field(default_factory=Lease)
    events: EventLog | None = None
    info: dict = dataclasses.field(default_factory=dict)  # backend / bench description
    bench_status: dict = dataclasses.field(default_factory=dict)
    truth: object | None = None
    upload_max_bytes: int = 50_000_000  # trajectory CSV upload

    def __post_init__(self):
        if self.events is None:
            self.events = EventLog(self.rt, None if self.session_dir is None
                                   else self.session_dir / FILES["events"])
        if self.plant_bench is not None and self.bench_addr is not None:
            from hydraulic_ftc.panel.truth import Truth

            self.truth = Truth(self.plant_bench)

    # the virtual bench
    def bench_control(self, request: dict, timeout_s: float = 1.0) -> dict:
        from hydraulic_ftc.rig.virtual_bench import control

        if self.bench_addr is None:
            raise ConfigError("fault injection needs the virtual bench (backend virtual)")
        reply = control(request, self.bench_addr, timeout_s=timeout_s)
        if not reply.get("ok"):
            raise ConfigError(reply.get("error", "the virtual bench refused the request"))
        return reply

    def poll_bench(self, stop: threading.Event, period_s: float = 0.5) -> None:
        """Keep ``bench_status`` fresh (faults, watchdog, stalls); runs in a thread."""
        while not stop.wait(period_s):
            if self.bench_addr is None:
                return
            try:
                st = self.bench_control({"op": "status"}, timeout_s=0.5)
                st["reachable"] = True
            except HftcError as e:
                st = dict(self.bench_status, reachable=False, error=str(e))
            self.bench_status = st


def _client(headers) -> str | None:
    return headers.get("x-hftc-client")


def _token_ok(token: str | None, headers, query) -> bool:
    from hydraulic_ftc.rig.server import token_ok

    return token_ok(token, headers, query)


def attach(app, ctx: PanelContext):
    """Add the lease middleware and mount the panel on the runtime's app; returns ``app``."""
    rt = ctx.rt

    class LeaseMiddleware(BaseHTTPMiddleware):
        async def dispatch(self, request, call_next):
            path = request.url.path
            if path == "/" and request.method == "GET":
                q = f"?{request.url.query}" if request.url.query else ""
                return RedirectResponse(f"/panel/{q}")
            if (request.method in ("POST", "PUT", "DELETE") and path != "/command/estop"
                    and _CHANGING.match(path) and not ctx.lease.allows(_client(request.headers))):
                if not _token_ok(ctx.token, request.headers, request.query_params):
                    return JSONResponse({"detail": "missing or wrong token"}, status_code=401)
                return JSONResponse({"detail": "another client controls the bench (watch only): "
                                     f"{ctx.lease.label or 'a panel'} holds the control lease"},
                                    status_code=423)
            resp = await call_next(request)
            if path.startswith("/command/") and request.method == "POST" and \
                    resp.status_code == 200:
                ctx.events.add("command", name=path.rsplit("/", 1)[-1],
                               by=ctx.lease.label_of(_client(request.headers)))
            elif path in ("/presets", "/trajectory") and request.method == "POST" and \
                    resp.status_code == 200:
                ctx.events.add(path[1:], by=ctx.lease.label_of(_client(request.headers)))
            return resp

    # inside the runtime app's SiteGuard (added by make_app): a foreign origin gets its 403
    # before anything else looks at the request
    app.user_middleware.append(Middleware(LeaseMiddleware))
    session_files = getattr(app.state, "session_files", set())

    from hydraulic_ftc.rig.server import MAX_JSON_BYTES, plain_validation_errors

    panel = FastAPI(title="hftc panel", docs_url=None, redoc_url=None, openapi_url=None,
                    max_body_size=MAX_JSON_BYTES)
    plain_validation_errors(panel)

    @panel.middleware("http")
    async def auth(request: Request, call_next):
        path = request.url.path  # the full path (mounted: /panel/api/...)
        root = request.scope.get("root_path", "")
        if root and path.startswith(root):
            path = path[len(root):]
        if path.startswith("/api/") and not _token_ok(
                ctx.token, request.headers, request.query_params):
            return JSONResponse({"detail": "missing or wrong token"}, status_code=401)
        return await call_next(request)

    def call(fn, *a, **kw):
        try:
            return fn(*a, **kw)
        except ConfigError as e:
            raise HTTPException(409 if str(e).startswith("not allowed") else 422,
                                str(e)) from None
        except HftcError as e:
            raise HTTPException(422, str(e)) from None

    @panel.get("/vendor/plotly.min.js")
    def plotly_js():
        return FileResponse(plotly_js_path(), media_type="text/javascript",
                            headers={"Cache-Control": "max-age=86400"})

    # ---- lease ----
    @panel.get("/api/lease")
    def lease_get(request: Request):
        h = ctx.lease.current()
        me = _client(request.headers)
        out = {"holder": ctx.lease.label if h else None, "you": h is not None and h == me,
               "lease_s": ctx.lease.lease_s}
        lost = ctx.lease.lost_to(me)
        if lost is not None:
            out["lost_to"], out["lost_at"] = lost["by"], lost["at"]
        return out

    @panel.post("/api/lease")
    async def lease_take(request: Request):
        body = await _json(request)
        unknown = set(body) - {"label", "force"}
        if unknown:
            raise HTTPException(422, f"lease: unknown field(s) {sorted(unknown)} (label, "
                                     "force)")
        label, force = body.get("label", ""), body.get("force", False)
        if not isinstance(label, str):
            raise HTTPException(422, "label: must be a string")
        if not isinstance(force, bool):
            raise HTTPException(422, "force: must be true or false")
        label = "".join(c for c in label if c.isprintable())[:60]
        client = _client(request.headers) or ""
        if force and ctx.token is None:  # no secret on this server: nobody may force
            raise HTTPException(403, "force: taking control from its holder needs the "
                                     "session's token, and this server has none")
        # (with a token, every request here has presented it: the panel's auth middleware)
        ok = call(ctx.lease.acquire, client, label, force)
        if not ok:
            lost = ctx.lease.lost_to(client)
            why = (f"control was taken over by {lost['by']} at {lost['at']}; "
                   if lost else "")
            raise HTTPException(423, f"{why}another client controls the bench (watch "
                                     "only); take it over explicitly with force")
        if isinstance(ok, dict):
            ctx.events.add("lease_takeover", by=label or "a panel", taken_from=ok["from"])
        return {"you": True, "lease_s": ctx.lease.lease_s}

    @panel.delete("/api/lease")
    def lease_release(request: Request):
        ctx.lease.release(_client(request.headers) or "")
        return {"you": False}

    # ---- state ----
    @panel.get("/api/state")
    def state():
        st = rt.status()
        rec = rt.recorder
        st.update({
            "latch_history": list(rt.loop.latches),
            "info": ctx.info,
            "recording": {"folder": None if ctx.session_dir is None else ctx.session_dir.name,
                          "files": {k: str(v) for k, v in rec.paths.items()},
                          "rows_written": int(rec.rows_written)},
            "bench_status": ctx.bench_status,
            "lease": {"holder": ctx.lease.label if ctx.lease.current() else None},
        })
        return st

    @panel.get("/api/timing")
    def timing(seconds: float = 5.0):
        if not (math.isfinite(seconds) and 0.0 < seconds <= 3600.0):
            raise HTTPException(422, f"seconds: a number of seconds > 0 and <= 3600, got "
                                     f"{seconds!r}")
        return loop_timing(rt, seconds)

    # ---- trajectory upload (the runtime's own CSV reader) ----
    # its own limit (ctx.upload_max_bytes, _read_limited: a message naming it) instead of
    # the apps' MAX_JSON_BYTES
    @panel.post("/api/trajectory/upload", max_body_size=1 << 62)
    async def upload(request: Request, name: str = "upload.csv"):
        safe = re.sub(r"[^A-Za-z0-9_.-]", "_", Path(name).name) or "upload.csv"
        if not safe.lower().endswith(".csv"):
            raise HTTPException(422, f"trajectory file {name!r}: must be a .csv file")
        body = await _read_limited(request, ctx.upload_max_bytes)
        folder = (ctx.session_dir or ctx.record_root) / "uploads"
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{len(list(folder.glob('*.csv'))):03d}_{safe}"
        path.write_bytes(body)
        try:
            res = await asyncio.to_thread(rt.select, trajectory=str(path), duration_s=None)
        except HftcError as e:
            path.unlink(missing_ok=True)
            msg = str(e).replace(str(path), Path(name).name)
            code = 409 if msg.startswith("not allowed") else 422
            raise HTTPException(code, msg) from None
        session_files.add(str(path))  # POST /trajectory may select it again
        ctx.events.add("trajectory_upload", file=Path(name).name, saved=str(path))
        return res

    # ---- gains ----
    @panel.get("/api/gains")
    def gains_get():
        from hydraulic_ftc.config.iarc import Gains, load_gains

        g = call(load_gains, rt.choice.gains)
        schema = Gains.model_json_schema()["properties"]
        fields = {k: {kk: v.get(kk) for kk in ("description", "exclusiveMinimum", "minimum")
                      if v.get(kk) is not None}
                  for k, v in schema.items() if k not in ("name", "source")}
        return {"selected": rt.choice.gains, "values": g.model_dump(exclude={"name", "source"}),
                "fields": fields, "mode": rt.loop.mode}

    @panel.post("/api/gains")
    async def gains_set(request: Request):
        values = (await _json(request)).get("values", {})
        path = await asyncio.to_thread(call, write_gains, rt, ctx, values)
        session_files.add(str(path))
        try:
            res = await asyncio.to_thread(call, rt.select, gains=str(path))
        except HTTPException:
            path.unlink(missing_ok=True)
            raise
        ctx.events.add("gains", file=path.name, values=values)
        return res

    # ---- faults on the virtual bench ----
    @panel.get("/api/faults/catalogue")
    async def faults_catalogue():
        """The fault table's rows: the catalogue's classes (bench field, label, unit, range)."""
        return {"faults": [r for r in fault_catalogue.as_records()
                           if r["bench_field"] in FAULT_FIELDS]}

    @panel.post("/api/faults")
    async def faults(request: Request):
        from hydraulic_ftc.rig.virtual_bench import validate_faults

        values = (await _json(request)).get("set", {})
        if not isinstance(values, dict):
            raise HTTPException(422, "set: must be an object of fault name -> number")
        values = {k: v for k, v in values.items() if v is not None}
        for k, v in values.items():  # numbers only: "1.5" is a typing slip, not 1.5
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise HTTPException(422, f"fault.{k}: must be a number, got {v!r:.40}")
        call(validate_faults, values)
        reply = await asyncio.to_thread(call, ctx.bench_control, {"op": "fault", "set": values})
        ctx.bench_status = dict(ctx.bench_status, faults=reply["faults"])
        ev = ctx.events.add("fault", set=values)
        return {"faults": reply["faults"], "event": ev}

    @panel.post("/api/faults/clear")
    async def faults_clear():
        reply = await asyncio.to_thread(call, ctx.bench_control, {"op": "clear"})
        ctx.bench_status = dict(ctx.bench_status, faults=reply["faults"])
        ev = ctx.events.add("fault_clear")
        return {"faults": reply["faults"], "event": ev}

    @panel.post("/api/bench/reset_plant")
    async def reset_plant():
        if rt.loop.mode != Mode.IDLE.label:
            raise HTTPException(409, f"not allowed in mode {rt.loop.mode} (the virtual plant is "
                                     "put back at rest only while the runtime is idle)")
        await asyncio.to_thread(call, ctx.bench_control, {"op": "reset_plant"})
        return {"event": ctx.events.add("plant_reset")}

    @panel.get("/api/events")
    def events(since: int = 0):
        if since < 0:
            raise HTTPException(422, f"since: an event number >= 0, got {since}")
        return {"events": ctx.events.events[since:], "n": len(ctx.events.events)}

    # ---- recordings ----
    @panel.get("/api/recordings")
    def recordings():
        return {"recordings": list_recordings(ctx)}

    @panel.get("/api/recordings/{name}/figure")
    def figure(name: str):
        d = _recording_dir(ctx, name)
        return JSONResponse(json.loads(call(run_figure, d, ctx)))

    @panel.get("/api/recordings/{name}/{what}")
    def download(name: str, what: str):
        if what not in FILES:
            raise HTTPException(404, f"file: one of {', '.join(FILES)}")
        p = _recording_dir(ctx, name) / FILES[what]
        if not p.is_file():
            raise HTTPException(404, f"{name}/{FILES[what]} does not exist (yet)")
        if what == "parquet" and _is_active(ctx, name):
            raise HTTPException(409, "the Parquet file of the running session is completed "
                                     "(footer written) when `hftc rig serve` exits; download "
                                     "the TDMS file, which is readable while it is written")
        # the files of the running session grow while they are sent: send a snapshot of a
        # fixed length (TDMS: up to the last complete segment, so it reads back cleanly)
        from hydraulic_ftc.identify.recording import tdms_complete_size

        size = tdms_complete_size(p) if what == "tdms" else p.stat().st_size
        return StreamingResponse(
            _read_upto(p, size), media_type="application/octet-stream",
            headers={"Content-Length": str(size),
                     "Content-Disposition": f'attachment; filename="{name}_{FILES[what]}"'})

    # ---- the monitor stream ----
    @panel.websocket("/monitor")
    async def monitor(ws: WebSocket):
        if not _token_ok(ctx.token, ws.headers, ws.query_params):
            await ws.close(code=1008)
            return
        await ws.accept()
        stream = MonitorStream(ctx)
        period = 1.0 / BATCHES_PER_S
        nxt = time.monotonic()
        try:
            while True:
                batch = stream.next_batch()
                if batch["n"]:
                    await ws.send_text(json.dumps(batch, allow_nan=False))
                nxt += period
                delay = nxt - time.monotonic()
                if delay < -0.5:  # fell far behind (a slow client): do not burst
                    nxt = time.monotonic()
                await asyncio.sleep(max(0.0, delay))
        except (WebSocketDisconnect, RuntimeError):
            return

    panel.mount("/", StaticFiles(directory=STATIC_DIR, html=True), name="static")
    app.mount("/panel", panel)
    return app


def _no_constant(name):
    raise ValueError(f"{name} is not a number in JSON")


async def _json(request) -> dict:
    """The body as a JSON object: ``Content-Type: application/json`` (a ``text/plain`` form
    post is not JSON), no NaN / Infinity; else 415 / 422 with a message."""
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    raw = await request.body()
    if not raw.strip():
        return {}
    if ctype != "application/json":
        raise HTTPException(415, "body: send JSON with Content-Type: application/json")
    try:
        body = json.loads(raw, parse_constant=_no_constant)
    except ValueError as e:
        raise HTTPException(422, f"body: not valid JSON ({e})") from None
    if not isinstance(body, dict):
        raise HTTPException(422, "body: must be a JSON object")
    return body


async def _read_limited(request, limit: int) -> bytes:
    """The request body, refused with 413 as soon as it exceeds ``limit`` bytes: the
    ``Content-Length`` first (nothing read), then while the chunks arrive."""
    msg = f"trajectory CSV larger than {limit / 1e6:g} MB"
    try:
        declared = int(request.headers.get("content-length", "0"))
    except ValueError:
        raise HTTPException(400, "Content-Length: not a number") from None
    if declared > limit:
        raise HTTPException(413, msg)
    parts, n = [], 0
    async for chunk in request.stream():
        n += len(chunk)
        if n > limit:
            raise HTTPException(413, msg)
        parts.append(chunk)
    return b"".join(parts)


# ---- pieces used by the endpoints (plain functions, tested directly) ----------------------


MONITOR_RATE_HZ = 100  # samples per second in the stream (E.1.1)
BATCHES_PER_S = 50  # the 100 Hz samples go out in 50 messages per second


def _col(a: np.ndarray) -> list:
    return [float(v) if math.isfinite(v) else None for v in a]


class MonitorStream:
    """The 100 Hz monitor stream of one client: every ``decimation``-th recorded sample, in
    batches (columns), with the tracking error and (virtual bench) the true theta.

    Samples are taken from the recorder's ring, so none is skipped as long as the client
    keeps up (a batch reaches back at most half the ring).
    """

    def __init__(self, ctx: PanelContext):
        self.ctx = ctx
        self.decimation = max(1, int(round(1.0 / (ctx.rt.loop.dt * MONITOR_RATE_HZ))))
        self.next_k: int | None = None

    def next_batch(self) -> dict:
        from hydraulic_ftc.rig import columns as cl

        rec = self.ctx.rt.recorder
        h = int(rec.head[0])  # rows 0 .. h-1 are published
        cap = rec.ring.shape[0]
        d = self.decimation
        if h == 0:
            return {"n": 0}
        if self.next_k is None:
            self.next_k = ((h - 1) // d) * d  # start with the newest sample
        oldest = h - cap // 2
        if self.next_k < oldest:
            self.next_k = ((oldest + d - 1) // d) * d
        ks = np.arange(self.next_k, h, d)
        if len(ks) == 0:
            return {"n": 0}
        self.next_k = int(ks[-1]) + d
        rows = rec.ring[ks % cap]
        out: dict = {"n": int(len(ks))}
        for c in cl.MONITOR_COLUMNS:  # the runtime's /monitor columns (rig.columns)
            out[c] = _col(rows[:, cl.COL[c]])
        mode = rows[:, cl.C_MODE]
        err = np.where((mode == Mode.RUNNING) | (mode == Mode.STOPPING), rows[:, cl.COL["x_meas"]]
                       - rows[:, cl.COL["x_ref"]], np.nan)
        out["error"] = _col(err)
        out["latch"] = self.ctx.rt.loop.reason_text(int(rows[-1, cl.C_LATCH]))
        ctx = self.ctx
        if ctx.truth is not None and ctx.bench_status.get("faults") is not None:
            cols = {c: rows[:, cl.COL[c]] for c in
                    ("p1_meas", "p2_meas", "ps_meas", "pt_meas", "m_emu", "b_emu", "fc_emu")}
            th = ctx.truth.theta(cols, ctx.bench_status["faults"])
            out["theta_true"] = [_col(th[:, i]) for i in range(7)]
        return out


def _finite(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def loop_timing(rt, seconds: float = 5.0) -> dict:
    """Timing of the last ``seconds`` of samples from the recorder's ring (no copy of state).

    The period of sample k is the time between its wake-up and the previous one:
    ``period + lateness[k] - lateness[k-1]``.
    """
    from hydraulic_ftc.rig import columns as cl

    rec = rt.recorder
    h = int(rec.head[0])
    cap = rec.ring.shape[0]
    n = int(min(max(seconds, 0.1) / rt.loop.dt, h, cap // 2))
    st = rt.loop.stats
    out = {"samples": int(rt.loop.k), "finished_late_total": int(st.finished_late),
           "late_samples_total": int(st.late_samples),
           "max_lateness_ms_total": st.max_lateness_ns * 1e-6, "realtime": rt.loop.realtime,
           "window_s": n * rt.loop.dt}
    if n < 3:
        return out
    idx = np.arange(h - n, h) % cap
    block = rec.ring[idx]
    lat = block[:, cl.C_LATENESS]
    per_ms = (rt.loop.dt + np.diff(lat)) * 1e3
    comp_us = block[:, cl.C_COMPUTE] * 1e6
    edges = np.linspace(0.0, 3.0, 31)
    short = per_ms < 3.0  # the longer ones are counted as "over_3ms"
    counts, _ = np.histogram(np.clip(per_ms[short], 0.0, None), bins=edges)
    health = block[:, cl.C_HEALTH].astype(np.int64)
    q = (50, 99, 99.9)
    out.update({
        "period_hist": {"edges_ms": edges.tolist(), "counts": counts.tolist(),
                        "over_3ms": int(np.count_nonzero(per_ms >= 3.0))},
        "period_ms": {f"p{p:g}": float(np.percentile(per_ms, p)) for p in q}
        | {"max": float(per_ms.max())},
        "lateness_ms": {f"p{p:g}": float(np.percentile(lat * 1e3, p)) for p in q}
        | {"max": float(lat.max() * 1e3)},
        "compute_us": {f"p{p:g}": float(np.percentile(comp_us, p)) for p in q}
        | {"max": float(comp_us.max())},
        "deadline_misses": int(block[:, cl.C_FLATE].sum()),
        "bench_watchdog_samples": int(np.count_nonzero(health & 2)),
        "bench_stalls": int(block[-1, cl.C_BSTALLS]),
        "samples_without_measurement": int(np.count_nonzero(block[:, cl.C_NEW] == 0)),
    })
    return out


def write_gains(rt, ctx: PanelContext, values: dict) -> Path:
    """Validate edited gains as a gains TOML file is validated, then write that file."""
    import tomli_w

    from hydraulic_ftc.config.iarc import Gains
    from hydraulic_ftc.config.loader import validate_dict

    if rt.loop.mode not in (Mode.IDLE.label, Mode.ARMED.label):
        raise ConfigError(f"not allowed in mode {rt.loop.mode} (gains are applied only when "
                          "idle or armed)")
    if not isinstance(values, dict):
        raise ConfigError("values: must be an object of gain name -> number")
    data = {k: v for k, v in values.items() if v is not None}
    data.setdefault("name", "panel_edit")
    data.setdefault("source", f"edited in the operator panel from preset {rt.choice.gains!r}")
    g = validate_dict(Gains, data, source="gains")
    folder = (ctx.session_dir or ctx.record_root) / "gains"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"gains_edit_{len(list(folder.glob('*.toml'))):03d}.toml"
    path.write_text(tomli_w.dumps(g.model_dump(exclude_none=True)), encoding="utf-8")
    return path


def _read_upto(path: Path, size: int, chunk: int = 1 << 20):
    with open(path, "rb") as fh:
        left = size
        while left > 0:
            b = fh.read(min(chunk, left))
            if not b:
                break
            left -= len(b)
            yield b


def _is_active(ctx: PanelContext, name: str) -> bool:
    return ctx.session_dir is not None and ctx.session_dir.name == name


def _recording_dir(ctx: PanelContext, name: str) -> Path:
    if not re.fullmatch(r"[A-Za-z0-9_.-]+", name) or name.startswith("."):
        raise HTTPException(404, f"recording {name!r}: no such recording")
    d = ctx.record_root / name
    if not d.is_dir():
        raise HTTPException(404, f"recording {name!r}: no such recording")
    return d


def list_recordings(ctx: PanelContext) -> list[dict]:
    out = []
    if not ctx.record_root.is_dir():
        return out
    for d in sorted(ctx.record_root.iterdir(), reverse=True):
        if not d.is_dir() or not any((d / f).is_file() for f in FILES.values()):
            continue
        files = {k: (d / f).stat().st_size for k, f in FILES.items() if (d / f).is_file()}
        active = _is_active(ctx, d.name)
        out.append({"name": d.name, "active": active, "files": files,
                    "parquet_complete": "parquet" in files and not active,
                    "modified": _dt.datetime.fromtimestamp(
                        d.stat().st_mtime, _dt.UTC).isoformat(timespec="seconds")})
    return out


FIGURE_COLUMNS = ("t", "mode", "x_meas", "x_ref", "p1_meas", "p2_meas", "p3_meas", "p4_meas",
                  "u_t_v", "u_l_v", "theta1_hat", "theta6_hat", "theta7_hat")


def read_recording(d: Path, columns=FIGURE_COLUMNS, active: bool = False) -> dict:
    """Columns of a recording: Parquet when complete, else the TDMS file (readable while
    it is being written)."""
    pq_path, tdms_path = d / FILES["parquet"], d / FILES["tdms"]
    if pq_path.is_file() and not active:
        from hydraulic_ftc.rig.recorder import read_parquet

        try:
            return read_parquet(pq_path, list(columns))
        except Exception as e:  # noqa: BLE001 - a Parquet without footer (killed session)
            if not tdms_path.is_file():
                raise ConfigError(f"{pq_path.name}: cannot be read ({e})") from None
    if not tdms_path.is_file():
        raise ConfigError(f"recording {d.name}: no recording.tdms or recording.parquet")
    from nptdms import TdmsFile

    f = TdmsFile.read(str(tdms_path))
    chans = {c.name: c for g in f.groups() if g.name != "events" for c in g.channels()}
    missing = [c for c in columns if c not in chans]
    if missing:
        raise ConfigError(f"recording {d.name}: channels {missing} missing")
    n = min(len(chans[c]) for c in columns)
    return {c: np.asarray(chans[c][:n], dtype=float) for c in columns}


def run_figure(d: Path, ctx: PanelContext, max_points: int = 4000) -> str:
    """The run's figure (plotly JSON): position and reference, error, pressures, valves,
    estimates; the operator events as vertical lines."""
    from plotly.subplots import make_subplots

    data = read_recording(d, active=_is_active(ctx, d.name))
    n = len(data["t"])
    if n == 0:
        raise ConfigError(f"recording {d.name}: no samples yet")
    step = max(1, n // max_points)
    s = slice(0, n, step)
    t = data["t"][s]
    fig = make_subplots(rows=5, cols=1, shared_xaxes=True, vertical_spacing=0.03,
                        subplot_titles=("position [mm]", "tracking error [mm]",
                                        "pressures [bar]", "valve commands [V]",
                                        "leakage estimates theta6, theta7 [L/min]"))
    moving = (data["mode"] == Mode.RUNNING) | (data["mode"] == Mode.STOPPING)
    err = np.where(moving, data["x_meas"] - data["x_ref"], np.nan)
    fig.add_scatter(x=t, y=data["x_meas"][s] * 1e3, name="x", row=1, col=1)
    fig.add_scatter(x=t, y=data["x_ref"][s] * 1e3, name="x_ref", row=1, col=1)
    fig.add_scatter(x=t, y=err[s] * 1e3, name="x - x_ref", row=2, col=1)
    for c in ("p1", "p2", "p3", "p4"):
        fig.add_scatter(x=t, y=data[f"{c}_meas"][s] * PER_BAR, name=c, row=3, col=1)
    fig.add_scatter(x=t, y=data["u_t_v"][s], name="u_t", row=4, col=1)
    fig.add_scatter(x=t, y=data["u_l_v"][s], name="u_l", row=4, col=1)
    lmin = PER_L_MIN
    fig.add_scatter(x=t, y=data["theta6_hat"][s] * lmin, name="theta6_hat", row=5, col=1)
    fig.add_scatter(x=t, y=data["theta7_hat"][s] * lmin, name="theta7_hat", row=5, col=1)
    ev_path = d / FILES["events"]
    if ev_path.is_file():
        for line in ev_path.read_text(encoding="utf-8").splitlines():
            ev = json.loads(line)
            if ev.get("kind") in ("fault", "fault_clear", "command"):
                label = ev.get("name") or ev["kind"]
                fig.add_vline(x=ev["t_s"], line_width=1, line_dash="dot", line_color="#888")
                fig.add_annotation(x=ev["t_s"], y=1.0, yref="paper", text=label,
                                   showarrow=False, font={"size": 9}, textangle=-90,
                                   xanchor="right", yanchor="top")
    fig.update_layout(height=900, title=f"recording {d.name}", margin={"t": 60, "l": 60},
                      template="plotly_white", legend={"orientation": "h"})
    fig.update_xaxes(title_text="t [s]", row=5, col=1)
    return fig.to_json()
