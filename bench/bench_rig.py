"""Benchmark of the real-time runtime (issue 9): step time, loop timing, lossless recording,
tracking on the virtual bench against the simulator, watchdog reaction.

Run: ``.venv/bin/python bench/bench_rig.py [--duration 600] [--leakage]``.
Writes the ``rig`` entry of ``bench/results.json`` (other entries are kept) and the runs into
``bench/rig/`` (recordings are large: ~1 MB per second of run in each format; not committed).

Measured:

1. the controller step (IARC + estimator + force controller + supervisor: the controller
   API's ``dispatch.control_step``, warmed up before timing) and the whole compiled loop
   step ``rig_step`` (channel map, runtime checks, controller + supervisor, recording row):
   per call from Python with ``perf_counter_ns`` over a 20 s sine replay (includes numba's
   dispatch, given separately);
2. ``hftc rig run --backend virtual`` (the nominal scenario, sine, ``--duration`` s): lateness
   (wake-up - deadline) p50/p99/p99.9/max, compute time, finished-late samples and misses
   (> 1 period late) per minute, bench stalls; and in the same minutes a bare
   sleep-then-spin loop in its own process with the same scheduler (the machine's floor);
3. samples run / recorded / sequence gaps of that run;
4. its RMS position error against ``hftc simulate`` (same scenario, seed, duration);
5. with ``--leakage``: the same for the leakage scenario (50 s);
6. the bench watchdog: periods from the last command to the first measurement reporting the
   valves closed (the runtime "killed");
7. with ``--compare-writers S``: only the recorder's writer process against a writer thread
   (``[recording] writer``), S seconds of the nominal run each, each beside its own floor
   loop; written into the ``rig`` entry as ``writer_comparison`` (the rest is kept).

The tracking figure on the virtual bench is given twice: over the whole run, and over the
samples "undisturbed" by the machine, i.e. with no bench-watchdog closure, bench stall or
wake-up later than 3 ms in the preceding 0.5 s (on this shared VM the scheduler stalls
the processes now and then; the bench watchdog then closes the valves as it must, and the
RMS grows with the stall, not with the controller).

The runs use latch thresholds wider than the defaults (late / lost / command-limit counts), so
a stall of this shared VM does not end a 10-minute measurement; what the defaults would have
done is visible in the recorded timing.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_simulator import machine, merge_results  # noqa: E402

SETTINGS = """
[limits]
command_limit_samples = 1000
late_window_max = 1000
late_trip_ms = 1000.0
lost_periods_max = 1000
"""


def pct(a, qs=(50, 99, 99.9)) -> dict:
    a = np.asarray(a, dtype=float)
    out = {f"p{q:g}": float(np.percentile(a, q)) for q in qs}
    out["max"] = float(a.max())
    return out


def floor_loop(seconds: float, out: str, fifo: int | None, spin_us: float) -> None:
    """The bare sleep-then-spin loop at 1 kHz (no work): its lateness is the machine's floor."""
    import gc

    from hydraulic_ftc.rig.rt import monotonic_ns, request_realtime, sleep_until

    rep = request_realtime(None, fifo)
    n = int(seconds * 1000)
    late = np.zeros(n, dtype=np.int64)
    period = 1_000_000
    spin = int(spin_us * 1e3)
    gc.disable()
    t0 = monotonic_ns() + period
    for k in range(n):
        d = t0 + k * period
        late[k] = sleep_until(d, spin) - d
    gc.enable()
    us = late * 1e-3
    Path(out).write_text(json.dumps({
        "realtime": rep, "samples": n, "lateness_us": pct(us),
        "late_over_1_period_per_minute": float(np.count_nonzero(late > period) / (n / 6e4))}))


