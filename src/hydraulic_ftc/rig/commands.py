"""The runtime assembled (bench link, controller, recorder, loop) and its command interface.

:class:`Runtime` owns one loop; the loop runs in the calling (main) thread, everything else
(the command server, the recorder's writer) in other threads. Commands go through
:meth:`RigLoop.submit`, which executes them between two samples.

The command server (:func:`make_app`, FastAPI + uvicorn) is a small JSON API, the one the
operator panel (next issue) and scripts use:

==========================  ==============================================================
``GET  /status``            mode, latch reason, sample, measurements, volts, recording
``POST /command/{name}``    ``arm``, ``start``, ``stop``, ``estop``, ``reset``
``GET  /presets``           names of scenarios, gains, estimator and range presets
``POST /presets``           ``{"scenario": .., "gains": .., "estimator": .., "ranges": ..,
                            "load_mode": .., "force_controller": ..}`` (idle / armed only)
``POST /trajectory``        ``{"trajectory": "sine" | "file.csv", "duration_s": 20}``
``WS   /monitor``           100 Hz JSON frames of the newest sample (see docs/rig.md)
==========================  ==============================================================

Errors are ``{"detail": message}`` with status 409 (not allowed in this mode) or 422 (invalid
value, naming the field). On 127.0.0.1 no token is needed; bound to any other interface the
server refuses to start without a token, and every request must carry
``Authorization: Bearer TOKEN`` (WebSocket: ``?token=TOKEN``).
"""

# (no `from __future__ import annotations`: FastAPI resolves the annotations of the routes
# defined inside make_app (Request, Presets, ...) at run time; issue 11)

import dataclasses
import ipaddress
import json
import signal
import threading
import time
from pathlib import Path

import numpy as np

from hydraulic_ftc.config import Bench, load_bench
from hydraulic_ftc.errors import ConfigError, HftcError
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.rig import checks as ck
from hydraulic_ftc.rig import columns as cl
from hydraulic_ftc.rig.controller import ControllerChoice, build
from hydraulic_ftc.rig.loop import RigLoop, UdpBackend
from hydraulic_ftc.rig.recorder import Recorder
from hydraulic_ftc.rig.settings import RigSettings

MONITOR_COLUMNS = ("seq", "t", "mode", "latch_reason", "traj_t", "x_meas", "v_meas", "p1_meas",
                   "p2_meas", "p3_meas", "p4_meas", "ps_meas", "x_ref", "u_t_v", "u_l_v",
                   "theta1_hat", "theta2_hat", "theta3_hat", "lateness", "compute", "health")
_MON_IDX = np.array([cl.COL[c] for c in MONITOR_COLUMNS])


