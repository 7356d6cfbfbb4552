"""Benchmark of the controller step (issue 9): controller + estimator + supervisor, build time.

Run: ``.venv/bin/python bench/bench_controller.py [--samples N] [--baseline-src DIR]``.
Writes the ``controller`` entry of ``bench/results.json`` (other entries are kept).

Measured:

* the IARC step (estimator, law, force controller, supervisor:
  :func:`hydraulic_ftc.control.dispatch.control_step`) on the measurements of a recorded
  closed-loop run (nominal scenario, sine, with noise: the estimator updates), timed per
  call
  - from a compiled loop: the CPU's cycle counter (``llvm.readcyclecounter``) read around
    each call inside numba, calibrated against ``time.perf_counter_ns``;
  - from Python: ``time.perf_counter_ns`` around ``control_step`` called directly (the call
    the runtime makes) and around the checked ``control.api.step``;
* build time in a fresh process: ``design.controller_settings`` (operating point for the
  feed-forward gain) + ``control.api.build``; with ``--baseline-src`` also the earlier
  ``control.setup.iarc_arrays`` of another source tree (e.g. ``git archive`` of main);
* the state observer (issue 13): its step alone and the whole step on a bench without a
  velocity sensor, from a compiled loop (entry ``observer``).
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SRC = HERE.parent / "src"

_BUILD_CHILD = r"""
import time
t0 = time.perf_counter()
import hydraulic_ftc
from hydraulic_ftc.config import load_bench
from hydraulic_ftc.config.derived import plant_params
from hydraulic_ftc.config.scenario import load_scenario
t1 = time.perf_counter()
bench = load_bench()
init = load_scenario("nominal").initial_estimates
try:
    from hydraulic_ftc.control import api
    from hydraulic_ftc.control.settings import iarc_options
    from hydraulic_ftc.design import controller_settings
    opt = iarc_options(initial=init)
    t2 = time.perf_counter()
    s = controller_settings(bench, "iarc", iarc=opt)
    t3 = time.perf_counter()
    api.build(s)
    t4 = time.perf_counter()
    api.build(s)
    t5 = time.perf_counter()
    print("new", t1 - t0, t3 - t2, t4 - t3, t5 - t4)
except ImportError:
    from hydraulic_ftc.analysis.campaign import CampaignOptions, iarc_options
    from hydraulic_ftc.control.setup import iarc_arrays
    import dataclasses
    opt = dataclasses.replace(iarc_options(CampaignOptions()), initial=init)
    p = plant_params(bench)
    t2 = time.perf_counter()
    iarc_arrays(bench, p, 1e-3, opt)
    t3 = time.perf_counter()
    iarc_arrays(bench, p, 1e-3, opt)
    t4 = time.perf_counter()
    print("old", t1 - t0, t3 - t2, t4 - t3)