def step_timing(seconds: float = 20.0) -> dict:
    from hydraulic_ftc.config import load_bench
    from hydraulic_ftc.physics import indices as ix
    from hydraulic_ftc.rig import columns as cl
    from hydraulic_ftc.rig.controller import ControllerChoice, build, step
    from hydraulic_ftc.rig.loop import FreeClock, RigLoop, SyncBackend, rig_step
    from hydraulic_ftc.rig.recorder import Recorder
    from hydraulic_ftc.rig.settings import RigSettings
    from hydraulic_ftc.rig.virtual_bench import VirtualPlant

    b = load_bench()
    ctrl = build(b, ControllerChoice(scenario="nominal", duration_s=seconds))
    st = RigSettings.model_validate({"timing": {"fifo_priority": None}})
    rec = Recorder(None, capacity=int(seconds * 1000) + 10000, keep=True).start()
    loop = RigLoop(b, st, SyncBackend(VirtualPlant(b, seed=1)), ctrl, rec, clock=FreeClock())
    loop.run(max_samples=5)
    loop.submit("arm")
    loop.submit("start")
    loop.run(until=lambda lp: lp.mode in ("armed", "fault"))
    rec.close()
    d = rec.data()
    run = np.flatnonzero(d["mode"] == 2)
    y = np.ascontiguousarray(np.column_stack([d[n] for n in ix.MEAS_NAMES])[run])
    r = np.ascontiguousarray(np.column_stack([d[n] for n in ix.REF_NAMES])[run])
    cs_rows = np.ascontiguousarray(np.column_stack([d["m_emu"], d["b_emu"], d["fc_emu"]])[run])
    from hydraulic_ftc.control import supervisor as sv

    cs = ctrl.fresh_state()
    cw = ctrl.fresh_scratch()
    ss = sv.make_state(loop.sp)
    u = np.zeros(2)
    u_app = np.zeros(2)
    diag = np.zeros(ctrl.n_diag)
    up = np.zeros(2)
    t_step = np.zeros(len(run), dtype=np.int64)
    pc = time.perf_counter_ns
    for k in range(min(3, len(run))):  # warm up (eagerly compiled; touch code and data)
        step(ctrl.ctrl_id, ctrl.cp, loop.sp, cs.copy(), cw, sv.make_state(loop.sp), y[k],
             r[k], up, cs_rows[k], ctrl.dt, u, u_app, diag)
    for k in range(len(run)):
        yk, rk, ck = y[k], r[k], cs_rows[k]
        t = pc()
        step(ctrl.ctrl_id, ctrl.cp, loop.sp, cs, cw, ss, yk, rk, up, ck, ctrl.dt, u, u_app,
             diag)
        t_step[k] = pc() - t
    # the whole loop step on the same data (a RUNNING loop state, replayed)
    ring = np.zeros((2, cl.N_COLS))
    raw = np.zeros(ix.N_MEAS)
    rp = loop.rp
    ri = loop.ri.copy()
    ri[:] = 0
    ri[0] = 2  # RUNNING
    ri[3] = len(run)
    ref = r
    t_rig = np.zeros(len(run), dtype=np.int64)
    args = [loop.aux.copy(), loop.minfo.copy(), loop.mf.copy(), rp, ri, loop.rf.copy(),
            loop.late_ring.copy(), ctrl.ctrl_id, ctrl.cp, loop.sp, loop.sp_armed,
            ctrl.fresh_state(), ctrl.fresh_scratch(), sv.make_state(loop.sp), ref, cs_rows, up,
            ctrl.dt, np.zeros(8), u, u_app, diag, np.zeros(2), ring]
    gain, off = rp[16:24], rp[24:32]
    raws = (y - off) / gain
    for k in range(len(run)):
        raw[:] = raws[k]
        t = pc()
        rig_step(k, 0, 0, 0, 1, raw, *args, k & 1)
        t_rig[k] = pc() - t
    from numba import njit

    @njit
    def nothing(a):
        return a[0]

    a = np.zeros(1)
    nothing(a)
    t_none = np.zeros(20000, dtype=np.int64)
    for k in range(20000):
        t = pc()
        nothing(a)
        t_none[k] = pc() - t
    return {"samples": int(len(run)),
            "controller_step_us": pct(t_step * 1e-3),
            "rig_step_us": pct(t_rig * 1e-3),
            "numba_dispatch_of_an_empty_function_us": pct(t_none * 1e-3),
            "how": "perf_counter_ns around each call from Python, 20 s sine replay, one core"}


