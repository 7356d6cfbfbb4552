"""``hftc rig serve``: the virtual bench (child process), the runtime and the operator panel.

One process runs the 1 kHz loop (main thread, :meth:`hydraulic_ftc.rig.commands.Runtime.run`)
and one uvicorn server (a thread) carrying the runtime's command API
(:func:`hydraulic_ftc.rig.server.make_app`) with the panel attached
(:func:`hydraulic_ftc.panel.api.attach`). With ``backend = "virtual"`` the virtual bench is
started as a child process on free UDP ports and stopped when the server exits (Ctrl-C,
SIGTERM). Each session records into its own folder ``RECORD_ROOT/YYYYmmdd-HHMMSS``
(``recording.tdms``, ``recording.parquet``, ``events.jsonl``, ``summary.json``), which the
panel lists with the earlier sessions.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import errno
import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from hydraulic_ftc.config.presets import DEFAULT_ESTIMATOR
from hydraulic_ftc.errors import ConfigError, HftcError

SUMMARY_COLUMNS = ("seq", "traj_t", "mode", "x", "x_ref", "x_meas", "u_t", "u_l", "p1_meas",
                   "p2_meas", "p3_meas", "p4_meas", "lateness", "compute", "finished_late",
                   "new_meas", "meas_seq", "bench_stalls", "health")


@dataclasses.dataclass
class ServeOptions:
    host: str = "127.0.0.1"
    port: int = 8765
    token: str | None = None
    backend: str = "virtual"  # virtual (child process) | udp (a bench already listening)
    bench: Path | None = None  # the controller's bench file
    plant_bench: Path | None = None  # the virtual bench's own bench file (default: bench)
    settings: Path | None = None
    record_root: Path = Path("results/rig_serve")
    scenario: str = "nominal"
    trajectory: str | None = None
    duration_s: float | None = None
    gains: str = "robust"  # the campaign default (issue 10 item 2)
    estimator: str = DEFAULT_ESTIMATOR
    ranges: str = "table_9_1"
    load_mode: str | None = None
    force_controller: str = "thesis"
    noise: bool = True
    seed: int | None = None
    bench_host: str | None = None
    bench_port: int | None = None  # None: a free port (virtual) / the settings' (udp)
    listen_port: int | None = None
    lease_s: float = 10.0
    record_idle: bool = False  # record while idle too (default: armed / running / stopping)
    max_record_mb: float | None = None  # None: the settings' recording.max_mb


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
    finally:
        s.close()


def _settings(opt: ServeOptions):
    from hydraulic_ftc.rig.settings import RigSettings, load_settings

    st = load_settings(opt.settings)
    d = st.model_dump()
    link = d["link"]
    if opt.backend == "virtual":
        link["bench_host"] = "127.0.0.1"
        link["bench_port"] = opt.bench_port or free_udp_port()
        link["listen_port"] = opt.listen_port or free_udp_port()
        # the child compiles the plant on a cold numba cache before it sends
        link["first_measurement_timeout_s"] = max(link["first_measurement_timeout_s"], 120.0)
    else:
        for k, v in (("bench_host", opt.bench_host), ("bench_port", opt.bench_port),
                     ("listen_port", opt.listen_port)):
            if v is not None:
                link[k] = v
    if not opt.noise:  # a noise-free plant can hold a value exactly: no frozen-sensor check
        d["limits"]["frozen_samples"] = 0
    if opt.max_record_mb is not None:
        d["recording"]["max_mb"] = float(opt.max_record_mb)
    from hydraulic_ftc.config.loader import validate_dict

    return validate_dict(RigSettings, d, source="settings")


def _spawn_bench(opt: ServeOptions, st, seed: int, log_path: Path) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "hydraulic_ftc.panel.bench_child",
           "--port", str(st.link.bench_port), "--peer-port", str(st.link.listen_port),
           "--seed", str(seed)]
    if not opt.noise:
        cmd.append("--no-noise")
    if st.timing.fifo_priority is not None:  # just below the runtime loop's, as `hftc rig run`
        cmd += ["--fifo-priority", str(max(1, st.timing.fifo_priority - 1))]
    b = opt.plant_bench or opt.bench
    if b is not None:
        cmd += ["--bench", str(b)]
    from hydraulic_ftc.rig.bench_process import spawn

    return spawn(cmd, log_path)  # with --parent: it dies with this process (PDEATHSIG)


def _stop_bench(proc: subprocess.Popen | None, addr) -> None:
    from hydraulic_ftc.rig.bench_process import stop_bench

    stop_bench(proc, addr)


def _wait_bench(proc: subprocess.Popen, addr, log_path: Path, timeout_s: float = 120.0):
    from hydraulic_ftc.rig.bench_process import wait_bench

    return wait_bench(proc, addr, timeout_s, log_path)


class _Server:
    """uvicorn in a thread (no signal handlers: the loop's thread owns them)."""

    def __init__(self, app, host: str, port: int):
        import uvicorn

        cfg = uvicorn.Config(app, host=host, port=port, log_level="warning", lifespan="off")
        self.server = uvicorn.Server(cfg)
        self.server.install_signal_handlers = lambda: None
        self.thread = threading.Thread(target=self.server.run, name="hftc-panel", daemon=True)
        self.host = host

    def start(self, timeout_s: float = 20.0) -> int:
        self.thread.start()
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and not self.server.started:
            if not self.thread.is_alive():
                break
            time.sleep(0.02)
        if not self.server.started:
            raise ConfigError(f"port: the web server could not listen on {self.host} "
                              "(port in use?)")
        return self.server.servers[0].sockets[0].getsockname()[1]

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=5)