"""


def build_times(src: Path, repeats: int = 3) -> dict:
    """Fresh-process build times [s] (median of ``repeats``), numba cache warm."""
    rows = []
    kind = None
    for _ in range(repeats):
        r = subprocess.run([sys.executable, "-c", _BUILD_CHILD], capture_output=True,
                           text=True, env=dict(os.environ, PYTHONPATH=str(src)), check=True)
        parts = r.stdout.split()
        kind = parts[0]
        rows.append([float(x) for x in parts[1:]])
    med = np.median(np.array(rows), axis=0)
    if kind == "new":
        return {"code": "control.api", "import_s": med[0],
                "design_controller_settings_s": med[1], "build_first_s": med[2],
                "build_again_s": med[3], "first_total_s": med[1] + med[2]}
    return {"code": "control.setup.iarc_arrays (before)", "import_s": med[0],
            "build_first_s": med[1], "build_again_s": med[2], "first_total_s": med[1]}


def _recorded_inputs(duration: float, bench=None):
    """Measurements, references and schedule rows of a closed-loop IARC run."""
    from hydraulic_ftc.control.settings import iarc_options
    from hydraulic_ftc.physics import indices as ix
    from hydraulic_ftc.sim import record as rc
    from hydraulic_ftc.sim.simulate import prepare, run_prepared

    prep = prepare(bench, trajectory="sine", duration=duration, controller="iarc",
                   scenario="nominal", noise=True, iarc=iarc_options())
    res = run_prepared(prep)
    y = np.ascontiguousarray(res.data[:, rc.C_MEAS:rc.C_MEAS + ix.N_MEAS])
    return prep, y


def _compiled_timer():
    from llvmlite import ir
    from numba import njit, types
    from numba.core import cgutils
    from numba.extending import intrinsic

    from hydraulic_ftc.control.dispatch import control_step

    @intrinsic
    def cycles(typingctx):
        def codegen(context, builder, signature, args):
            fnty = ir.FunctionType(ir.IntType(64), [])
            fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.readcyclecounter")
            return builder.call(fn, [])
        return types.int64(), codegen

    @njit
    def loop(ctrl_id, cp, sp, cs, cw, ss, ys, ref, prof, csched, dt, u, ua, diag, out):
        for k in range(ys.shape[0]):
            c0 = cycles()
            control_step(ctrl_id, cp, sp, cs, cw, ss, ys[k], ref[k], prof[k], csched[k], dt,
                         u, ua, diag)
            out[k] = cycles() - c0

    @njit
    def spin(n):
        c0 = cycles()
        s = 0.0
        for i in range(n):
            s += i * 1e-9
        return cycles() - c0, s

    return loop, spin, cycles


def _ghz(spin) -> float:
    spin(10)
    best = []
    for _ in range(5):
        t0 = time.perf_counter_ns()
        c, _ = spin(20_000_000)
        t1 = time.perf_counter_ns()
        best.append(c / (t1 - t0))
    return float(np.median(best))


def _pct(ns: np.ndarray) -> dict:
    us = ns / 1e3
    return {"p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99)),
            "p99_9_us": float(np.percentile(us, 99.9)), "max_us": float(np.max(us)),
            "mean_us": float(np.mean(us)), "n": int(len(us))}


def step_times(duration: float) -> dict:
    from hydraulic_ftc.control import api
    from hydraulic_ftc.control.dispatch import control_step

    prep, ys = _recorded_inputs(duration)
    params = prep.params
    n = ys.shape[0]
    out = {"samples": n, "inputs": f"recorded IARC run, nominal, sine {duration:g} s, noise"}

    loop, spin, _ = _compiled_timer()
    ghz = _ghz(spin)
    st = api.init(params)
    cyc = np.zeros(n, dtype=np.int64)
    args = (params.ctrl_id, params.cp, params.sp, st.cs, st.cw, st.ss, ys, prep.ref,
            prep.u_profile, prep.csched, prep.dt, st.u_cmd, st.u_app, st.diag, cyc)
    loop(*args[:-1], np.zeros(n, dtype=np.int64))  # compile + warm
    st = api.init(params)
    loop(params.ctrl_id, params.cp, params.sp, st.cs, st.cw, st.ss, ys, prep.ref,
         prep.u_profile, prep.csched, prep.dt, st.u_cmd, st.u_app, st.diag, cyc)
    out["compiled_loop"] = dict(_pct(cyc / ghz), cycle_counter_ghz=ghz,
                                latched=bool(st.latched))

    def py_direct():
        st = api.init(params)
        api.warmup(params)
        t = np.zeros(n, dtype=np.int64)
        cp, sp, cs, cw, ss = params.cp, params.sp, st.cs, st.cw, st.ss
        u, ua, diag, cid, dtk = st.u_cmd, st.u_app, st.diag, params.ctrl_id, prep.dt
        ref, prof, csch = prep.ref, prep.u_profile, prep.csched
        pc = time.perf_counter_ns
        for k in range(n):
            y, r, p_, c_ = ys[k], ref[k], prof[k], csch[k]
            t0 = pc()
            control_step(cid, cp, sp, cs, cw, ss, y, r, p_, c_, dtk, u, ua, diag)
            t[k] = pc() - t0
        return t

    def py_checked():
        st = api.init(params)
        t = np.zeros(n, dtype=np.int64)
        ref, csch = prep.ref, prep.csched
        pc = time.perf_counter_ns
        step = api.step
        for k in range(n):
            y, r, c_ = ys[k], ref[k], csch[k]
            t0 = pc()
            step(params, st, y, r, None, c_)
            t[k] = pc() - t0
        return t

    out["python_control_step"] = _pct(py_direct())
    out["python_api_step_checked"] = _pct(py_checked())
    # the clock itself, for reference
    pc = time.perf_counter_ns
    t = np.zeros(n, dtype=np.int64)
    for k in range(n):
        t0 = pc()
        t[k] = pc() - t0
    out["python_clock_overhead"] = _pct(t)
    return out


def observer_times(duration: float) -> dict:
    """Issue 13: the state observer's own step (Kalman correct/predict + failure check) and
    the whole controller step on a bench without a velocity sensor (the law on the estimate),
    both from a compiled loop (cycle counter)."""
    from numba import njit

    from hydraulic_ftc.config import load_bench
    from hydraulic_ftc.control import api
    from hydraulic_ftc.control import iarc_controller as ic
    from hydraulic_ftc.control import state_observer as so
    from hydraulic_ftc.control.iarc import N_IP

    b = load_bench()
    b = b.model_copy(update={"sensors": b.sensors.model_copy(update={"velocity_sensor": False})})
    prep, ys = _recorded_inputs(duration, b)
    params = prep.params
    n = ys.shape[0]
    loop, spin, cycles = _compiled_timer()
    ghz = _ghz(spin)

    @njit
    def obs_loop(op, os, ys, lp, ym, ye, out):
        for k in range(ys.shape[0]):
            c0 = cycles()
            so.step(op, os, ys[k], lp, 0.0, 7000.0, ym, ye)
            out[k] = cycles() - c0

    op = params.cp[ic.P_OBS:ic.P_OBS + so.N_OP].copy()
    lp = params.cp[ic.P_LAW:ic.P_LAW + N_IP].copy()
    ym = np.zeros(ys.shape[1])
    ye = np.zeros(ys.shape[1])
    cyc = np.zeros(n, dtype=np.int64)
    for _ in range(2):  # compile + warm, then measure
        os_ = so.STATE.zeros()
        so.init_state(op, os_, ys[0], lp, 0.0, 7000.0)
        obs_loop(op, os_, ys, lp, ym, ye, cyc)
    out = {"inputs": f"recorded IARC run without velocity sensor, nominal, sine {duration:g} s"}
    out["observer_step_compiled"] = dict(_pct(cyc / ghz), cycle_counter_ghz=ghz)
    st = api.init(params)
    loop(params.ctrl_id, params.cp, params.sp, st.cs, st.cw, st.ss, ys, prep.ref,
         prep.u_profile, prep.csched, prep.dt, st.u_cmd, st.u_app, st.diag,
         np.zeros(n, dtype=np.int64))
    st = api.init(params)
    loop(params.ctrl_id, params.cp, params.sp, st.cs, st.cw, st.ss, ys, prep.ref,
         prep.u_profile, prep.csched, prep.dt, st.u_cmd, st.u_app, st.diag, cyc)
    out["whole_step_compiled_no_velocity_sensor"] = dict(_pct(cyc / ghz), cycle_counter_ghz=ghz,
                                                         latched=bool(st.latched))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=60.0,
                    help="length of the recorded run whose samples are stepped [s]")
    ap.add_argument("--baseline-src", type=Path, default=None,
                    help="src/ of an earlier tree to measure its build time too")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    sys.path.insert(0, str(HERE))
    from bench_simulator import machine, merge_results

    entry = {"date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
             "machine": machine()}
    entry["step"] = step_times(args.duration)
    entry["observer"] = observer_times(args.duration)
    entry["build"] = {"after": build_times(SRC)}
    if args.baseline_src is not None:
        entry["build"]["before"] = build_times(args.baseline_src)
    entry["note"] = ("target p99 <= 10 us for the compiled call path; the Python rows include "
                     "the interpreter's call overhead and the perf_counter_ns pair "
                     "(python_clock_overhead); no CPU isolation, machine shared")
    import json

    print(json.dumps(entry, indent=2))
    if not args.no_write:
        merge_results("controller", entry)


if __name__ == "__main__":
    main()