def rig_run(scenario: str, duration: float, out: Path, floor: bool, writer: str = "process",
            simulate: bool = True) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    st = out / "settings.toml"
    st.write_text(SETTINGS + f'\n[recording]\nwriter = "{writer}"\n')
    env = dict(os.environ)
    env["PYTHONPATH"] = str(HERE.parent / "src") + os.pathsep + env.get("PYTHONPATH", "")
    fl = None
    if floor:
        fl_out = out / "floor.json"
        fl = subprocess.Popen([sys.executable, __file__, "--floor", str(duration + 25),
                               "--floor-out", str(fl_out)], env=env)
    cmd = [sys.executable, "-c", "from hydraulic_ftc.cli import app; app()", "rig", "run",
           "--scenario", scenario, "--duration", str(duration), "--record", str(out / "run"),
           "--settings", str(st)]
    t0 = time.time()
    p = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.time() - t0
    summ = json.loads((out / "run" / "summary.json").read_text())
    res = {"exit_code": p.returncode, "wall_s": wall, "summary": {
        k: summ[k] for k in ("samples_run", "samples_recorded", "sequence_gaps", "timing_us",
                             "link", "latches", "final_mode", "realtime", "tracking")
        if k in summ}}
    from hydraulic_ftc.rig.recorder import read_parquet

    d = read_parquet(out / "run" / "recording.parquet",
                     ["lateness", "seq", "mode", "traj_t", "x", "x_meas", "x_ref", "health"])
    n = len(d["seq"])
    res["writer"] = writer
    res["misses_over_1_period_per_minute"] = float(
        np.count_nonzero(d["lateness"] > 1e-3) / (n / 6e4))
    log = (out / "run" / "virtual_bench.log").read_text().strip().splitlines()
    res["virtual_bench"] = {"start": log[0] if log else None,
                            "end": json.loads(log[-1]) if log and log[-1].startswith("{") else None}
    if fl is not None:
        fl.wait()
        res["floor_sleep_then_spin"] = json.loads((out / "floor.json").read_text())
        fp99 = res["floor_sleep_then_spin"]["lateness_us"]["p99"]
        res["lateness_p99_over_floor_p99"] = summ["timing_us"]["lateness"]["p99"] / fp99
    from hydraulic_ftc.rig.commands import undisturbed_tracking

    und = undisturbed_tracking(d)
    if not simulate:
        return res
    import hydraulic_ftc as hf
    from hydraulic_ftc.analysis.campaign import CampaignOptions, iarc_options

    sim = hf.simulate(controller="iarc", scenario=scenario, duration=duration,
                      iarc=iarc_options(CampaignOptions())).summary()
    rr = summ.get("tracking", {}).get("rms_position_error_mm", float("nan"))
    sr = sim["rms_position_error_mm"]
    res["tracking_rms_mm"] = {"virtual_bench": rr, "simulator": sr, "ratio": rr / sr,
                              "virtual_bench_undisturbed": und,
                              "undisturbed_ratio": None if und["rms_mm"] is None
                              else und["rms_mm"] / sr}
    res["tracking_max_mm"] = {"virtual_bench": summ.get("tracking", {}).get(
        "max_position_error_mm"), "simulator": sim["max_position_error_mm"]}
    return res


