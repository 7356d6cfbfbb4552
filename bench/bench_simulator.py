"""Benchmark of the closed-loop simulator (issue 2): real-time factor, compile time, memory.

Run: ``make bench`` or ``.venv/bin/python bench/bench_simulator.py [--ref-duration S]``.
Writes the ``simulator`` entry of ``bench/results.json`` (other entries are kept).

Measured run: the default AAU bench, 50 s (the optimisation trajectory of 8.1 twice), the
baseline controller at 1 kHz, sensor noise and lag on, one sample of control delay. The
kernel is single-threaded. The same run is then integrated by the scipy reference path
(solve_ivp Radau, rtol 1e-8) for its speed and for the kernel's accuracy against it.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results.json"


def machine() -> dict:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import numba
    import numpy
    import scipy

    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "numba": numba.__version__,
        "scipy": scipy.__version__,
    }


def merge_results(key: str, entry: dict) -> None:
    """Write ``entry`` under ``key`` of bench/results.json, keeping the other keys."""
    data = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    data[key] = entry
    RESULTS.write_text(json.dumps(data, indent=2) + "\n")
    print(f"wrote {RESULTS}")


_CHILD = """
import time, sys
t0 = time.perf_counter()
import hydraulic_ftc as hf
t1 = time.perf_counter()
hf.simulate(trajectory="sine", duration=2.5)
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


def compile_times() -> dict:
    """First call in a fresh process: with an empty numba cache, then with a warm one."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, HFTC_NUMBA_CACHE_DIR=cache)
        out = {}
        for label in ("cold_cache", "warm_cache"):
            r = subprocess.run([sys.executable, "-c", _CHILD], env=env, capture_output=True,
                               text=True, check=True)
            imp, first = (float(v) for v in r.stdout.split())
            out[label] = {"import_s": round(imp, 3), "first_simulate_s": round(first, 3)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=50.0)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--ref-duration", type=float, default=None,
                    help="seconds of the run to integrate with solve_ivp (default: all)")
    args = ap.parse_args()

    import numpy as np

    from hydraulic_ftc.sim.reference import run_reference
    from hydraulic_ftc.sim.simulate import prepare, run_prepared

    print("compile / cache-load times (fresh processes) ...", flush=True)
    comp = compile_times()

    prep = prepare(trajectory="optimisation", duration=args.duration, noise=True, seed=0)
    run_prepared(prep)  # warm
    walls = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        res = run_prepared(prep)
        walls.append(time.perf_counter() - t0)
    best = min(walls)
    tracemalloc.start()
    run_prepared(prep)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    n_samples = prep.ref.shape[0]
    print(f"kernel: {args.duration:.0f} s simulated in {best * 1e3:.1f} ms "
          f"-> {args.duration / best:.0f}x real time", flush=True)

    # the full IARC loop (estimator, force controller, filters) on the nominal scenario
    from hydraulic_ftc.analysis.campaign import CampaignOptions, iarc_options

    prep_i = prepare(controller="iarc", scenario="nominal", trajectory="optimisation",
                     duration=args.duration, iarc=iarc_options(CampaignOptions()))
    run_prepared(prep_i)
    walls_i = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        run_prepared(prep_i)
        walls_i.append(time.perf_counter() - t0)
    best_i = min(walls_i)
    print(f"IARC kernel: {args.duration / best_i:.0f}x real time", flush=True)

    ref_dur = args.duration if args.ref_duration is None else min(args.ref_duration,
                                                                  args.duration)
    n_ref = int(round(ref_dur / prep.dt))
    print(f"reference path (solve_ivp Radau) over {ref_dur:.0f} s ...", flush=True)
    t0 = time.perf_counter()
    ref = run_reference(prep, n_samples=n_ref)
    ref_wall = time.perf_counter() - t0
    k = res.data[:n_ref]
    from hydraulic_ftc.sim import record as rc

    dx = float(np.max(np.abs(k[:, rc.COL["x"]] - ref["x"])))
    dp = max(float(np.max(np.abs(k[:, rc.COL[c]] - ref[c]))) for c in ("p1", "p2", "p3", "p4"))
    travel = float(np.ptp(ref["x"]))
    print(f"reference: {ref_dur / ref_wall:.2f}x real time; kernel vs reference: "
          f"max |dx| {dx * 1e3:.4f} mm ({100 * dx / travel:.3f} % of travel), "
          f"max |dp| {dp * 1e-5:.3f} bar", flush=True)

    entry = {
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "machine": machine(),
        "run": {
            "bench": "AAU (configs/aau_bench.toml)",
            "trajectory": "optimisation x2",
            "controller": "baseline",
            "simulated_s": args.duration,
            "samples": n_samples,
            "sample_rate_hz": 1.0 / prep.dt,
            "plant_substeps": prep.n_sub,
            "noise": True,
        },
        "kernel": {
            "wall_s_best": round(best, 5),
            "wall_s_all": [round(w, 5) for w in walls],
            "real_time_factor": round(args.duration / best, 1),
            "peak_traced_memory_mb": round(peak / 2**20, 2),
            "process_max_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                                        1),
        },
        "iarc_kernel": {
            "run": "nominal scenario, optimisation trajectory x2, tuned gains, estimator "
                   "cutoff_4hz, thesis force controller, noise",
            "wall_s_best": round(best_i, 5),
            "real_time_factor": round(args.duration / best_i, 1),
        },
        "compile": comp,
        "reference_solve_ivp": {
            "method": "Radau",
            "rtol": 1e-8,
            "simulated_s": ref_dur,
            "wall_s": round(ref_wall, 2),
            "real_time_factor": round(ref_dur / ref_wall, 3),
            "nfev": ref.meta["nfev"],
        },
        "kernel_vs_reference": {
            "max_abs_position_diff_mm": round(dx * 1e3, 5),
            "position_diff_percent_of_travel": round(100 * dx / travel, 4),
            "max_abs_pressure_diff_bar": round(dp * 1e-5, 4),
        },
        "target": {"real_time_factor_min": 500},
    }
    merge_results("simulator", entry)


if __name__ == "__main__":
    main()