SERVER_FILE = "server.json"


def _write_server_file(session: Path, url: str, token: str) -> None:
    """``SESSION/server.json`` (mode 0600, removed at exit): the panel's address and the
    session's token, for scripts of the same user (``jq -r .token .../server.json``)."""
    path = session / SERVER_FILE
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        json.dump({"url": url, "token": token, "pid": os.getpid()}, fh)


def check_options(opt: ServeOptions) -> None:
    """Bad options -> ConfigError naming the option, before anything starts (issue 20)."""
    from hydraulic_ftc.rig.options import check_number, check_port, check_seed

    check_port(opt.port, "--port", allow_zero=True)
    check_port(opt.bench_port, "--bench-port")
    check_port(opt.listen_port, "--listen-port")
    check_seed(opt.seed)
    check_number(opt.duration_s, "--duration", strict=True)
    check_number(opt.max_record_mb, "--max-record-mb", strict=True)
    root = Path(opt.record_root)
    if root.exists() and not root.is_dir():
        raise ConfigError(f"--record-root: {root} is a file, not a folder")
    probe = root
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ConfigError(f"--record-root: cannot create or write {root} ({probe} is not "
                          "writable)")
    if opt.port:  # 0: any free port
        fam = socket.AF_INET6 if ":" in opt.host else socket.AF_INET
        s = socket.socket(fam, socket.SOCK_STREAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as uvicorn does
            s.bind((opt.host, opt.port))
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                raise ConfigError(f"--port: {opt.host}:{opt.port} is in use by another "
                                  "program (choose another --port, or 0 for a free one)"
                                  ) from None
            raise ConfigError(f"--host/--port: cannot listen on {opt.host}:{opt.port}: "
                              f"{e.strerror or e}") from None
        finally:
            s.close()


def session_name() -> str:
    return _dt.datetime.now().strftime("%Y%m%d-%H%M%S")


def serve(opt: ServeOptions, out=print) -> dict:
    """Run until SIGINT/SIGTERM; returns the session's summary (also in summary.json)."""
    from hydraulic_ftc.config import load_bench
    from hydraulic_ftc.config.scenario import load_scenario
    from hydraulic_ftc.panel.api import PanelContext, append_events_to_tdms, attach
    from hydraulic_ftc.rig.commands import Runtime
    from hydraulic_ftc.rig.controller import ControllerChoice
    from hydraulic_ftc.rig.server import _is_loopback, make_app, panel_url, session_token

    env_token = os.environ.get("HFTC_RIG_TOKEN") or None
    token = session_token(opt.token, env_token)  # localhost too: a secret for each session
    if not _is_loopback(opt.host) and opt.token is None and env_token is None:
        raise ConfigError(f"host: serving on {opt.host!r} needs a token (--token or "
                          "HFTC_RIG_TOKEN); nobody else may move the bench")
    if opt.backend not in ("virtual", "udp"):
        raise ConfigError("backend: one of virtual, udp")
    check_options(opt)
    st = _settings(opt)
    bench = load_bench(opt.bench)
    sc = load_scenario(opt.scenario)
    root = Path(opt.record_root)
    session = root / session_name()
    while session.exists():
        time.sleep(1.0)
        session = root / session_name()
    try:
        session.mkdir(parents=True)
    except OSError as e:
        raise ConfigError(f"--record-root: cannot create {session}: {e.strerror or e}") from None
    addr = (st.link.bench_host, st.link.bench_port)
    proc = None
    srv = None
    stop_poll = threading.Event()
    rt = None
    ctx = None
    run_info: dict = {}
    try:
        if opt.backend == "virtual":
            proc = _spawn_bench(opt, st, sc.seed if opt.seed is None else opt.seed,
                                session / "virtual_bench.log")
        out("building the controller (the first run compiles) ...")
        choice = ControllerChoice(scenario=opt.scenario, trajectory=opt.trajectory,
                                  duration_s=opt.duration_s, gains=opt.gains,
                                  estimator=opt.estimator, ranges=opt.ranges,
                                  load_mode=opt.load_mode,
                                  force_controller=opt.force_controller)
        # records armed / running / stopping (and 10 s of a latch), idle only when asked;
        # capped by recording.max_mb, stopped before the disk is full (issue 20)
        rt = Runtime(bench, choice, st, record_dir=session, record_idle=opt.record_idle)
        plant = load_bench(opt.plant_bench or opt.bench) if opt.backend == "virtual" else None
        ctx = PanelContext(rt=rt, record_root=root, session_dir=session, token=token,
                           bench_addr=addr if opt.backend == "virtual" else None,
                           plant_bench=plant)
        ctx.lease.lease_s = opt.lease_s
        ctx.info = {"backend": opt.backend, "bench": bench.name,
                    "plant_bench": plant.name if plant is not None else None,
                    "bench_address": f"udp://{addr[0]}:{addr[1]}",
                    "session": session.name, "token_required": token is not None}
        if opt.backend == "virtual":
            ctx.bench_status = dict(_wait_bench(proc, addr, session / "virtual_bench.log"),
                                    reachable=True)
            from hydraulic_ftc.rig.bench_process import publish

            publish(proc, addr, "hftc rig serve")  # for `hftc rig bench-control`
            _scenario_playback(rt, ctx)
            threading.Thread(target=ctx.poll_bench, args=(stop_poll,), daemon=True,
                             name="hftc-bench-poll").start()
        app = attach(make_app(rt, token, opt.host), ctx)
        srv = _Server(app, opt.host, opt.port)
        port = srv.start()
        url = panel_url(opt.host, port, token)
        _write_server_file(session, url, token)
        out(f"panel: {url}   (recording in {session}; Ctrl-C stops)")
        run_info = rt.run()
    finally:
        stop_poll.set()
        (session / SERVER_FILE).unlink(missing_ok=True)
        if srv is not None:
            srv.stop()
        if rt is not None:
            rt.close()
        _stop_bench(proc, addr)
    doc = {"run": {k: v for k, v in run_info.items() if k != "recording"},
           "recording": run_info.get("recording")}
    try:
        append_events_to_tdms(session / "recording.tdms", ctx.events.events)
        doc = _summary(rt, session, run_info)
    except Exception as e:  # noqa: BLE001 - the recording itself is complete; say so
        doc["summary_error"] = f"{type(e).__name__}: {e}"
    doc["events"] = len(ctx.events.events)
    (session / "summary.json").write_text(json.dumps(doc, indent=2, default=str))
    out(f"wrote {session}")
    return doc


def _summary(rt, session: Path, run_info: dict) -> dict:
    from hydraulic_ftc.rig.commands import summary
    from hydraulic_ftc.rig.recorder import read_parquet

    rec = read_parquet(session / "recording.parquet", list(SUMMARY_COLUMNS))
    return summary(rec, rt, run_info)


def _scenario_playback(rt, ctx) -> None:
    """On start: the virtual bench plays the selected scenario's plant-side signals (leak,
    air, supply) after the approach, as ``hftc rig run`` does; the panel's own fault
    settings stay on top of it."""

    def on_start(delay_s):
        req = {"op": "play", "scenario": rt.choice.scenario, "delay_s": delay_s,
               "duration_s": rt.choice.duration_s, "load_mode": rt.choice.load_mode}

        def send():
            try:
                ctx.bench_control(req, timeout_s=2.0)
                ctx.events.add("scenario_playback", scenario=rt.choice.scenario,
                               delay_s=delay_s)
            except HftcError as e:
                ctx.events.add("scenario_playback_failed", error=str(e))

        threading.Thread(target=send, daemon=True).start()

    rt.loop.on_start = on_start