def watchdog_reaction(trials: int = 20) -> dict:
    import socket
    import threading

    from hydraulic_ftc.cli_rig import free_udp_port
    from hydraulic_ftc.rig import protocol as pr
    from hydraulic_ftc.rig.virtual_bench import control, serve

    bport, rport = free_udp_port(), free_udp_port()
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", rport))
    rx.settimeout(2.0)
    box = {}
    th = threading.Thread(target=lambda: serve(None, "127.0.0.1", bport, ("127.0.0.1", rport),
                                               noise=False, fifo_priority=None,
                                               ready=lambda s: box.setdefault("s", s)),
                          daemon=True)
    th.start()
    while "s" not in box:
        time.sleep(0.05)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    periods = []
    seq = 0
    for _ in range(trials):
        for _ in range(50):
            seq += 1
            tx.sendto(pr.pack(pr.KIND_CMD, seq, 0, flags=pr.FLAG_ENABLE, volts=[0.5, 0.0]),
                      ("127.0.0.1", bport))
            time.sleep(0.001)
        applied_at = None
        while True:
            try:
                m = pr.unpack(rx.recv(256))
            except TimeoutError:
                break
            f = m.fields
            if f["echo_seq"] == seq and applied_at is None and not f["status"] & pr.ST_WATCHDOG:
                applied_at = m.seq  # last period that applied the last command
            if applied_at is not None and f["status"] & pr.ST_WATCHDOG:
                periods.append(m.seq - applied_at - 1)
                break
    control({"op": "shutdown"}, ("127.0.0.1", bport))
    th.join(timeout=10)
    return {"trials": trials, "completed": len(periods),
            "silent_periods_before_valves_closed": {
                "min": int(min(periods)), "max": int(max(periods))} if periods else None,
            "watchdog_periods_setting": 3,
            "note": "bench periods without a command between the first period that applied "
                    "the last command and the first measurement with the watchdog bit (valves "
                    "at 0 V); more than 3 = the bench itself stalled"}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--leakage", action="store_true")
    ap.add_argument("--compare-writers", type=float, default=None, metavar="S")
    ap.add_argument("--floor", type=float, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--floor-out", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.floor is not None:
        floor_loop(a.floor, a.floor_out, 50, 150.0)
        return
    t0 = time.time()
    if a.compare_writers is not None:
        cmp = {"date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
               "machine": machine(), "duration_s": a.compare_writers}
        for w in ("thread", "process"):
            print(f"writer {w}: rig run nominal {a.compare_writers} s ...", flush=True)
            r = rig_run("nominal", a.compare_writers, HERE / "rig" / f"writer_{w}", floor=True,
                        writer=w, simulate=False)
            cmp[w] = {k: r[k] for k in ("exit_code", "misses_over_1_period_per_minute",
                                        "floor_sleep_then_spin", "lateness_p99_over_floor_p99")}
            cmp[w]["timing_us"] = r["summary"]["timing_us"]
            print(json.dumps(cmp[w], indent=1), flush=True)
        data = json.loads((HERE / "results.json").read_text())
        rig = data.get("rig", {})
        rig["writer_comparison"] = cmp
        merge_results("rig", rig)
        return
    entry = {"date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
             "machine": machine()}
    print("watchdog reaction ...", flush=True)
    entry["watchdog"] = watchdog_reaction()
    print(json.dumps(entry["watchdog"]), flush=True)
    print("step timing ...", flush=True)
    entry["step"] = step_timing()
    print(json.dumps(entry["step"], indent=1), flush=True)
    print(f"rig run nominal {a.duration} s ...", flush=True)
    entry["nominal"] = rig_run("nominal", a.duration, HERE / "rig" / "nominal", floor=True)
    print(json.dumps(entry["nominal"], indent=1, default=str), flush=True)
    if a.leakage:
        print("rig run leakage 50 s ...", flush=True)
        entry["leakage"] = rig_run("leakage", 50.0, HERE / "rig" / "leakage", floor=False)
        print(json.dumps(entry["leakage"]["tracking_rms_mm"]), flush=True)
    entry["wall_s"] = time.time() - t0
    merge_results("rig", entry)


if __name__ == "__main__":
    main()
