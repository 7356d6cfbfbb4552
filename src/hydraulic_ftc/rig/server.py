"""The command server: FastAPI + uvicorn, the JSON API of :mod:`hydraulic_ftc.rig.commands`.

(No ``from __future__ import annotations`` here: FastAPI reads the annotations at run time.)
"""

import asyncio
import dataclasses
import ipaddress
import json
import threading
import time

from fastapi import Depends, FastAPI, HTTPException, WebSocket, WebSocketDisconnect
from fastapi.requests import HTTPConnection
from pydantic import BaseModel, ConfigDict

from hydraulic_ftc.errors import ConfigError, HftcError, TrajectoryError


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class Presets(BaseModel):
    model_config = ConfigDict(extra="forbid")
    scenario: str | None = None
    gains: str | None = None
    estimator: str | None = None
    ranges: str | None = None
    load_mode: str | None = None
    force_controller: str | None = None


class TrajectoryReq(BaseModel):
    model_config = ConfigDict(extra="forbid")
    trajectory: str
    duration_s: float | None = None


def make_app(rt, token=None):
    """FastAPI application of the command interface (see :mod:`hydraulic_ftc.rig.commands`)."""

    def auth(conn: HTTPConnection):  # HTTP: Bearer header; WebSocket: ?token=
        if token is None:
            return
        if (conn.headers.get("authorization", "") != f"Bearer {token}"
                and conn.query_params.get("token") != token):
            raise HTTPException(401, "missing or wrong token")

    app = FastAPI(title="hftc rig", version="1", dependencies=[Depends(auth)])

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
        return call(rt.select, **{k: v for k, v in req.model_dump().items() if v is not None})

    @app.post("/trajectory")
    def load_trajectory(req: TrajectoryReq):
        return call(rt.select, trajectory=req.trajectory, duration_s=req.duration_s)

    @app.websocket("/monitor")
    async def monitor(ws: WebSocket):
        if token is not None and ws.query_params.get("token") != token:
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
        if not _is_loopback(host) and not token:
            raise ConfigError(f"host: binding the command server to {host!r} needs a token "
                              "(--token or HFTC_RIG_TOKEN); nobody else may move the bench")
        import uvicorn

        cfg = uvicorn.Config(make_app(rt, token), host=host, port=port, log_level="warning",
                             lifespan="off")
        self.server = uvicorn.Server(cfg)
        self.server.install_signal_handlers = lambda: None  # the loop's thread owns signals
        self.thread = threading.Thread(target=self.server.run, name="hftc-server", daemon=True)

    def start(self):
        self.thread.start()
        for _ in range(200):
            if self.server.started:
                break
            time.sleep(0.025)
        return self

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=5)