class Runtime:
    """One runtime: a bench link, a controller choice, a recording folder."""

    def __init__(self, bench: Bench | str | Path | None, choice: ControllerChoice,
                 settings: RigSettings | None = None, record_dir: str | Path | None = None,
                 backend=None, clock=None, recorder_keep: bool = False):
        self.bench = bench if isinstance(bench, Bench) else load_bench(bench)
        self.settings = settings or RigSettings()
        self.choice = choice
        self.controller = build(self.bench, choice)
        self.backend = backend if backend is not None else UdpBackend(self.settings)
        dt = 1.0 / self.bench.sensors.sample_rate_hz
        cap = int(round(self.settings.recording.ring_seconds / dt))
        rs = self.settings.recording
        self.meta = {"bench": self.bench.name, "sample_period_s": dt,
                     "controller": self.controller.meta, "settings": self.settings.model_dump()}
        self.recorder = Recorder(record_dir, cap, rs.flush_s, rs.tdms, rs.parquet, self.meta,
                                 keep=recorder_keep)
        self.loop = RigLoop(self.bench, self.settings, self.backend, self.controller,
                            self.recorder, clock=clock)
        self.lock = threading.Lock()

    # ---- operator actions (any thread) ----
    def command(self, name: str) -> dict:
        if name not in ("arm", "start", "stop", "estop", "reset"):
            raise ConfigError(f"command {name!r}: one of arm, start, stop, estop, reset")
        if name == "start":
            ref, csched, n0 = self.loop.start_reference()
            return self.loop.submit("start", ref=ref, csched=csched, itraj0=n0)
        return self.loop.submit(name)

    def select(self, **changes) -> dict:
        """New presets / trajectory: validated by building the controller (idle / armed)."""
        with self.lock:
            if self.loop.mode not in ("idle", "armed"):
                raise ConfigError(f"not allowed in mode {self.loop.mode} (needs idle or armed)")
            unknown = set(changes) - {f.name for f in dataclasses.fields(ControllerChoice)}
            if unknown:
                raise ConfigError(f"unknown field(s) {sorted(unknown)}")
            choice = dataclasses.replace(self.choice, **changes)
            ctrl = build(self.bench, choice)
            self.loop.submit("load", controller=ctrl)
            self.choice, self.controller = choice, ctrl
            return {"choice": dataclasses.asdict(choice), "mode": self.loop.mode}

    def status(self) -> dict:
        s = self.loop.status()
        s["choice"] = dataclasses.asdict(self.choice)
        s["rows_recorded"] = int(self.recorder.tail[0])
        s["realtime"] = self.loop.realtime
        return s

    def monitor_frame(self) -> dict:
        h = int(self.recorder.head[0])
        if h == 0:
            return {}
        row = self.recorder.ring[(h - 1) % self.recorder.ring.shape[0], _MON_IDX]
        out = {c: float(v) for c, v in zip(MONITOR_COLUMNS, row, strict=True)}
        out["mode_name"] = ("idle", "armed", "running", "stopping", "fault")[int(out["mode"])]
        out["latch"] = ck.REASONS.get(int(out["latch_reason"]), "?")
        return out

    # ---- running ----
    def run(self, until=None, max_samples=None, handle_signals: bool = True) -> dict:
        """Run the loop (this thread) until ``until(loop)``, a signal or ``stop_loop``."""
        received = []

        def _sig(signum, frame):
            received.append(signal.Signals(signum).name)
            self.loop.stop_loop()

        old = {}
        if handle_signals and threading.current_thread() is threading.main_thread():
            old = {s: signal.signal(s, _sig) for s in (signal.SIGINT, signal.SIGTERM)}
        self.recorder.start()
        t0 = time.monotonic()
        try:
            self.loop.run(max_samples=max_samples, until=until)
        finally:
            self._shutdown_outputs()
            rec = self.recorder.close()
            for s, h in old.items():
                signal.signal(s, h)
        return {"signal": received[0] if received else None, "wall_s": time.monotonic() - t0,
                "recording": rec, "stats": dataclasses.asdict(self.loop.stats)}

    def _shutdown_outputs(self) -> None:
        """Leaving the loop: the safe command, a few times (the bench watchdog backs it up)."""
        v = np.array(self.settings.start_stop.safe_command_v, dtype=float)
        for _ in range(3):
            try:
                self.backend.write(v, 0, self.loop.k + 1, 0)
            except OSError:
                pass

    def close(self) -> None:
        self.backend.close()


