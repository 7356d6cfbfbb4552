"""The runtime assembled (bench link, controller, recorder, loop) and its command interface.

:class:`Runtime` owns one loop; the loop runs in the calling (main) thread, everything else
(the command server, the recorder's writer) in other threads. Commands go through
:meth:`RigLoop.submit`, which executes them between two samples.

The command server (:mod:`hydraulic_ftc.rig.server`, FastAPI + uvicorn) is a small JSON API,
the one the operator panel (next issue) and scripts use:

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

from __future__ import annotations

import dataclasses
import signal
import threading
import time
from pathlib import Path

import numpy as np

from hydraulic_ftc.config import Bench, load_bench
from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.rig import columns as cl
from hydraulic_ftc.rig.controller import ControllerChoice, build
from hydraulic_ftc.rig.loop import RigLoop, UdpBackend
from hydraulic_ftc.rig.modes import MODE_NAMES, Mode
from hydraulic_ftc.rig.recorder import Policy, Recorder
from hydraulic_ftc.rig.settings import RigSettings

_MON_IDX = np.array(cl.MONITOR_INDEX)


class Runtime:
    """One runtime: a bench link, a controller choice, a recording folder."""

    def __init__(self, bench: Bench | str | Path | None, choice: ControllerChoice,
                 settings: RigSettings | None = None, record_dir: str | Path | None = None,
                 backend=None, clock=None, recorder_keep: bool = False,
                 record_idle: bool = True):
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
        writer = rs.writer if record_dir is not None and not recorder_keep else "thread"
        # what is written, how much, and the free space kept (issue 20): ``rig serve``
        # records the idle mode only when asked and a latched session 10 s after the latch
        policy = Policy(record_idle=record_idle, fault_s=None if record_idle else 10.0,
                        max_bytes=rs.max_mb * 1e6, min_free_bytes=rs.min_free_mb * 1e6)
        self.recorder = Recorder(record_dir, cap, rs.flush_s, rs.tdms, rs.parquet, self.meta,
                                 keep=recorder_keep, writer=writer, policy=policy)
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
            if self.loop.mode not in (Mode.IDLE.label, Mode.ARMED.label):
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
        out = {c: float(v) for c, v in zip(cl.MONITOR_COLUMNS, row, strict=True)}
        out["mode_name"] = MODE_NAMES[int(out["mode"])]
        out["latch"] = self.loop.reason_text(out["latch_reason"])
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
        sig = received[0] if received else None
        mode = self.loop.mode
        if sig is not None:
            stop = f"interrupted by {sig} in mode {mode}"
        elif mode == Mode.FAULT.label:
            stop = "latched: " + "; ".join(x["reason"] for x in self.loop.latches[:1])
        else:
            stop = f"stopped in mode {mode}"
        return {"signal": sig, "wall_s": time.monotonic() - t0, "mode_at_exit": mode,
                "stop_reason": stop, "recording": rec,
                "stats": dataclasses.asdict(self.loop.stats)}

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


UNDISTURBED_WINDOW_S = 0.5
UNDISTURBED_LATE_S = 3e-3


def undisturbed_mask(d: dict, window_s: float = UNDISTURBED_WINDOW_S,
                     late_s: float = UNDISTURBED_LATE_S) -> np.ndarray:
    """The trajectory samples the machine left alone: no bench-watchdog closure, bench stall
    (health bits 2, 4) or wake-up later than ``late_s`` in the preceding ``window_s``.

    On a shared machine the scheduler now and then stalls the runtime or the bench process
    for tens of milliseconds; the reference runs on, the valves hold (or the bench watchdog
    closes them) and the error grows with the stall, not with the law. Tracking is reported
    over the whole run and over these samples (``tracking.undisturbed``)."""
    m = (d["mode"] == Mode.RUNNING) & (d["traj_t"] >= 0.0)
    h = d["health"].astype(int)
    bad = ((h & 2) > 0) | ((h & 4) > 0) | (d["lateness"] > late_s)
    n = max(int(round(window_s * 1000)), 1)
    cs = np.cumsum(bad)
    prev = np.concatenate([np.zeros(min(n, len(cs))), cs[:-n]]) if len(cs) else cs
    return m & ((cs - prev) == 0)


def undisturbed_tracking(d: dict, window_s: float = UNDISTURBED_WINDOW_S,
                         late_s: float = UNDISTURBED_LATE_S) -> dict:
    """Position error (true ``x`` where recorded, else measured) over :func:`undisturbed_mask`
    and over the rest of the trajectory."""
    m = (d["mode"] == Mode.RUNNING) & (d["traj_t"] >= 0.0)
    ok = undisturbed_mask(d, window_s, late_s)
    x = d["x"] if np.all(np.isfinite(d["x"][m])) else d["x_meas"]
    e = (x - d["x_ref"]) * 1e3
    return {"rms_mm": float(np.sqrt(np.mean(e[ok] ** 2))) if ok.any() else None,
            "median_abs_mm": float(np.median(np.abs(e[ok]))) if ok.any() else None,
            "fraction_of_trajectory": float(ok.sum() / max(m.sum(), 1)),
            "rms_disturbed_mm": float(np.sqrt(np.mean(e[m & ~ok] ** 2))) if (m & ~ok).any()
            else None,
            "rule": f"no bench watchdog, bench stall or wake-up > {late_s * 1e3:g} ms in the "
                    f"preceding {window_s:g} s"}


def summary(record: dict, rt: Runtime, run_info: dict) -> dict:
    """summary.json: tracking errors as ``hftc simulate`` reports them, timing, drops, latches."""
    from hydraulic_ftc.analysis.metrics import tracking_summary

    d = record
    traj = d["traj_t"] >= 0.0
    moving = (d["mode"] == Mode.RUNNING) & traj
    out: dict = {"samples_run": int(rt.loop.stats.samples), "samples_recorded": int(len(d["seq"]))}
    seq = d["seq"]
    out["sequence_gaps"] = int(np.count_nonzero(np.diff(seq) != 1.0)) if len(seq) > 1 else 0
    rec_info = run_info.get("recording") or {}
    if rec_info.get("rows_not_recorded"):  # the policy left rows out: the ring's own count
        out["sequence_gaps"] = int(rec_info.get("seq_gaps") or 0)
    if np.count_nonzero(moving) > 1:
        have_truth = bool(np.all(np.isfinite(d["x"][moving])))
        m = {"t": d["traj_t"][moving], "x_ref": d["x_ref"][moving],
             "x": (d["x"] if have_truth else d["x_meas"])[moving],
             "x_meas": d["x_meas"][moving], "u_t": d["u_t"][moving], "u_l": d["u_l"][moving]}
        for c in ("p1", "p2", "p3", "p4"):
            m[c] = d[f"{c}_meas"][moving]
        tr = tracking_summary(m)
        # robust to the few periods a loaded machine stalls the loop (the bench watchdog
        # then closes the valves and the RMS grows with the stall's length, not the law)
        ae = 1e3 * np.abs(m["x"] - m["x_ref"])
        tr["median_abs_position_error_mm"] = float(np.median(ae))
        tr["p95_abs_position_error_mm"] = float(np.percentile(ae, 95))
        tr["position_is_true"] = have_truth
        tr["pressures_are_measured"] = True
        tr["trajectory_samples"] = int(np.count_nonzero(moving))
        tr["trajectory_completed_s"] = float(d["traj_t"][moving].max())
        tr["undisturbed"] = undisturbed_tracking(d)
        out["tracking"] = tr
    lat = d["lateness"] * 1e6
    comp = d["compute"] * 1e6
    q = (50, 99, 99.9)
    if len(seq) == 0:  # nothing recorded (rig serve, idle the whole session)
        lat = comp = np.zeros(1)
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
    # the truth after a signal: the loop was stopped from outside, the valves sent the safe
    # command; the mode it was in is kept (issue 20: this said "running" after SIGTERM)
    out["final_mode"] = "interrupted" if run_info.get("signal") else rt.loop.mode
    out["mode_at_exit"] = run_info.get("mode_at_exit", rt.loop.mode)
    out["stop_reason"] = run_info.get("stop_reason")
    out["realtime"] = rt.loop.realtime
    out["run"] = {k: v for k, v in run_info.items() if k != "recording"}
    out["recording"] = run_info.get("recording")
    out["controller"] = rt.controller.meta
    out["measurement_names"] = list(ix.MEAS_NAMES)
    return out