# ---- the command server ------------------------------------------------------------------


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def make_app(rt: Runtime, token: str | None = None):
    """FastAPI application of the command interface (see the module docstring)."""
    import asyncio

    from fastapi import Depends, FastAPI, HTTPException, Request, WebSocket, WebSocketDisconnect
    from pydantic import BaseModel, ConfigDict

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

    def auth(request: Request) -> None:
        if token is None:
            return
        if request.headers.get("authorization", "") != f"Bearer {token}":
            raise HTTPException(401, "missing or wrong token")

    app = FastAPI(title="hftc rig", version="1", dependencies=[Depends(auth)])

    def call(fn, *a, **kw):
        try:
            return fn(*a, **kw)
        except ConfigError as e:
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

    def __init__(self, rt: Runtime, host: str = "127.0.0.1", port: int = 8765,
                 token: str | None = None):
        if not _is_loopback(host) and not token:
            raise ConfigError(f"host: binding the command server to {host!r} needs a token "
                              "(--token or HFTC_RIG_TOKEN); nobody else may move the bench")
        import uvicorn

        cfg = uvicorn.Config(make_app(rt, token), host=host, port=port, log_level="warning",
                             lifespan="off")
        self.server = uvicorn.Server(cfg)
        self.server.install_signal_handlers = lambda: None  # the loop's thread owns signals
        self.thread = threading.Thread(target=self.server.run, name="hftc-server", daemon=True)

    def start(self) -> "CommandServer":
        self.thread.start()
        for _ in range(200):
            if self.server.started:
                break
            time.sleep(0.025)
        return self

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=5)


def summary(record: dict, rt: Runtime, run_info: dict) -> dict:
    """summary.json: tracking errors as ``hftc simulate`` reports them, timing, drops, latches."""
    from hydraulic_ftc.analysis.metrics import tracking_summary

    d = record
    traj = d["traj_t"] >= 0.0
    moving = (d["mode"] == 2) & traj
    out: dict = {"samples_run": int(rt.loop.stats.samples), "samples_recorded": int(len(d["seq"]))}
    seq = d["seq"]
    out["sequence_gaps"] = int(np.count_nonzero(np.diff(seq) != 1.0)) if len(seq) > 1 else 0
    if np.count_nonzero(moving) > 1:
        have_truth = bool(np.all(np.isfinite(d["x"][moving])))
        m = {"t": d["traj_t"][moving], "x_ref": d["x_ref"][moving],
             "x": (d["x"] if have_truth else d["x_meas"])[moving],
             "x_meas": d["x_meas"][moving], "u_t": d["u_t"][moving], "u_l": d["u_l"][moving]}
        for i, c in enumerate(("p1", "p2", "p3", "p4")):
            m[c] = d[f"{c}_meas"][moving]
        tr = tracking_summary(m)
        tr["position_is_true"] = have_truth
        tr["pressures_are_measured"] = True
        tr["trajectory_samples"] = int(np.count_nonzero(moving))
        tr["trajectory_completed_s"] = float(d["traj_t"][moving].max())
        out["tracking"] = tr
    lat = d["lateness"] * 1e6
    comp = d["compute"] * 1e6
    q = (50, 99, 99.9)
    out["timing_us"] = {
        "lateness": {f"p{p:g}": float(np.percentile(lat, p)) for p in q} | {
            "max": float(lat.max())},
        "compute": {f"p{p:g}": float(np.percentile(comp, p)) for p in q} | {
            "max": float(comp.max())},
        "finished_late": int(d["finished_late"].sum()),
        "finished_late_per_minute": float(d["finished_late"].sum()
                                          / max(len(seq) * rt.loop.dt / 60.0, 1e-9)),
    }
    new = d["new_meas"]
    out["link"] = {"samples_without_new_measurement": int(np.count_nonzero(new == 0)),
                   "bench_seq_gaps": int(np.count_nonzero(np.diff(d["meas_seq"][new > 0]) > 1)),
                   "bench_stalls": int(d["bench_stalls"].max()) if len(seq) else 0,
                   "bench_watchdog_samples": int(np.count_nonzero(d["health"].astype(int) & 2))}
    out["latches"] = rt.loop.latches
    out["final_mode"] = rt.loop.mode
    out["realtime"] = rt.loop.realtime
    out["run"] = {k: v for k, v in run_info.items() if k != "recording"}
    out["recording"] = run_info.get("recording")
    out["controller"] = rt.controller.meta
    out["measurement_names"] = list(ix.MEAS_NAMES)
    return out
